"""Play a scripted game of Twister, in this process or through a running service (`--url`)."""

from __future__ import annotations

from planner.game import scripted
from server.client import RemoteSession, ServiceError


def add_arguments(parser) -> None:
    scripted.add_arguments(parser)
    parser.add_argument(
        "--url",
        default=None,
        metavar="URL",
        help="play through a running service (e.g. http://127.0.0.1:8000) instead of in this process",
    )


def main(args) -> int:
    if not args.url:
        return scripted.main(args)
    return scripted.main(args, RemoteSession(args.url), args.url, ServiceError)
