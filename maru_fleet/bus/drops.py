"""Counts refused payloads per (key, reason) and logs each kind once, then every 100th."""

from __future__ import annotations

import logging
import threading

log = logging.getLogger(__name__)

LOG_EVERY = 100


class DropCounter:
    """Thread-safe tally: a flood of bad payloads costs one log line per hundred, not one each."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: dict[tuple[str, str], int] = {}

    def drop(self, key: str, reason: str, detail: str, exc_info: BaseException | None = None) -> None:
        with self._lock:
            count = self._counts.get((key, reason), 0) + 1
            self._counts[(key, reason)] = count
        if count == 1 or count % LOG_EVERY == 0:
            log.warning(
                "dropped on %s (%s, %d so far): %s", key, reason, count, detail, exc_info=exc_info
            )

    def snapshot(self) -> dict[tuple[str, str], int]:
        with self._lock:
            return dict(self._counts)
