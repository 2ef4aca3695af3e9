"""Play a scripted game of Twister in this process: `twister play [--players A B] [--turns N] [--seed S] [--json]`.

One line per turn (player, spin, dot, outcome, timings, validity) and a summary; with
--json, every move record as one JSON line on stdout and the summary on stderr.

The game is driven through a `Session` (start, then one turn per call), so that playing
against the service (`twister play --url`, which `server.play` adds with its
`server.client.RemoteSession`) is another Session, not another loop: both print the same lines.
"""  # noqa: E501 - its first line is the CLI help

from __future__ import annotations

import json
import statistics
import sys
from collections.abc import Mapping
from typing import Any, Protocol

from planner.game import engine as game
from planner.game.settings import SCRIPTED_TURNS, SLOW_TURN_QUANTILE


class Session(Protocol):
    def start(self, players, seed: int, options: dict) -> dict: ...
    def turn(self) -> tuple[dict, Mapping[str, Any]]: ...


class LocalSession:
    """The game engine in this process."""

    def __init__(self):
        self.state = None

    def start(self, players, seed: int, options: dict) -> dict:
        self.state = game.new_game(players, seed, options)
        return game.public_state(self.state)

    def turn(
        self,
        effector: str | None = None,
        dot: str | None = None,
        action: str | None = None,
        respin: bool = False,
    ) -> tuple[dict, Mapping[str, Any]]:
        """One turn (a spin by default); a chosen move with no solution raises
        game.MoveInfeasible and leaves the session's game unchanged."""
        kwargs = {} if action is None else {"action": action}
        self.state, record = game.play_turn(self.state, effector, dot, respin=respin, **kwargs)
        return game.public_state(self.state), record


def add_arguments(parser) -> None:
    parser.add_argument(
        "--players",
        nargs=2,
        default=["talos", "hyq"],
        metavar=("A", "B"),
        help="the two characters (files in characters/), default talos hyq",
    )
    parser.add_argument(
        "--turns",
        type=int,
        default=SCRIPTED_TURNS,
        metavar="N",
        help=f"stop after N turns (default {SCRIPTED_TURNS}) unless a player falls first",
    )
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="spinner seed (default 0)")
    parser.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="game option (repeatable), e.g. --option lift_spins=true; "
        "known: " + ", ".join(game.default_options()),
    )
    parser.add_argument(
        "--json", action="store_true", help="print every move record as a JSON line (summary on stderr)"
    )


def parse_options(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise game.GameInputError("options", f"expected KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def turn_line(record: Mapping[str, Any]) -> str:
    spin = record["spin"]
    what = (
        f"{spin['effector']} {spin['colour'] or ''}".strip()
        if spin["action"] == "place"
        else f"lift {spin['effector']}"
    )
    if spin.get("explicit"):
        what += " (chosen)"
    t = record.get("timings_ms", {})
    times = " ".join(
        f"{k} {t[k]:.0f}" for k in ("planning", "transition", "ik", "validation", "total") if k in t
    )
    v = record.get("validation") or {}
    if record["outcome"] == "fell":
        validity = "no move"
    else:
        validity = (
            f"valid {100 * v.get('dynamic_validity', float('nan')):.0f}% "
            f"drift {1000 * v.get('max_stance_drift', float('nan')):.2f}mm "
            f"clear {100 * v.get('min_distance_other', float('nan')):.1f}cm"
            + (" COLLISION" if v.get("collisions") else "")
        )
    respins = len(record.get("attempts", [])) - 1
    extra = (
        f" after {respins} respin{'s' * (respins != 1)}"
        if respins > 0 and record["outcome"] != "fell"
        else ""
    )
    return (
        f"turn {record['turn']:3d}  player {record['player']} {record['character']:<8s} "
        f"{what:<22s} -> {record['dot'] or '-':<9s} {record['outcome']}{extra}  [{times} ms]  {validity}"
        + (f"  respun: {record['respun_because']['text']}" if record.get("respun_because") else "")
    )


def summary(records: list[Mapping[str, Any]], state: dict) -> dict:
    draws = sum(len(r["attempts"]) for r in records)
    moved = [r for r in records if r["outcome"] != "fell"]
    totals = sorted(r["timings_ms"]["total"] for r in records if "total" in r.get("timings_ms", {}))
    out = {
        "turns": len(records),
        "moves": len(moved),
        "respun": sum(r["outcome"] == "respun" for r in records),
        "spins": draws,
        "spins_valid_percent": 100.0 * len(moved) / draws if draws else None,
        "status": state["status"],
        "result": state["result"],
    }
    if totals:
        out["turn_ms_p50"] = statistics.median(totals)
        out["turn_ms_p95"] = totals[min(len(totals) - 1, int(round(SLOW_TURN_QUANTILE * (len(totals) - 1))))]
    if moved:
        out["dynamic_validity_mean"] = statistics.fmean(r["validation"]["dynamic_validity"] for r in moved)
    return out


def run(
    session: Session, players, seed: int, options: dict, turns: int, as_json: bool, out=None, err=None
) -> int:
    # Resolved per call, not at import: callers (and tests) may have redirected them since.
    out = out or sys.stdout
    err = err or sys.stderr
    state = session.start(players, seed, options)
    view = getattr(session, "view_url", None)
    if view:
        print(f"watch it live: {view}", file=err, flush=True)
    records = []
    for _ in range(turns):
        if state["status"] != "playing":
            break
        state, record = session.turn()
        records.append(record)
        if as_json:
            print(json.dumps(record), file=out, flush=True)
        else:
            print(turn_line(record), file=out, flush=True)
    summ = summary(records, state)
    if as_json:
        print(json.dumps({"summary": summ}), file=err, flush=True)
    else:
        res = summ["result"]
        end = f"player {res['loser']} fell: {res['reason']}" if res else "nobody fell"
        p50 = summ.get("turn_ms_p50")
        print(
            f"{summ['turns']} turns, {summ['moves']} moves ({summ['respun']} after a respin), "
            f"{summ['spins_valid_percent'] or 0:.0f}% of {summ['spins']} spins answered; "
            + (f"turn p50 {p50:.0f} ms, p95 {summ['turn_ms_p95']:.0f} ms; " if p50 is not None else "")
            + end,
            file=out,
            flush=True,
        )
    return 0


def main(
    args,
    session: Session | None = None,
    where: str = "",
    service_error: type[Exception] = game.GameInputError,
) -> int:
    """Play in this process, or through `session` (a service at `where`, whose failures are
    `service_error`)."""
    if args.turns < 0:
        print("twister play: --turns must be >= 0", file=sys.stderr)
        return 2
    try:
        options = parse_options(args.option)
        return run(session or LocalSession(), args.players, args.seed, options, args.turns, args.json)
    except game.GameInputError as exc:
        print(f"twister play: {exc.field}: {exc.message}", file=sys.stderr)
        return 2
    except service_error as exc:
        print(f"twister play: {where}: {exc}", file=sys.stderr)
        return 1
