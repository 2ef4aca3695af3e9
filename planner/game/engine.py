"""The Twister game engine: rules, mat, turns, seeded spinner, JSON-ready state.

What the service (server/) calls -- pure functions on plain JSON data:

    new_game(players=("talos", "hyq"), seed=0, options=None) -> state
    play_turn(state, effector=None, dot=None, *, action=None) -> (new_state, move_record)
    public_state(state) -> dict;  effectors_of(character) -> list[str]
    dot_status(state) -> dict (what the player to move may choose, before planning)
    lift_status(state) -> {effector: None | why not} (which limbs may be lifted now)
    default_options() -> dict;  move_record_summary(record) -> dict;  GameInputError(field, message)
    MoveInfeasible(field, reason, attempts): a GameInputError for a chosen move with no solution

What the states and records carry beyond the basic game:
- state["players"][i]["placements"] = {effector: {"position": [x, y, z], "yaw": a}} for every
  effector in contact: the exact contact placement (a point of the dot such that every
  contact point lies in its disc -- the one nearest the limb's home -- and the sole's yaw),
  so that the next turn holds stance contacts where they were put, not where FK drifted to.
- Move-record "validation" also carries min_distance_mat / min_distance_self,
  max_com_error, touchdown_error, joint_limit_margin, collision_frames, max_slack and the
  move's duration; "collisions" is a bool. min_distance_other / _mat / _self are exact (frames
  that reuse a nearby frame's distances, lowered by the motion, hold bounds; the record's least
  distances are made exact: planner.wholebody.motion._exact_clearances).
- state["rng"] stores the PCG64 integers as decimal strings (they exceed 2**53, which JSON
  readers outside Python would round).
- play_turn takes a keyword-only `style` (STYLES: the transition cost of the move, recorded
  in the move record's "style"; "nearest" is the game as before) and a keyword-only `action`
  ("place" | "lift"); "lift" needs the option lift_spins and an effector in contact, and no dot;
  and a keyword-only `respin` (default False) for an effector given without a dot (see Turn
  semantics).
- Move records carry "attempts": every draw of the turn in order, each with its result
  ("moved" for the one played) and the dots tried with the reason each was rejected, and
  "respun_because": for a respun move, the first draw (effector, colour or lift) and why it
  could not be played, in player words ("reason") and the planner's ("planner_reason");
  None otherwise.

Turn semantics.  A turn starts with a draw: the spinner's (effector, colour or lift) or
the player's explicit move.  The engine plans it (contact_planner + turn); if a spinner's
draw has no solution, the spinner draws another effector (one not tried yet this turn,
while any is left) and a fresh colour, never a draw already failed this turn -- an
(effector, colour) or an effector's lift -- up to `max_respins` times, as in the paper.
When every draw has failed the turn ends there.  Outcome "moved": the first draw was
played; "respun": a later draw was; "fell": none could be played, the player falls and
loses (result.reason says why).

Two passes.  The spinner's draws are first planned without the remedies of a motion that
cannot keep up with its COM curve (turn._retried: transition points moved toward the centre
of their sets, then a slower pace): on the bench games those remedies cost Talos half of
its IK time and rescued one draw in twenty-five, while another draw is answered two times
in five.  Only when every draw of the turn has failed that way are the draws whose motions
could be remedied planned again with the remedies, in the order drawn, reusing what the
first pass computed; the first one that succeeds is played (its attempt's result becomes
"moved"; the outcome is "moved" if it is the first draw).  A draw the player chose gets
the remedies at once.

Players who choose.  An explicit move (effector and dot, or an effector's lift) is played
as chosen or refused: when it has no solution play_turn raises MoveInfeasible (the field,
the planner's reason, the draw tried) and nothing changes -- the state given is never
mutated, so the turn and the spinner's generator are where they were and the player may
choose again or spin.  An effector given without a dot takes its colour from the spinner;
that draw is respun by the spinner rules only with respin=True, and otherwise refused the
same way when it has no solution (the spinner would give the same colour again: choose a
dot, another effector, spin, or ask for respins).

Other rules.  No two effectors on one dot; a limb already on the drawn colour moves to
another dot of it; a dot the other player stands on or hangs over (its body within the
column above the dot, up to `block_height`) is blocked.  The engine only accepts a target
posture and a motion in which no body other than the placed effectors touches the mat (nor
the other player, nor itself); when no move avoids it, the player falls.  With
`lift_spins`, a draw may say "lift" an effector in contact -- only when the remaining
contacts still offer a static COM region within reach at least `lift_margin` deep (two
point feet, whose region is a segment, do not), so a lift never leaves a character with
fewer contacts than static equilibrium needs.

Start.  Player 0 stands at the -x end facing +x, player 1 at the +x end facing -x.  Each
character's reference contacts (characters/*.toml) are moved to the nearest free dots of
its half of the mat: the placement of the reference stance that needs the least total
squared displacement, nearest its end; IK then puts the feet exactly on the dot centres.
With the default spacing Talos stands on yellow-0 / blue-0 and HyQ on rows 3 and 5.

Determinism: the whole game is a function of (players, seed, options) and of the explicit
moves given; the spinner's generator state lives in the state, and no planning stage
depends on wall-clock time (timings are reported, never used to decide).
"""

