"""`twister bench`: the planner's benchmark sections and the service's, in one run.

The service's sections (`service`, `hardening`) start real servers and drive them over HTTP,
so they live here rather than in `planner.bench`; the runner and `figure` are the planner's.
"""

from __future__ import annotations

import planner.bench as planner_bench


def _with_service_sections(planner_sections: dict[str, str]) -> dict[str, str]:
    """The planner's sections with the service's inserted right after `game`."""
    out = {}
    for name, module in planner_sections.items():
        out[name] = module
        if name == "game":
            out["service"] = "server.bench.service"
            out["hardening"] = "server.bench.hardening"
    return out


SECTIONS = _with_service_sections(planner_bench.SECTIONS)


def add_arguments(parser) -> None:
    planner_bench.add_arguments(parser, SECTIONS)


def main(args) -> int:
    return planner_bench.main(args, SECTIONS)
