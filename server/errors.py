"""The service's JSON errors: `ApiError` (an HTTP status, an error code, the field at fault and a
message, answered as `{"error": code, "field": name-or-null, "message": text}`) and the one
mapping from a worker call's failures (server.workers) to it, used by every route that calls a
worker: creating a game, playing a turn, and the read-only routes (server.api.call), and by
the turns remote workers compute (server/cluster.py makes their outcomes exceptions again).
"""

from __future__ import annotations

from collections.abc import Callable

from server.workers import InputError, MoveInfeasible, PlannerError, WorkerLost


class ApiError(Exception):
    def __init__(
        self,
        status: int,
        error: str,
        message: str,
        field: str | None = None,
        headers: dict | None = None,
        extra: dict | None = None,
    ):
        super().__init__(message)
        self.status, self.error, self.message, self.field = status, error, message, field
        self.headers = headers or {}
        self.extra = extra or {}


# What a worker call may raise as an outcome (anything else is a bug: a 500)
WORKER_FAILURES = (InputError, PlannerError, WorkerLost)


def worker_error(
    exc: Exception,
    *,
    planner: str = "",
    field: Callable[[str], str] | None = None,
    turn: bool = False,
    turn_timeout: float | None = None,
) -> ApiError:
    """The ApiError answering a worker call's failure `exc`.

    `planner` prefixes a PlannerError's text; `field` renames an InputError's field (the new
    game's options are top-level fields of its body). `turn` is the turn route's: there a
    TimeoutError is the turn running past `turn_timeout` (s; 504), a chosen move with no
    solution answers with its reasons and attempts, and an input error on the game itself
    (field "game") is a conflict (409).
    """
    if turn and isinstance(exc, TimeoutError):
        return ApiError(
            504,
            "turn_timeout",
            f"the turn took longer than {turn_timeout:g} s; the game is unchanged, try again",
            None,
        )
    if turn and isinstance(exc, MoveInfeasible):
        return ApiError(
            422,
            "infeasible",
            exc.message,
            exc.field,
            extra={"reason": exc.plain, "planner_reason": exc.reason, "attempts": exc.attempts},
        )
    if isinstance(exc, InputError):
        status = 409 if turn and exc.field == "game" else 422
        return ApiError(status, "invalid", exc.message, field(exc.field) if field else exc.field)
    if isinstance(exc, PlannerError):
        return ApiError(422, "planner_failed", f"{planner}{exc}")
    if isinstance(exc, WorkerLost):
        return ApiError(503, "worker_lost", str(exc), None, {"Retry-After": "1"})
    raise TypeError(f"not a worker failure: {exc!r}") from exc
