"""The authors' C++ library as a test oracle, run in a child process.

hpp_centroidal_dynamics only loads with LD_LIBRARY_PATH set at process start, which
pytest's own process cannot get, so every query goes through one subprocess call.
"""
from __future__ import annotations

import functools

import pytest

from planner.bench.equilibrium import hpp_case, run_hpp  # noqa: F401  (re-exported)


@functools.lru_cache(maxsize=1)
def _probe() -> str | None:
    _, why = run_hpp([], ["classify"], timeout=120.0)
    return why


def hpp_or_skip(cases, want, mass):
    """Results of the C++ library for `cases`, or skip the calling test with the reason."""
    why = _probe()
    if why is not None:
        pytest.skip(f"oracle unavailable: {why}")
    out, why = run_hpp(cases, want, mass=mass)
    if out is None:
        pytest.skip(f"oracle unavailable: {why}")
    return out
