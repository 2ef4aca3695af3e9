"""HTTP client of the twister service, for scripts and `twister play --url URL`.

`RemoteSession(url)` has the interface of planner.game.scripted's sessions -- start(players, seed,
options) -> public state, turn() -> (public state, move record) -- so a scripted game prints
the same lines whether it runs in-process or through the service. Bad input comes back as
planner.game.engine.GameInputError (the field the server named), a chosen move with no solution
as planner.game.engine.MoveInfeasible (the game unchanged); anything else the service or the
network refuses is a ServiceError. Standard library only.
"""

from __future__ import annotations

import json
import time
import urllib.error
import urllib.parse
import urllib.request

from planner.game.engine import GameInputError, MoveInfeasible


class ServiceError(RuntimeError):
    def __init__(self, status: int | None, error: str, message: str, field: str | None = None):
        super().__init__(f"{status or 'no answer'} {error}: {message}")
        self.status, self.error, self.message, self.field = status, error, message, field


class Client:
    """Thin JSON-over-HTTP calls; one method per endpoint."""

    def __init__(self, url: str, timeout: float = 300.0, retries: int = 2):
        parsed = urllib.parse.urlparse(url)
        if parsed.scheme not in ("http", "https") or not parsed.netloc:
            raise GameInputError("url", f"expected http://host:port, got {url!r}")
        self.base = url.rstrip("/")
        self.timeout = timeout
        self.retries = retries

    def request(self, method: str, path: str, body=None, token: str | None = None, raw: bool = False):
        data = None if body is None else json.dumps(body).encode()
        headers = {"Accept": "application/json"}
        if data is not None:
            headers["Content-Type"] = "application/json"
        if token:
            headers["Authorization"] = f"Bearer {token}"
        for attempt in range(self.retries + 1):
            req = urllib.request.Request(self.base + path, data=data, method=method, headers=headers)
            try:
                with urllib.request.urlopen(req, timeout=self.timeout) as resp:
                    payload = resp.read()
                    return payload if raw else json.loads(payload or b"null")
            except urllib.error.HTTPError as exc:
                err = _error_body(exc)
                # a lost worker is transient (the server restarts its pool): retry
                if exc.code == 503 and attempt < self.retries:
                    time.sleep(float(exc.headers.get("Retry-After") or 1))
                    continue
                if exc.code == 422 and err.get("error") == "infeasible":
                    raise MoveInfeasible(
                        err.get("field") or "effector",
                        err.get("planner_reason") or err.get("reason") or "",
                        err.get("attempts"),
                        message=err.get("message"),
                    ) from None
                if exc.code in (400, 422) and err.get("field"):
                    raise GameInputError(err["field"], err.get("message", "")) from None
                raise ServiceError(
                    exc.code, err.get("error", "http_error"), err.get("message", exc.reason), err.get("field")
                ) from None
            except (urllib.error.URLError, ConnectionError, TimeoutError) as exc:
                reason = getattr(exc, "reason", exc)
                raise ServiceError(None, "unreachable", f"{self.base}: {reason}") from None

    # endpoints
    def health(self) -> dict:
        return self.request("GET", "/healthz")

    def characters(self) -> dict:
        return self.request("GET", "/api/characters")

    def create_game(self, players=("talos", "hyq"), seed: int = 0, options: dict | None = None) -> dict:
        body = {"players": list(players), "seed": seed, **(options or {})}
        return self.request("POST", "/api/games", body)

    def game(self, game_id: str) -> dict:
        return self.request("GET", f"/api/games/{_q(game_id)}")

    def play(
        self,
        game_id: str,
        token: str,
        effector: str | None = None,
        dot: str | None = None,
        action: str | None = None,
        turn: int | None = None,
        respin: bool = False,
    ) -> dict:
        """One turn; a chosen move with no solution raises MoveInfeasible (game unchanged).
        `respin`: an effector without a dot may be respun by the spinner."""
        body = {
            k: v
            for k, v in (("effector", effector), ("dot", dot), ("action", action), ("turn", turn))
            if v is not None
        }
        if respin:
            body["respin"] = True
        return self.request("POST", f"/api/games/{_q(game_id)}/moves", body, token)

    def move(self, game_id: str, turn: int) -> dict:
        return self.request("GET", f"/api/games/{_q(game_id)}/moves/{int(turn)}")

    def motion(self, game_id: str, turn: int) -> dict:
        return self.request("GET", f"/api/games/{_q(game_id)}/moves/{int(turn)}/motion")


class RemoteSession:
    """A planner.game.scripted Session played through the service at `url`."""

    def __init__(self, url: str, with_motion: bool = True, client: Client | None = None):
        self.client = client or Client(url)
        self.with_motion = with_motion
        self.game_id: str | None = None
        self.token: str | None = None
        self.state: dict | None = None

    @property
    def view_url(self) -> str | None:
        return None if self.game_id is None else f"{self.client.base}/games/{self.game_id}"

    def start(self, players, seed: int, options: dict) -> dict:
        out = self.client.create_game(players, seed, options)
        self.game_id, self.token, self.state = out["id"], out["token"], out["state"]
        return self.state

    def turn(
        self,
        effector: str | None = None,
        dot: str | None = None,
        action: str | None = None,
        respin: bool = False,
    ) -> tuple[dict, dict]:
        if self.game_id is None:
            raise RuntimeError("start() the session first")
        # `turn` makes a retried request harmless: the server answers 409 instead of playing twice
        # (the ignores: game_id, token and state are set by start())
        record = self.client.play(
            self.game_id,
            self.token,  # type: ignore[arg-type]
            effector,
            dot,
            action,
            turn=self.state["turn"],  # type: ignore[index]
            respin=respin,
        )
        if self.with_motion:
            record = _with_motion(record, self.client.motion(self.game_id, record["turn"]))
        self.state = self.client.game(self.game_id)["state"]
        return self.state, record


def _with_motion(record: dict, motion: dict) -> dict:
    """The record with its motion back where the engine puts it (after com_curve), so that
    JSON lines print identically to in-process play."""
    out = {}
    for k, v in record.items():
        out[k] = v
        if k == "com_curve":
            out["motion"] = motion
    out.setdefault("motion", motion)
    return out


def _q(s: str) -> str:
    return urllib.parse.quote(s, safe="")


def _error_body(exc: urllib.error.HTTPError) -> dict:
    try:
        body = json.loads(exc.read() or b"{}")
        return body if isinstance(body, dict) else {}
    except ValueError:
        return {}
