"""The bus side both drivers share: wheel and e-stop subscriptions feeding the command gate.

A driver supplies `write(wheels)` (bytes to a cradle, or commands into the physics) and either
calls `poll(now)` from its own loop (the simulator, on simulation steps) or lets `start_timer()`
run the watchdog on a thread (the serial driver). Shutdown stops are sent here, repeated.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from maru_fleet.bus import Bus, Subscription
from maru_fleet.clock import FleetClock
from maru_fleet.drivers.gate import CommandGate, Wheels
from maru_fleet.estop import estop_request
from maru_fleet.messages import EStop, WheelCommand

log = logging.getLogger(__name__)

WATCHDOG_TICK_S = 0.01


def robot_id_of_key(key: str) -> int | None:
    """The id chunk of `{prefix}/robot/{id}/wheels`, or None when it is not an integer."""
    parts = key.split("/")
    try:
        return int(parts[-2])
    except (IndexError, ValueError):
        return None


class DriverCore:
    """Subscribes `keys.wheels("*")` and `keys.estop`; everything that reaches `write` passed the gate."""

    def __init__(self, bus: Bus, gate: CommandGate, clock: FleetClock, write: Callable[[Wheels], None]) -> None:
        self.bus = bus
        self.gate = gate
        self.clock = clock
        self._write = write
        self._subscriptions: list[Subscription] = []
        self._stop = threading.Event()
        self._timer: threading.Thread | None = None

    def subscribe(self) -> None:
        keys = self.bus.keys
        self._subscriptions.append(self.bus.subscribe(keys.wheels("*"), WheelCommand, self._on_wheels))
        self._subscriptions.append(self.bus.subscribe(keys.estop_any, EStop, self._on_estop))

    def poll(self, now: float) -> None:
        """Send the stops owed at `now` (watchdog, e-stop resends)."""
        for wheels in self.gate.due(now):
            self._write(wheels)

    def start_timer(self) -> None:
        """Run `poll` every 10 ms of fleet time on a daemon thread."""
        self._timer = threading.Thread(target=self._run_timer, name="maru-driver watchdog", daemon=True)
        self._timer.start()

    def close(self, stop_robots: bool = True) -> None:
        """Unsubscribe, end the timer and (by default) stop every robot, repeated."""
        for subscription in self._subscriptions:
            subscription.undeclare()
        self._subscriptions.clear()
        self._stop.set()
        if self._timer is not None:
            self._timer.join(1.0)
        if stop_robots:
            self.send_stops()
        log.info("driver closed; %s", self.gate.summary())

    def send_stops(self) -> None:
        """Zero every robot `stop_repeats` times, `stop_interval_s` apart (wall time: shutdown is real)."""
        limits = self.gate.limits
        for i in range(limits.stop_repeats):
            for wheels in self.gate.shutdown():
                self._write(wheels)
            if i + 1 < limits.stop_repeats:
                time.sleep(limits.stop_interval_s)

    def _on_wheels(self, cmd: WheelCommand, key: str) -> None:
        robot_id = robot_id_of_key(key)
        if robot_id is None:
            return
        wheels = self.gate.command(robot_id, cmd, self.clock.now())
        if wheels is not None:
            self._write(wheels)

    def _on_estop(self, msg: EStop, key: str) -> None:
        request = estop_request(msg, key, self.bus.keys)
        if request is None:
            return
        for wheels in self.gate.estop(msg.model_copy(update={"active": request}), self.clock.now()):
            self._write(wheels)

    def _run_timer(self) -> None:
        while not self._stop.is_set():
            self.poll(self.clock.now())
            self.clock.sleep(WATCHDOG_TICK_S, self._stop)
