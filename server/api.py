"""What the routes share: request bodies and path parameters, the token check's pieces, the
JSON error body, and the mapping of worker failures for read-only routes (`call`)."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path
from typing import Annotated, Literal

import meshcat
from fastapi import Path as PathParam
from fastapi.responses import JSONResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictFloat, StrictInt, create_model
from typing_extensions import TypedDict

from planner.game import engine as game, records
from planner.game.settings import SEED_BOUND
from server import live
from server.errors import WORKER_FAILURES, ApiError, worker_error

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"


GAME_ID, MAX_TURN = live.GAME_ID, live.MAX_TURN


def meshcat_viewer_js() -> Path:
    return Path(meshcat.__file__).resolve().parent / "viewer" / "dist" / "main.min.js"


def error_response(status, error, message, field=None, headers=None, extra=None):
    return JSONResponse(
        {"error": error, "field": field, "message": message, **(extra or {})},
        status_code=status,
        headers=headers,
    )


GameId = Annotated[str, PathParam(pattern=GAME_ID, description="game id")]


Turn = Annotated[int, PathParam(ge=0, le=MAX_TURN, description="turn number, from 0")]


# -- request bodies -----------------------------------------------------------------------------
_OPTION_TYPES = {bool: StrictBool, int: StrictInt, float: StrictFloat}  # StrictFloat takes ints too


def _new_game_model():
    docs = game.option_docs()
    fields = {
        "players": (
            list[Annotated[str, Field(min_length=1, max_length=64)]],
            Field(
                default=["talos", "hyq"],
                min_length=2,
                max_length=2,
                description="the two characters, player 0 first (see /api/characters)",
            ),
        ),
        "seed": (
            StrictInt,
            Field(default=0, ge=0, lt=SEED_BOUND, description="seed of the spinner: same seed, same game"),
        ),
    }
    for key, default in game.default_options().items():
        typ = _OPTION_TYPES[type(default)]
        fields[key] = (
            typ | None,
            Field(default=None, description=f"{docs.get(key, '')} (default {default})"),
        )
    return create_model("NewGame", __config__=ConfigDict(extra="forbid"), **fields)


NewGame = _new_game_model()


class MoveRequest(BaseModel):
    """Empty body: spin and play (a draw with no solution is respun by the spinner). Or choose
    the effector and the dot (or a lift) yourself: played as chosen, or 422 `infeasible` with
    the reason and the game unchanged. An effector without a dot takes the spinner's colour;
    it is respun only with `"respin": true`, else refused like a chosen move."""

    model_config = ConfigDict(extra="forbid")
    effector: Annotated[str, Field(min_length=1, max_length=64)] | None = Field(
        default=None, description="effector of the player to move; without dot the spinner picks the colour"
    )
    dot: Annotated[str, Field(min_length=1, max_length=64)] | None = Field(
        default=None, description="dot id '<colour>-<row>', e.g. red-2 (needs effector)"
    )
    action: Literal["place", "lift"] | None = Field(
        default=None, description="'lift' takes the effector off the mat (option lift_spins)"
    )
    respin: StrictBool = Field(
        default=False,
        description="with an effector and no dot: when the spinner's colour has "
        "no solution, let the spinner respin (another effector and "
        "colour, as for a spin) instead of answering 422 infeasible; "
        "the move record's respun_because then says why. Not with a "
        "dot or a lift",
    )
    # the styles are read from game.STYLES at run time; pydantic takes it
    style: Literal[tuple(game.STYLES)] | None = Field(  # type: ignore[valid-type]
        default=None,
        description="the move's style, the transition points' cost of the paper "
        "(section 7.3): "
        + "; ".join(f"{k}: {v}" for k, v in game.STYLES.items())
        + ". Recorded in the move record's style",
    )
    turn: Annotated[StrictInt, Field(ge=0, le=MAX_TURN)] | None = Field(
        default=None,
        description="expected turn number: 409 if the game is elsewhere (safe retries for scripts)",
    )


def storage_error(exc: Exception) -> ApiError:
    return ApiError(
        503,
        "storage_error",
        f"the database failed: {' '.join(str(exc).split())}; nothing was changed, retry later",
        None,
        {"Retry-After": "5"},
    )


def bearer_credentials(header: str | None) -> HTTPAuthorizationCredentials | None:
    """What HTTPBearer(auto_error=False) makes of an Authorization header."""
    scheme, _, token = (header or "").partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        return None
    return HTTPAuthorizationCredentials(scheme=scheme, credentials=token.strip())


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def field_of(error: dict) -> str | None:
    if error.get("type") == "json_invalid":
        return "body"  # its loc holds a character position, not a field
    parts = [str(p) for p in error.get("loc", ()) if p not in ("body", "query", "path", "header")]
    return ".".join(parts) or ("body" if "body" in error.get("loc", ()) else None)


bearer = HTTPBearer(auto_error=False, description="the token returned when the game was created")


async def call(coro):
    """Await a worker call from a read-only route, mapping worker failures to JSON errors."""
    try:
        return await coro
    except WORKER_FAILURES as exc:
        raise worker_error(exc) from None


def option_field(field: str) -> str:
    # options are top-level fields of POST /api/games
    return field[len("options.") :] if field.startswith("options.") else field


def valid_id(game_id: str) -> bool:
    return re.fullmatch(GAME_ID, game_id) is not None


class MoveList(TypedDict):
    moves: list[records.MoveSummary]


# -- GET /api/games/{id}/dots -------------------------------------------------------------------
class DotOccupant(BaseModel):
    player: int = Field(description="the player (0 or 1) whose limb is on the dot")
    effector: str = Field(description="that limb (see /api/characters)")


class DotInfo(BaseModel):
    occupied: DotOccupant | None = Field(description="whose limb is on the dot; null when free")
    blocked: bool = Field(description="the other player stands or hangs over the dot")


class DotStatus(BaseModel):
    """What the player to move may choose, before anything is planned (game.dot_status): the
    rules and the planner's cheap checks, so a dot or lift with null may still be refused
    when planned; one with a reason is refused if chosen."""

    turn: int = Field(description="the turn these verdicts are for")
    player: int | None = Field(description="the player to move; null when the game is finished")
    dots: dict[str, DotInfo] = Field(description="every dot by id ('<colour>-<row>')")
    reach: dict[str, dict[str, str | None]] = Field(
        description="per limb, per dot id: why that limb cannot go there (player words), or null "
        "for a dot it may try"
    )
    lifts: dict[str, str | None] = Field(
        description="per limb: null when it may be lifted now (game option lift_spins), else why "
        "not (player words): it is not on the mat, lifting is off in this game, or the other "
        "limbs would not leave a balanced stance at least lift_margin deep (the rule a lift is "
        "refused by)"
    )
