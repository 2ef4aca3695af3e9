"""Issue 12, defect 3 (rest): the move views kept for later viewers are bounded in bytes, not only
in entries (twister serve --view-cache-bytes); the memory they hold is measured (tracemalloc)."""
from __future__ import annotations

import gc
import os
import tracemalloc

import pytest

from server.limits import Limits, from_args
from server.viewcache import ViewCache

MB = 1 << 20


def heavy_view(turn: int) -> dict:
    """A view the size of a move at the largest allowed options: 360 frames of 7.5 kB."""
    return {"turn": turn, "player": 0, "rate": 100.0, "overlay": os.urandom(10_000),
            "frames": [os.urandom(7_500) for _ in range(360)], "final": os.urandom(7_500)}


def held_after(cache_factory, n: int = 8) -> int:
    gc.collect()
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        cache = cache_factory()
        for turn in range(n):
            cache.put(("g", turn), heavy_view(turn))
        gc.collect()
        return tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()


def test_eight_heavy_views_are_held_to_the_byte_budget():
    held = held_after(lambda: ViewCache(8, 6 * MB))
    print(f"8 views of 2.7 MB with --view-cache-bytes 6 MB: {held / MB:.1f} MB held")
    assert held <= 6.5 * MB
    unbounded = held_after(lambda: ViewCache(8, 1 << 40))   # entries only: what it was
    assert unbounded > 20 * MB


def test_the_newest_views_are_kept_and_a_view_past_the_budget_is_not():
    cache = ViewCache(8, 6 * MB)
    for turn in range(4):
        cache.put(("g", turn), heavy_view(turn))
    assert ("g", 3) in cache and ("g", 2) in cache and ("g", 0) not in cache
    small = ViewCache(8, 1 * MB)
    small.put(("g", 0), heavy_view(0))
    assert len(small) == 0 and small.get(("g", 0)) is None


def test_the_option_must_be_positive():
    class Args:
        view_cache_bytes = 0
    with pytest.raises(ValueError, match="--view-cache-bytes"):
        from_args(Args())
    assert Limits().view_cache_bytes == 16 * MB
