"""Per-thread work arrays for the decision step's hot paths, made once per shape.

At one ego (an agent process) the numpy calls of a decision handle a few hundred numbers each,
so creating arrays and views costs about as much as the arithmetic. The hot paths keep them
here instead: one instance per (kind, shape) and thread, the oldest dropped beyond a few
shapes (a batch uses one chunk size and a remainder that changes only when episodes end; an
agent uses one shape forever). Instances hold scratch only: every call overwrites what it reads.
"""

from __future__ import annotations

import threading
from typing import TypeVar

_PER_THREAD = 12
SMALL_BATCH = 64  # egos: larger batches make their scratch per call (its cost is negligible there)

_local = threading.local()
T = TypeVar("T")


def cached(kind: type[T], *shape: int) -> T:
    """This thread's ``kind(*shape)``, made on first use."""
    cache: dict | None = getattr(_local, "cache", None)
    if cache is None:
        cache = _local.cache = {}
    key = (kind, shape)
    found = cache.pop(key, None)
    if found is None:
        found = kind(*shape)
        if len(cache) >= _PER_THREAD:
            del cache[next(iter(cache))]
    cache[key] = found  # most recently used last
    return found
