"""What a turn hands to the service and the store: the move record and its parts, as
TypedDicts. The dicts are the JSON as it is stored and sent (these types describe them, they
add nothing at run time); the service declares them as its response models, so /docs shows
what a move returns.

typing_extensions' TypedDict: pydantic reads TypedDicts from it on Python < 3.12. No
`from __future__ import annotations` here: TypedDict must see NotRequired to leave a key
out of the required ones."""

from typing import Literal, NotRequired

from typing_extensions import TypedDict


class Spin(TypedDict):
    """A draw: an effector and a colour (a lift has none), and whether the player chose it."""

    effector: str
    colour: str | None
    action: Literal["place", "lift"]
    explicit: bool


class Candidate(TypedDict):
    """A dot of the draw's colour and what became of it ("moved", or why not; null: not tried)."""

    dot: str
    result: str | None


class Attempt(Spin):
    """One draw of the turn: "moved", or why it was not played."""

    result: str | None
    candidates: list[Candidate]


class RespunBecause(Spin):
    """Why the turn's first draw was not played (in words for players, and the planner's)."""

    reason: str
    planner_reason: str | None
    text: str


class ContactRecord(TypedDict):
    """A contact of a phase: its frame (rotation, translation), the points that carry the
    weight and the friction coefficient."""

    effector: str
    rotation: list[list[float]]
    translation: list[float]
    points: list[list[float]]
    friction: float


class TransitionRecord(TypedDict):
    """A transition point of the COM curve: its slack (QP (13)) and how deep inside the static
    region it lies (m; null when the region has no interior)."""

    point: list[float]
    slack: float
    depth: float | None


class CurvePiece(TypedDict):
    control_points: list[list[float]]
    duration: float


class ComCurveRecord(TypedDict):
    """The 2PAC COM curve: its Bezier pieces and the contact switch times."""

    pieces: list[CurvePiece]
    switch_times: list[float]


class MotionRecord(TypedDict):
    """The frames of a move (GET .../motion): per frame its time, the COM curve's time it was
    made for, the configuration, the whole-body COM and the effectors in contact."""

    rate: float | None
    times: list[float]
    curve_times: list[float]
    q: list[list[float]]
    com: list[list[float]]
    contacts: NotRequired[list[list[str]]]


class Validation(TypedDict, total=False):
    """The played move's figures (empty when the player fell); null where a figure has no
    finite value."""

    dynamic_validity: float | None
    frames_valid: float | None
    swing_frames_valid: float | None
    invalid_frames: int
    worst_frame_margin: float | None
    worst_frame_outside: float | None
    worst_frame_time: float | None
    min_transition_depth: float | None
    com_curve: str
    min_distance_other: float | None
    min_distance_mat: float | None
    min_distance_self: float | None
    max_stance_drift: float | None
    max_com_error: float | None
    touchdown_error: float | None
    joint_limit_margin: float | None
    collisions: bool
    collision_frames: int
    max_slack: float | None
    duration: float | None


class Timings(TypedDict):
    """Milliseconds the turn spent per stage, every draw included."""

    planning: float
    transition: float
    ik: float
    validation: float
    total: float


class MoveSummary(TypedDict):
    """A move as the API returns it: the record without its frames."""

    # in the order the engine writes them (the service's replies keep it): a record with its
    # frames has `motion` after com_curve
    turn: int
    player: int
    character: str
    style: str
    spin: Spin
    attempts: list[Attempt]
    outcome: Literal["moved", "respun", "fell"]
    respun_because: RespunBecause | None
    phases: list[list[ContactRecord]]
    transitions: list[TransitionRecord]
    com_curve: ComCurveRecord
    validation: Validation
    dot: str | None
    timings_ms: Timings


class MoveRecord(MoveSummary):
    """A move as the engine returns it."""

    motion: MotionRecord
