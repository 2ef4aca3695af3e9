"""`twister` command line: each subcommand lives in the module that owns it.

It sits in `server/`, the top of the stack, because it reaches both packages; the planner's
own subcommands (`build-constraints`, the benches and scripted play) need no HTTP.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# subcommand -> module exposing `add_arguments(parser)` and `main(args) -> int`
SUBCOMMANDS = {
    "bench": "server.bench",
    "build-constraints": "planner.centroidal.build_constraints",
    "play": "server.play",
    "serve": "server.main",
    "worker": "server.worker_main",
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="twister", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    modules = {}
    for name, modname in SUBCOMMANDS.items():
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as exc:
            if exc.name and modname.startswith(exc.name):
                continue  # subcommand not built yet
            raise
        p = sub.add_parser(name, help=(mod.__doc__ or "").strip().splitlines()[0] if mod.__doc__ else None)
        mod.add_arguments(p)
        modules[name] = mod
    args = parser.parse_args(argv)
    return int(modules[args.command].main(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