from __future__ import annotations

import copy
import math
import re
import typing
from collections.abc import Set as AbstractSet

import numpy as np

from planner.characters import available_characters, load_character
from planner.errors import PlannerOutcome
from planner.game import mat as matlib, records, turn
from planner.game.mat import occupied_dots  # the engine's rules read it; defined with the mat
from planner.game.settings import (
    DEFAULT_BLOCK_HEIGHT,
    DEFAULT_CLEARANCE,
    DEFAULT_DOT_RADIUS,
    DEFAULT_FLOOR_MARGIN,
    DEFAULT_LIFT_MARGIN,
    DEFAULT_LIFT_PROBABILITY,
    DEFAULT_LIFT_SPINS,
    DEFAULT_MAX_CANDIDATES,
    DEFAULT_MAX_RESPINS,
    DEFAULT_MOTION_RATE,
    DEFAULT_SPACING,
    DEFAULT_SPEED,
    SEED_BOUND,
)

VERSION = 1

# name -> (default, doc); validated in _check_options. The defaults, with why each is what
# it is, live in planner.game.settings.
_OPTION_DOCS = {
    "spacing": (DEFAULT_SPACING, "distance between neighbouring dot centres (m), rows and columns"),
    "dot_radius": (DEFAULT_DOT_RADIUS, "radius of a dot (m); must be below spacing / 2"),
    "floor_margin": (
        DEFAULT_FLOOR_MARGIN,
        "floor around the printed mat that also counts as mat for falls (m)",
    ),
    "lift_spins": (DEFAULT_LIFT_SPINS, "the paper's variant: a spin may say 'lift' an effector in contact"),
    "lift_probability": (DEFAULT_LIFT_PROBABILITY, "chance that a draw says 'lift' when lift_spins is on"),
    "lift_margin": (
        DEFAULT_LIFT_MARGIN,
        "depth (m) of the static, reachable COM region the remaining "
        "contacts must offer for a lift to be drawn",
    ),
    "max_respins": (DEFAULT_MAX_RESPINS, "draws after the first one before the player falls"),
    "max_candidates": (
        DEFAULT_MAX_CANDIDATES,
        "whole-body postures tried per draw: the colour's dots, then the centres of those "
        "whose posture failed",
    ),
    "block_height": (
        DEFAULT_BLOCK_HEIGHT,
        "height of the column above a dot that the other player blocks (m)",
    ),
    "clearance": (DEFAULT_CLEARANCE, "minimum distance a target posture keeps from the other player (m)"),
    "motion_rate": (DEFAULT_MOTION_RATE, "frames per second of the generated motions"),
    "speed": (DEFAULT_SPEED, "speed factor of the motions' time law"),
}
_INT_OPTIONS = {"max_respins", "max_candidates", "motion_rate"}
_BOOL_OPTIONS = {"lift_spins"}
_RANGES = {
    "spacing": (0.15, 1.5),
    "dot_radius": (0.03, 0.75),
    "floor_margin": (0.0, 10.0),
    "lift_probability": (0.0, 1.0),
    "lift_margin": (0.005, 0.3),
    "max_respins": (0, 20),
    "max_candidates": (1, 24),
    "block_height": (0.05, 5.0),
    "clearance": (0.0, 0.2),
    "motion_rate": (10, 500),
    "speed": (0.1, 10.0),
}


