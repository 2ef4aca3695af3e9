"""`/metrics` in the Prometheus text format (version 0.0.4), written here in a few lines rather
than with a client library: counters, one histogram, and gauges read when scraped.

Per process: each replica counts what it served (the turns it took, the errors it answered);
a Prometheus server sums the replicas. Queue depth and live workers are the shared Redis's.
"""

from __future__ import annotations

import threading

TURN_BUCKETS = (0.1, 0.25, 0.5, 1.0, 2.0, 3.0, 5.0, 10.0, 20.0, 60.0, 120.0)


class Metrics:
    def __init__(self):
        self._lock = threading.Lock()
        self.turns = 0
        self.turn_buckets = [0] * len(TURN_BUCKETS)
        self.turn_sum = 0.0
        self.errors: dict[str, int] = {}

    def turn(self, seconds: float) -> None:
        """A turn computed and recorded, `seconds` from the request to the record."""
        with self._lock:
            self.turns += 1
            self.turn_sum += seconds
            for k, bound in enumerate(TURN_BUCKETS):
                if seconds <= bound:
                    self.turn_buckets[k] += 1

    def error(self, kind: str) -> None:
        """An error answered (its JSON `error` code: busy, infeasible, storage_error, ...)."""
        with self._lock:
            self.errors[kind] = self.errors.get(kind, 0) + 1

    def render(self, gauges: dict[str, tuple[str, float | None]]) -> str:
        """The text exposition; `gauges`: name -> (help, value or None when unknown)."""
        with self._lock:
            out = [
                "# HELP twister_turns_total Turns computed and recorded by this replica.",
                "# TYPE twister_turns_total counter",
                f"twister_turns_total {self.turns}",
                "# HELP twister_turn_seconds Time from a move request to its record.",
                "# TYPE twister_turn_seconds histogram",
            ]
            for bound, n in zip(TURN_BUCKETS, self.turn_buckets, strict=True):
                out.append(f'twister_turn_seconds_bucket{{le="{bound:g}"}} {n}')
            out += [
                f'twister_turn_seconds_bucket{{le="+Inf"}} {self.turns}',
                f"twister_turn_seconds_sum {self.turn_sum:.6f}",
                f"twister_turn_seconds_count {self.turns}",
                "# HELP twister_errors_total Error answers by kind (the JSON error code).",
                "# TYPE twister_errors_total counter",
            ]
            for kind, n in sorted(self.errors.items()):
                out.append(f'twister_errors_total{{kind="{_label(kind)}"}} {n}')
        for name, (text, value) in gauges.items():
            if value is None:
                continue
            out += [f"# HELP {name} {text}", f"# TYPE {name} gauge", f"{name} {value:g}"]
        return "\n".join(out) + "\n"


def _label(value: str) -> str:
    return value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")


METRICS = Metrics()
