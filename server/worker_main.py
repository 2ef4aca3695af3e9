"""Compute turns for `twister serve --broker`:
`twister worker --db URL --broker URL [--concurrency N]`.

A Celery worker (server/broker.py) with N prefork processes. The characters are loaded once in
the parent before it forks, so every process starts warm and a process that died is replaced
without reloading them; each process opens its own database connection.

Celery, the planner and the broker are imported inside the functions: `twister` imports every
subcommand's module to build its parser, and only `twister worker` should pay for them.
"""

from __future__ import annotations

import faulthandler
import os
import socket
import sys


def add_arguments(parser) -> None:
    parser.add_argument(
        "--db", required=True, metavar="URL", help="the service's database: postgresql://USER@HOST:PORT/DB"
    )
    parser.add_argument(
        "--broker", required=True, metavar="URL", help="the service's Redis: redis://HOST:PORT/N"
    )
    parser.add_argument(
        "--concurrency",
        type=int,
        default=None,
        metavar="N",
        help="processes computing turns (default: one per core)",
    )
    parser.add_argument(
        "--turn-timeout",
        type=float,
        default=120.0,
        metavar="SECONDS",
        help="the servers' --turn-timeout (sets when a dead worker's turn is redelivered; default 120)",
    )
    parser.add_argument(
        "--nice",
        type=int,
        default=0,
        metavar="N",
        help="niceness (0-19) the worker's processes compute at, so that API "
        "replicas on the same machine keep answering at once (default 0)",
    )
    parser.add_argument(
        "--log-level", default="warning", choices=["critical", "error", "warning", "info", "debug"]
    )


def check(args) -> str | None:
    from server.store import is_server_url

    if not is_server_url(args.db):
        return "--db must be a postgresql:// URL (workers and servers share the database)"
    if not args.broker.startswith(("redis://", "rediss://", "unix://")):
        return "--broker must be a redis:// URL"
    if args.concurrency is not None and not 1 <= args.concurrency <= 64:
        return "--concurrency must be in 1..64"
    if not args.turn_timeout > 0:
        return "--turn-timeout must be > 0"
    if not 0 <= args.nice <= 19:
        return "--nice must be in 0..19"
    return None


def main(args) -> int:
    faulthandler.enable()
    problem = check(args)
    if problem:
        print(f"twister worker: {problem}", file=sys.stderr)
        return 2
    # the scale extra: only a PostgreSQL/Redis deployment loads it
    from celery.signals import worker_process_init

    from planner.characters import load_character
    from server import broker
    from server.store import StorageError, open_store

    try:
        open_store(args.db).close()  # refuse at once a database that cannot be used
    except StorageError as exc:
        print(f"twister worker: {exc}", file=sys.stderr)
        return 2
    if args.nice:
        os.nice(args.nice)  # before forking: every pool process inherits it
    broker.CTX.db, broker.CTX.broker = args.db, args.broker
    for name in ("talos", "hyq"):
        load_character(name)
    worker_process_init.connect(lambda **_: broker.init_worker_process(), weak=False)
    app = broker.celery_app(args.broker, args.turn_timeout)
    n = args.concurrency or os.cpu_count() or 1
    print(f"twister: worker with {n} processes, turns from {args.broker}", file=sys.stderr, flush=True)
    app.worker_main(
        [
            "worker",
            "--pool=prefork",
            f"--concurrency={n}",
            "-Q",
            broker.QUEUE,
            "--without-gossip",
            "--without-mingle",
            f"--loglevel={args.log_level}",
            "-n",
            f"twister-{os.getpid()}@{socket.gethostname()}",
        ]
    )
    return 0
