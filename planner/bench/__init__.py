"""Run the benchmarks and print one JSON object per figure.

Each section is a module with a function `run() -> Iterable[dict]` yielding figures made by
`figure(...)`. The planner's sections are `planner.bench.<section>`; the service's live in
`server.bench`, which runs them all as `twister bench` (the planner knows nothing of HTTP).
"""

from __future__ import annotations

import importlib
import json
import os
import statistics
import subprocess
import sys
import time

# section -> module; run in this order
SECTIONS = {
    name: f"planner.bench.{name}"
    for name in ("equilibrium", "transition", "croc", "motion", "game", "growth", "exhaustive")
}
# `exhaustive` (an offline search, see its module) runs only when named
ON_DEMAND = ("exhaustive",)


def figure(
    name: str,
    value: float,
    unit: str,
    baseline: str | None = None,
    baseline_value: float | None = None,
    **extra,
) -> dict:
    out = {"name": name, "value": value, "unit": unit}
    if baseline is not None and baseline_value is not None:
        out["baseline"] = baseline
        out["baseline_value"] = baseline_value
        out["ratio"] = (value / baseline_value) if baseline_value else None
    out.update(extra)
    return out


def median_time(fn, repeat: int, warmup: int = 3) -> float:
    """Median wall time of `fn()` in seconds."""

    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples)


def cmeel_environment(library: str) -> dict | None:
    """Environment letting a child process load the authors' C++ library whose shared
    object starts with `library` (installed by pip under cmeel.prefix/lib), or None."""

    for entry in sys.path:
        lib = os.path.join(entry, "cmeel.prefix", "lib")
        if os.path.isdir(lib) and any(f.startswith(library) for f in os.listdir(lib)):
            env = dict(os.environ)
            env["LD_LIBRARY_PATH"] = lib + os.pathsep + env.get("LD_LIBRARY_PATH", "")
            return env
    return None


def run_child(script: str, payload: dict, env: dict, name: str, timeout: float):
    """(the JSON that `script`, run by this interpreter in a child process with `env` and
    `payload` as JSON on its stdin, prints; None) or (None, why it failed): how the benches
    time the authors' C++ libraries without loading them here."""

    try:
        proc = subprocess.run(
            [sys.executable, "-c", script],
            input=json.dumps(payload),
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        return None, f"{name} worker failed: {exc}"
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-1:] or ["(no output)"]
        return None, f"{name} worker failed: {tail[0]}"
    return json.loads(proc.stdout), None


def add_arguments(parser, sections: dict[str, str] = SECTIONS) -> None:
    default = [s for s in sections if s not in ON_DEMAND]
    parser.add_argument(
        "sections",
        nargs="*",
        metavar="SECTION",
        help=f"sections to run (default: {', '.join(default)}; "
        f"also: {', '.join(s for s in sections if s in ON_DEMAND)})",
    )


def main(args, sections: dict[str, str] = SECTIONS) -> int:
    wanted = args.sections or [s for s in sections if s not in ON_DEMAND]
    unknown = [s for s in wanted if s not in sections]
    if unknown:
        print(f"unknown section(s): {', '.join(unknown)}; known: {', '.join(sections)}", file=sys.stderr)
        return 2
    for section in wanted:
        mod = importlib.import_module(sections[section])
        t0 = time.perf_counter()
        for fig in mod.run():
            print(json.dumps(fig), flush=True)
        print(json.dumps({"section": section, "seconds": round(time.perf_counter() - t0, 2)}), flush=True)
    return 0
