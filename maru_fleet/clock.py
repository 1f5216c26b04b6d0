"""The fleet clock: one notion of "now" for every process, real or simulated.

Wall time (`time.time()`, shared by every process on the machine) unless a simulated driver
publishes `Clock` on `keys.clock`; from the first such message on, `now()` follows the simulation:
the last published time extrapolated at the published speed (for at most 0.1 wall seconds),
never running backwards, so a faster-than-real-time run stays consistent across processes
without any of them sleeping wall seconds where simulated seconds were meant.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Protocol

from maru_fleet.messages import Clock

log = logging.getLogger(__name__)

_MAX_SLEEP_S = 0.05  # wall seconds between re-reads, so a speed change is picked up quickly
_RESTART_JUMP_S = 1.0  # a published time this far behind means the simulation restarted
# Followers extrapolate at most this many wall seconds past the last Clock (the simulator sends
# one every 20 ms): a stalled simulation stalls its followers instead of leaving them ahead.
MAX_EXTRAPOLATION_S = 0.1


class _Subscriber(Protocol):
    keys: object

    def subscribe(self, key_expr: str, model_cls: type, callback: Callable) -> object: ...


class FleetClock:
    """`now()` and `sleep_until(t)` in fleet seconds; thread-safe."""

    def __init__(self, wall: Callable[[], float] = time.time) -> None:
        self._wall = wall
        self._lock = threading.Lock()
        self._base_t: float | None = None
        self._base_wall = 0.0
        self._speed = 1.0
        self._last = float("-inf")
        self._epoch = 0  # bumped when the followed simulation restarts (its clock went back)

    @property
    def following(self) -> bool:
        """True once a simulation clock has been received (or set locally by the simulator)."""
        return self._base_t is not None

    @property
    def speed(self) -> float:
        return self._speed

    @property
    def epoch(self) -> int:
        """How many times the followed simulation restarted: times from before belong to another timeline."""
        return self._epoch

    def update(self, clock: Clock) -> None:
        """Adopt a published simulation time; the bus callback of `follow`."""
        with self._lock:
            if self._base_t is not None and clock.t < self._last - _RESTART_JUMP_S:
                log.info("simulation clock went back %.1f s: following the restarted simulation", self._last - clock.t)
                self._last = float("-inf")
                self._epoch += 1
            self._base_t = clock.t
            self._base_wall = self._wall()
            self._speed = clock.speed

    def follow(self, bus: _Subscriber) -> object:
        """Subscribe to the bus's clock key; returns the subscription (keep it alive)."""
        return bus.subscribe(bus.keys.clock, Clock, lambda clock, _key: self.update(clock))

    def now(self) -> float:
        with self._lock:
            if self._base_t is None:
                return self._wall()
            ahead = min(self._wall() - self._base_wall, MAX_EXTRAPOLATION_S)
            t = self._base_t + ahead * self._speed
            self._last = max(self._last, t)
            return self._last

    def wait_following(self, timeout: float) -> bool:
        """Wait up to `timeout` wall seconds for a simulation clock; True if one arrived."""
        deadline = time.monotonic() + timeout
        while not self.following and time.monotonic() < deadline:
            time.sleep(0.005)
        return self.following

    def sleep_until(self, t: float, stop: threading.Event | None = None) -> bool:
        """Sleep until fleet time `t`; False if `stop` was set first.

        Also returns (True) as soon as the followed simulation restarts: `t` belonged to the old
        timeline, and a loop must not sleep until the new one gets there.
        """
        epoch = self._epoch
        while True:
            if self._epoch != epoch:
                return True
            remaining = t - self.now()
            if remaining <= 0:
                return True
            pause = min(remaining / self._speed, _MAX_SLEEP_S)
            if stop is not None:
                if stop.wait(pause):
                    return False
            else:
                time.sleep(pause)

    def sleep(self, seconds: float, stop: threading.Event | None = None) -> bool:
        """Sleep `seconds` of fleet time."""
        return self.sleep_until(self.now() + seconds, stop)