class GameInputError(ValueError):
    """Bad input from a player: the service maps it to HTTP 4xx."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


class MoveInfeasible(GameInputError, PlannerOutcome):
    """A chosen move that has no solution: the game is unchanged (HTTP 422, error "infeasible").

    `field` names what the player chose ("dot" for an effector and dot, "effector" for a
    lift or an effector without a dot), `reason` is the planner's reason, `plain` the same
    in player words, `attempts` the draw tried (as in a move record's "attempts").
    """

    def __init__(
        self,
        field: str,
        reason: str,
        attempts: list | None = None,
        what: str = "that move",
        message: str | None = None,
    ):
        self.reason = reason
        self.plain = plain_reason(reason)
        self.attempts = list(attempts or [])
        super().__init__(
            field,
            message
            or f"{what} has no solution: {self.plain} ({reason}); the "
            "game is unchanged: choose again or spin",
        )


# Planner reasons (regular expressions) -> what a player reads; first match wins (the
# planner's words stay in the record's "planner_reason" and in the attempts).
_PLAIN = (
    ("no free dot of that colour", "every dot of that colour is taken or blocked"),
    ("no reachable dot of that colour", "no dot of that colour is within reach"),
    ("already there", "that limb is already on that dot"),
    ("occupied by", "that dot is taken"),
    ("blocked by the other player", "the other player stands over that dot"),
    ("no static com on the other contacts", "the other limbs cannot hold the body while this one moves"),
    ("no contact left to stand on", "the other limbs cannot hold the body while this one moves"),
    ("no static com within reach", "out of reach (no balanced stance with the limb there)"),
    ("other character", "the body would touch the other player"),
    ("other player", "the body would touch the other player"),
    ("with itself", "its limbs would collide with each other"),
    ("clear of the mat", "the limb cannot lift clear of the mat"),
    ("no static support without it", "the other limbs cannot hold the body without it"),
    ("collides with an obstacle", "the body would touch the mat"),
    ("no com trajectory", "no balanced path for the body within the limbs' reach"),
    (r"\bmat\b", "the body would touch the mat"),  # not the "mat" of "kinematic"
    ("collision", "the body would collide"),
    ("cannot reach its contact", "the limb cannot reach that dot"),
    ("off target", "the limb cannot reach that dot"),
    ("never landed", "the limb cannot reach that dot"),
    ("no time to reach", "the limb cannot reach that dot"),
    ("joint limits", "its joints cannot bend that far"),
    ("joint accelerations", "the limbs would have to jerk"),
    ("drift", "its other limbs would slip off their dots"),
    ("com tracking", "the body cannot follow a balanced path there"),
    ("com height tracking", "the body cannot follow a balanced path there"),
    ("com cannot reach", "no balanced posture with the limb there"),
    ("com outside", "no balanced posture with the limb there"),
    ("com", "the body would lose its balance"),
    ("balance", "the body would lose its balance"),
    ("equilibrium", "the body would lose its balance"),
)


def plain_reason(reason: str | None) -> str:
    """A planner's reason for a failed draw in a player's words."""
    low = (reason or "").lower()
    for key, words in _PLAIN:
        if re.search(key, low):
            return words
    return "no way was found to move the body there"


def draw_text(draw: dict) -> str:
    """'right_hand blue', 'lift left_foot' (a draw or an attempt)."""
    if draw.get("action") == "lift":
        return f"lift {draw['effector']}"
    return f"{draw['effector']} {draw.get('colour') or ''}".strip()


def default_options() -> dict:
    """Every option with its default."""
    return {k: v for k, (v, _doc) in _OPTION_DOCS.items()}


def option_docs() -> dict:
    return {k: doc for k, (_v, doc) in _OPTION_DOCS.items()}


def effectors_of(character: str) -> list[str]:
    return list(_character(character, "players").effector_names)


# ---------------------------------------------------------------------------
# validation


def _character(name, field):
    if not isinstance(name, str) or name not in available_characters():
        raise GameInputError(field, f"unknown character {name!r}; known: {', '.join(available_characters())}")
    return load_character(name)


def _check_options(options) -> dict:
    if options is None:
        options = {}
    if not isinstance(options, dict):
        raise GameInputError("options", "must be an object of option: value")
    out = default_options()
    for key, value in options.items():
        field = f"options.{key}"
        if key not in out:
            raise GameInputError(field, f"unknown option; known: {', '.join(out)}")
        if key in _BOOL_OPTIONS:
            if not isinstance(value, bool):
                raise GameInputError(field, "must be true or false")
        elif key in _INT_OPTIONS:
            if isinstance(value, bool) or not isinstance(value, int):
                raise GameInputError(field, "must be an integer")
        else:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise GameInputError(field, "must be a finite number")
            value = float(value)
        if key in _RANGES:
            lo, hi = _RANGES[key]
            if not lo <= value <= hi:
                raise GameInputError(field, f"must be between {lo} and {hi}, got {value}")
        out[key] = value
    if out["dot_radius"] >= out["spacing"] / 2.0:
        raise GameInputError(
            "options.dot_radius",
            f"must be below spacing / 2 = {out['spacing'] / 2.0:g} so dots do not overlap",
        )
    return out


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < SEED_BOUND:
        raise GameInputError("seed", f"must be an integer in [0, 2**63), got {seed!r}")
    return int(seed)


def _check_state(state) -> None:
    if not isinstance(state, dict) or state.get("version") != VERSION:
        raise GameInputError("game", f"not a version-{VERSION} game state")
    for key in ("seed", "options", "turn", "to_move", "status", "mat", "players", "rng"):
        if key not in state:
            raise GameInputError("game", f"game state lacks {key!r}")
    if state["status"] != "playing":
        raise GameInputError("game", "the game is finished")


# ---------------------------------------------------------------------------
# spinner


def _rng_to_json(rng: np.random.Generator) -> dict:
    st = rng.bit_generator.state
    return {
        "bit_generator": st["bit_generator"],
        "state": {"state": str(st["state"]["state"]), "inc": str(st["state"]["inc"])},
        "has_uint32": int(st["has_uint32"]),
        "uinteger": int(st["uinteger"]),
    }


def _rng_from_json(data: dict) -> np.random.Generator:
    try:
        bg = np.random.PCG64()
        bg.state = {
            "bit_generator": data["bit_generator"],
            "state": {"state": int(data["state"]["state"]), "inc": int(data["state"]["inc"])},
            "has_uint32": int(data["has_uint32"]),
            "uinteger": int(data["uinteger"]),
        }
    except (KeyError, TypeError, ValueError) as exc:
        raise GameInputError("game", f"corrupt spinner state: {exc}") from None
    return np.random.Generator(bg)


LIFT = "lift"  # the second item of a failed lift's key in draw_spin's exclude_pairs


def draw_key(draw: dict) -> tuple[str, str]:
    """What identifies a draw within a turn: (effector, colour) or (effector, "lift")."""
    return (draw["effector"], LIFT if draw["action"] == "lift" else draw["colour"])


def draw_spin(
    rng: np.random.Generator,
    effectors: list[str],
    colours: list[str],
    liftable: set[str],
    lift_probability: float,
    exclude: AbstractSet[str] = frozenset(),
    exclude_pairs: AbstractSet[tuple[str, str]] = frozenset(),
) -> dict:
    """One draw of the spinner: an effector (not in `exclude` while any is left), a colour,
    and "lift" with probability `lift_probability` when the effector is liftable.

    `exclude_pairs` holds the draws already known to fail this turn, (effector, colour) and
    (effector, LIFT): they are never drawn again while another is left.  An effector with
    nothing left to draw is not drawn; one whose lift failed is placed instead (on a colour
    not failed); one whose colours all failed is lifted when its lift is still open.  When
    every draw is excluded the spinner still answers (one already failed: see draw_key).

    Always consumes the same three numbers, so the sequence of draws depends on the seed and
    on how many draws were made, not on which lifts happened to be allowed.
    """

    def open_colours(e):
        return [c for c in colours if (e, c) not in exclude_pairs]

    def lift_open(e):
        return e in liftable and lift_probability > 0.0 and (e, LIFT) not in exclude_pairs

    live = [e for e in effectors if open_colours(e) or lift_open(e)] or list(effectors)
    pool = [e for e in live if e not in exclude] or live
    e = pool[int(rng.integers(len(pool)))]
    u = float(rng.random())
    places = open_colours(e)
    palette = places or list(colours)
    colour = palette[int(rng.integers(len(palette)))]
    lift = e in liftable and u < lift_probability
    if lift and (e, LIFT) in exclude_pairs and places:
        lift = False  # its lift failed this turn: a colour still open instead
    elif not places and lift_open(e):
        lift = True  # every colour failed: its lift is what is left
    if lift:
        return {"effector": e, "colour": None, "action": "lift", "explicit": False}
    return {"effector": e, "colour": colour, "action": "place", "explicit": False}


# ---------------------------------------------------------------------------
# game


def new_game(players=("talos", "hyq"), seed=0, options: dict | None = None) -> dict:
    """A fresh game: mat, both players standing on dots at their ends, spinner seeded."""
    if isinstance(players, str) or not isinstance(players, (list, tuple)) or len(players) != 2:
        raise GameInputError("players", "must be a list of two character names")
    chars = [_character(p, "players") for p in players]
    seed = _check_seed(seed)
    opts = _check_options(options)

    mat = matlib.layout(opts["spacing"], opts["dot_radius"], floor_margin=opts["floor_margin"])
    placed: list[dict] = []
    for i, ch in enumerate(chars):
        heading = 0.0 if i == 0 else math.pi
        taken = {d for p in placed for d in p["contacts"].values() if d}
        try:
            placed.append(
                turn.start_player(ch, i, heading, mat, opts, taken, other=placed[0] if placed else None)
            )
        except turn.StartError as exc:
            raise GameInputError("options.spacing", f"{ch.name} cannot start on this mat: {exc}") from None
    return {
        "version": VERSION,
        "seed": seed,
        "options": opts,
        "turn": 0,
        "to_move": 0,
        "status": "playing",
        "result": None,
        "mat": mat,
        "players": placed,
        "rng": _rng_to_json(np.random.Generator(np.random.PCG64(seed))),
    }


def dot_status(state: dict) -> dict:
    """Every dot as the player to move sees it before choosing, from the rules and the
    planner's cheap reachability checks (no posture is solved, nothing is played):
    {"turn", "player", "dots": {id: {"occupied": {"player", "effector"} | None,
    "blocked": bool}}, "reach": {effector: {id: plain reason or None}}, "lifts": lift_status}.
    A dot whose reason is None may still fail when planned; one with a reason is refused if
    chosen."""

    _check_state(state)
    me = state["to_move"]
    ctx = turn.TurnContext.build(state, me)
    occ = occupied_dots(state)
    dots = {}
    for d in state["mat"]["dots"]:
        who = occ.get(d["id"])
        dots[d["id"]] = {
            "occupied": None if who is None else {"player": who[0], "effector": who[1]},
            "blocked": who is None and ctx.blocked(d["id"]),
        }
    reach = {
        e: {dot: None if why is None else plain_reason(why) for dot, why in turn.dot_reasons(ctx, e).items()}
        for e in ctx.character.effector_names
    }
    return {"turn": state["turn"], "player": me, "dots": dots, "reach": reach, "lifts": _lift_reasons(ctx)}


def lift_status(state: dict) -> dict[str, str | None]:
    """{effector: None if the player to move may lift it now, else why not (player words)}.

    The rule play_turn applies to a lift, told before anything is planned: the limb is on
    the mat, and the other contacts still offer a static COM region within reach at least
    the option `lift_margin` deep. A lift with None may still fail when planned."""
    _check_state(state)
    return _lift_reasons(turn.TurnContext.build(state, state["to_move"]))


def _lift_reasons(ctx: turn.TurnContext) -> dict[str, str | None]:
    names = ctx.character.effector_names
    if not ctx.options["lift_spins"]:
        return dict.fromkeys(names, "lifting is off in this game")
    depths, liftable = ctx.lift_depths(), ctx.liftable()
    out: dict[str, str | None] = {}
    for e in names:
        depth = depths.get(e)
        if e not in depths:
            out[e] = "it is not on the mat"
        elif e in liftable:
            out[e] = None
        elif depth is None or depth <= 0.0:
            out[e] = "the other limbs cannot hold the body up without it"
        else:
            out[e] = (
                f"the other limbs cannot hold the body up without it (they leave {100 * depth:.1f} cm "
                f"of room for its balance, {100 * ctx.options['lift_margin']:g} cm needed)"
            )
    return out


# The paper's motion styles (section 7.3): which transition points the COM goes through.
STYLES = {
    "nearest": "steady: the body moves as little as it can (the default)",
    "tired": "lazy: the shortest way for the body to where it ends",
    "groovy": "groovy: the hips swing out sideways",
    "lowest": "low: the body crouches on the way",
    "right": "to the right: the body leans to its right",
}


def play_turn(
    state: dict,
    effector: str | None = None,
    dot: str | None = None,
    *,
    action: str | None = None,
    respin: bool = False,
    style: str = "nearest",
) -> tuple[dict, records.MoveRecord]:
    """Play one turn for the player to move.  Never mutates `state`.

    Raises GameInputError for bad input and MoveInfeasible for a chosen move with no
    solution (an effector and dot, a lift, or -- without `respin` -- an effector on the
    spinner's colour); in both cases nothing was played.
    """

    _check_state(state)
    if not isinstance(respin, bool):
        raise GameInputError("respin", "must be true or false")
    if style not in STYLES:
        raise GameInputError("style", f"unknown style {style!r}; styles: {', '.join(STYLES)}")
    st = copy.deepcopy(state)
    me = st["to_move"]
    player = st["players"][me]
    ch = _character(player["character"], "game")
    opts = st["options"]
    explicit = _explicit_draw(st, ch, effector, dot, action)
    if respin and (explicit is not None):
        raise GameInputError(
            "respin",
            "a chosen dot or lift is played as chosen or refused; "
            "respin applies to an effector given without a dot",
        )
    rng = _rng_from_json(st["rng"])
    ctx = turn.TurnContext.build(st, me)
    ctx.style = style
    if explicit is not None and explicit["action"] == "lift" and effector not in ctx.liftable():
        # the rule the spinner follows for lifts (see the module docstring), told, not planned
        attempt = {**explicit, "result": "no static support without it", "candidates": []}
        raise MoveInfeasible(
            "effector",
            f"the remaining contacts offer no static support without it "
            f"(a COM region {100 * opts['lift_margin']:.0f} cm deep)",
            [attempt],
            f"lifting {effector}",
        )
    attempts, played = _draws(ctx, st, ch, rng, explicit, effector, dot, respin)
    st["rng"] = _rng_to_json(rng)
    record = {"turn": st["turn"], "player": me, "character": player["character"], "style": style}
    if played is None:
        _fell(st, record, attempts, ctx)
    else:
        spin, res, k = played
        record.update(_played_record(spin, res, k, attempts, ctx))
        st["players"][me] = res.player
    st["turn"] += 1
    if st["status"] == "playing":
        st["to_move"] = 1 - me
    return st, typing.cast(records.MoveRecord, record)


def _draws(ctx, st, ch, rng, explicit, effector, dot, respin):
    """(attempts, (spin, result, draw index) of the move played or None): the turn's draws,
    the chosen one first, then the spinner's until one is answered or none is left; the
    deferred remedies last (see Two passes). A chosen move with no solution raises
    MoveInfeasible (nothing played)."""

    opts = st["options"]
    attempts, tried, failed, deferred = [], set(), set(), []
    for k in range(1 + opts["max_respins"]):
        if k == 0 and explicit is not None:
            spin = explicit
        elif k == 0 and effector is not None:
            # effector chosen, colour from the spinner
            spin = draw_spin(rng, [effector], st["mat"]["columns"], set(), 0.0)
            spin["explicit"] = True
        else:
            spin = draw_spin(
                rng,
                list(ch.effector_names),
                st["mat"]["columns"],
                ctx.liftable(),
                opts["lift_probability"] if opts["lift_spins"] else 0.0,
                exclude=tried,
                exclude_pairs=failed,
            )
            if draw_key(spin) in failed:
                break  # every draw failed already: nothing new to ask this turn
        tried.add(spin["effector"])
        # A draw the player chose gets every remedy at once; the spinner's get the cheap
        # first pass (see the module docstring: Two passes)
        chosen = k == 0 and effector is not None
        res = turn.attempt(ctx, spin, dot if (k == 0 and explicit is not None) else None, retries=chosen)
        reason = res.reason
        if not res.ok and k == 0 and explicit is not None and dot is not None:
            # the chosen dot's own reason (occupied, blocked, out of reach, ...) when it has one
            reason = next((c["result"] for c in res.candidates if c["dot"] == dot and c["result"]), reason)
        attempts.append(
            {
                "effector": spin["effector"],
                "colour": spin["colour"],
                "action": spin["action"],
                "explicit": spin["explicit"],
                "result": "moved" if res.ok else reason,
                "candidates": res.candidates,
            }
        )
        if res.ok:
            return attempts, (spin, res, k)
        if k == 0 and effector is not None and (explicit is not None or not respin):
            raise MoveInfeasible(
                "dot" if dot is not None else "effector",
                reason or "no solution",
                attempts,
                _chosen_text(effector, dot, explicit, spin),
            )
        failed.add(draw_key(spin))
        if res.deferred:
            deferred.append((k, spin))
    return attempts, _second_pass(ctx, deferred, attempts)


def _chosen_text(effector, dot, explicit, spin) -> str:
    if explicit is None:
        return f"{effector} on the spinner's colour {spin['colour']}"
    if spin["action"] == "lift":
        return f"lifting {effector}"
    return f"{effector} on {dot}"


def _fell(st, record, attempts, ctx) -> None:
    """The turn's record and the game's end when no draw could be played: the player falls."""

    me = st["to_move"]
    player = st["players"][me]
    spin = attempts[0]
    # the keys in the order of a played move's record (planner/game/records.py)
    record.update(
        {
            "spin": {k: spin[k] for k in ("effector", "colour", "action", "explicit")},
            "attempts": attempts,
            "outcome": "fell",
            "respun_because": None,
            "phases": [],
            "transitions": [],
            "com_curve": {"pieces": [], "switch_times": []},
            "motion": {
                "rate": st["options"]["motion_rate"],
                "times": [],
                "curve_times": [],
                "q": [],
                "com": [],
            },
            "validation": {},
            "dot": None,
            "timings_ms": turn.sum_timings(list(ctx.timings)),
        }
    )
    player["fallen"] = True
    st["status"] = "finished"
    st["result"] = {
        "winner": 1 - me,
        "loser": me,
        "reason": f"{player['character']} (player {me}) has no feasible move: "
        + "; ".join(f"{a['effector']} {a['colour'] or a['action']}: {a['result']}" for a in attempts),
    }


def _played_record(spin, res, k, attempts, ctx) -> dict:
    """The record's fields of a played move (the draw, whether and why it was respun, the
    move itself and the turn's timings)."""

    first = attempts[0]
    out = {
        "spin": spin,
        "attempts": attempts,
        "outcome": "moved" if k == 0 else "respun",
        "respun_because": None
        if k == 0
        else {
            "effector": first["effector"],
            "colour": first["colour"],
            "action": first["action"],
            "explicit": first["explicit"],
            "reason": plain_reason(first["result"]),
            "planner_reason": first["result"],
            "text": f"{draw_text(first)}: {plain_reason(first['result'])}",
        },
    }
    out.update(res.record)
    out["timings_ms"] = turn.sum_timings(ctx.timings)
    return out


def _second_pass(ctx, deferred: list, attempts: list):
    """(spin, result, draw index) of the first deferred draw that its remedies answer, the
    attempts updated with what each now gave; None when none does (see Two passes)."""

    for k, spin in deferred:
        res = turn.attempt(ctx, spin, None, retries=True)
        attempts[k].update({"result": "moved" if res.ok else res.reason, "candidates": res.candidates})
        if res.ok:
            return spin, res, k
    return None


def _explicit_draw(st, ch, effector, dot, action):
    """Validate an explicit move; None when the spinner (or its colour) decides."""
    opts = st["options"]
    if action is not None and action not in ("place", "lift"):
        raise GameInputError("action", "must be 'place' or 'lift'")
    if effector is None:
        if dot is not None:
            raise GameInputError("effector", "a dot was given without the effector to put on it")
        if action is not None:
            raise GameInputError("effector", "an action was given without an effector")
        return None
    if effector not in ch.effectors:
        raise GameInputError(
            "effector", f"{ch.name} has no effector {effector!r}; it has {', '.join(ch.effector_names)}"
        )
    player = st["players"][st["to_move"]]
    if action == "lift":
        if not opts["lift_spins"]:
            raise GameInputError("action", "lifting is off in this game (option lift_spins)")
        if dot is not None:
            raise GameInputError("dot", "a lift takes no dot")
        if player["contacts"].get(effector) is None:
            raise GameInputError("effector", f"{effector} is not on the mat, it cannot be lifted")
        return {"effector": effector, "colour": None, "action": "lift", "explicit": True}
    if dot is None:
        return None
    table = matlib.dot_table(st["mat"])
    if not isinstance(dot, str) or dot not in table:
        raise GameInputError("dot", f"unknown dot {dot!r}; dots are <colour>-<row>, e.g. red-0")
    occ = occupied_dots(st)
    if dot in occ:
        who, e = occ[dot]
        whose = "its own" if who == st["to_move"] else "the other player's"
        raise GameInputError("dot", f"{dot} is occupied by {whose} {e}")

    if turn.dot_blocked(st, st["to_move"], dot):
        raise GameInputError("dot", f"{dot} is blocked: the other player stands over it")
    return {"effector": effector, "colour": table[dot]["colour"], "action": "place", "explicit": True}


def public_state(state: dict) -> dict:
    """What clients see: everything but the spinner's generator state."""
    return {k: copy.deepcopy(v) for k, v in state.items() if k != "rng"}


def move_record_summary(record: records.MoveRecord) -> records.MoveSummary:
    """The record without its frames (for API replies)."""
    return typing.cast(records.MoveSummary, {k: v for k, v in record.items() if k != "motion"})
