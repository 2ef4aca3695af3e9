"""Serve the game: `twister serve [--host 127.0.0.1] [--port 8000] [--db PATH] [--workers N]`.

Binds to loopback unless told otherwise. Games and moves live in an SQLite file (default
./twister.sqlite); open http://HOST:PORT/ to play in a browser, /docs for the API.

The service's imports are inside `main`: `twister` imports every subcommand's module to build
its parser, and only `twister serve` should pay for FastAPI, uvicorn and the planner.
"""

from __future__ import annotations

import faulthandler
import sys

from server import limits


def add_arguments(parser) -> None:
    parser.add_argument(
        "--host", default="127.0.0.1", help="interface to listen on (default 127.0.0.1: this machine only)"
    )
    parser.add_argument("--port", type=int, default=8000, help="TCP port (default 8000)")
    parser.add_argument(
        "--db",
        default="twister.sqlite",
        metavar="PATH|URL",
        help="SQLite file holding games and moves (default ./twister.sqlite), "
        "or postgresql://USER@HOST:PORT/DB to share games between replicas",
    )
    parser.add_argument(
        "--broker",
        default=None,
        metavar="URL",
        help="redis://HOST:PORT/N: send turns to `twister worker` processes and "
        "stream moves to every replica's viewers (needs a postgresql --db)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="processes computing turns (default: one per core, at most 4)",
    )
    parser.add_argument(
        "--turn-timeout",
        type=float,
        default=120.0,
        metavar="SECONDS",
        help="give up on a turn after this long, leaving the game unchanged (default 120)",
    )
    limits.add_arguments(parser)
    parser.add_argument(
        "--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"]
    )


def main(args) -> int:
    import uvicorn

    # A fatal signal (SIGSEGV, SIGBUS, SIGFPE, SIGABRT) prints its cause and every thread's
    # stack to the log before the process dies, instead of leaving no line at all.
    faulthandler.enable()

    from server.app import create_app
    from server.store import StorageError, is_server_url, open_store

    if not 0 <= args.port <= 65535:
        print("twister serve: --port must be in 0..65535", file=sys.stderr)
        return 2
    if args.workers is not None and not 1 <= args.workers <= 64:
        print("twister serve: --workers must be in 1..64", file=sys.stderr)
        return 2
    if not args.turn_timeout > 0:
        print("twister serve: --turn-timeout must be > 0", file=sys.stderr)
        return 2
    if not args.db:
        print(
            "twister serve: --db must name a file (an empty name would be a temporary "
            "database, lost at exit)",
            file=sys.stderr,
        )
        return 2
    if args.broker and not is_server_url(args.db):
        print(
            "twister serve: --broker needs a postgresql:// --db (the workers record the moves in it)",
            file=sys.stderr,
        )
        return 2
    if args.broker and not args.broker.startswith(("redis://", "rediss://", "unix://")):
        print("twister serve: --broker must be a redis:// URL", file=sys.stderr)
        return 2
    try:
        store = open_store(args.db)
        where = getattr(store, "_safe_url", lambda: args.db)()
        store.close()
    except StorageError as exc:
        print(f"twister serve: {exc}", file=sys.stderr)
        return 2
    try:
        chosen = limits.from_args(args)
    except ValueError as exc:
        print(f"twister serve: {exc}", file=sys.stderr)
        return 2
    app = create_app(args.db, args.workers, args.turn_timeout, chosen, args.broker)
    print(
        f"twister: serving on http://{args.host}:{args.port}/ (API docs at /docs), "
        f"games in {where}" + (f", turns by the workers of {args.broker}" if args.broker else ""),
        file=sys.stderr,
        flush=True,
    )
    from server.connections import protocols

    http, ws, _registry = protocols(chosen)
    uvicorn.run(
        app,
        host=args.host,
        port=args.port,
        log_level=args.log_level,
        # uvicorn takes seconds as a float too; its annotation says int
        ws_max_size=1 << 20,
        http=http,
        ws=ws,
        timeout_keep_alive=chosen.keep_alive,  # type: ignore[arg-type]
        ws_ping_interval=chosen.ws_ping,
        ws_ping_timeout=chosen.ws_ping,
    )
    return 0
