"""Shared by the driver tests: waiting on a condition with a short default timeout, and a
stand-in agent that keeps a robot's wheel commands coming."""

from __future__ import annotations

import threading
from collections.abc import Callable

from deploy.sim_fleet_faults import wait_for as _wait_for
from maru_fleet.bus.interface import FleetBus
from maru_fleet.clock import FleetClock
from maru_fleet.messages import WheelCommand


def wait_for(condition: Callable[[], object], timeout: float = 5.0, what: str = "condition") -> None:
    """Poll `condition` until it holds; TimeoutError naming `what` after `timeout` s."""
    _wait_for(condition, timeout, what)


def drive(bus: FleetBus, clock: FleetClock, robot_id: int, right: int, left: int, stop: threading.Event) -> threading.Thread:
    """A stand-in agent: wheel commands at 10 Hz of fleet time until stopped."""
    pub = bus.publisher(bus.keys.wheels(robot_id), WheelCommand)

    def run() -> None:
        seq = 0
        while not stop.is_set():
            pub.put(WheelCommand(robot_id=robot_id, right=right, left=left, seq=seq, t=clock.now()))
            seq += 1
            clock.sleep(0.1, stop)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread
