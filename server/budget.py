"""The CPU budget of one turn, as game options allow it.

A turn's cost grows with the frames of its motion -- `motion_rate / speed` frames per second of
the default time law -- and with the whole-body postures it may try, `max_candidates` per draw
for `1 + max_respins` draws. The planner accepts far more than a shared server should compute
(motion_rate 500 at speed 0.1: 11,000 frames, 6-18 s of CPU per move), so a new game's options
are held to two budgets, `twister serve --frame-budget` and `--posture-budget` (defaults: twice
the default game's). Past one, the game is refused with a 422 naming the option.
"""

from __future__ import annotations

from server.workers import InputError


def check(options: dict, defaults: dict, frame_budget: float, posture_budget: int) -> None:
    """Raise InputError naming the option that takes a game past a budget."""
    opts = {**defaults, **options}
    rate, speed = opts["motion_rate"], opts["speed"]
    if rate > frame_budget:
        raise InputError(
            "motion_rate",
            f"at most {frame_budget:g} frames per second on this server (twister serve --frame-budget)",
        )
    if speed > 0 and rate / speed > frame_budget:
        raise InputError(
            "speed",
            f"motion_rate / speed is {rate / speed:g}, at most "
            f"{frame_budget:g} on this server: speed at least "
            f"{rate / frame_budget:g} (twister serve --frame-budget)",
        )
    postures = opts["max_candidates"] * (1 + opts["max_respins"])
    if postures > posture_budget:
        field = "max_candidates" if "max_candidates" in options else "max_respins"
        raise InputError(
            field,
            f"max_candidates * (1 + max_respins) is {postures}, at most "
            f"{posture_budget} on this server (twister serve "
            "--posture-budget)",
        )


def heavy(options: dict, defaults: dict) -> bool:
    """Whether a game's turns cost more than the default game's: more frames per move
    (`motion_rate / speed`) or more postures per turn (`max_candidates * (1 + max_respins)`).
    Such games are computed by the niced heavy workers (server/workers.py)."""
    opts = {**defaults, **options}

    def frames(o):
        return o["motion_rate"] / o["speed"] if o["speed"] > 0 else float("inf")

    def postures(o):
        return o["max_candidates"] * (1 + o["max_respins"])

    return frames(opts) > frames(defaults) or postures(opts) > postures(defaults)
