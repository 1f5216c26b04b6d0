"""The pose server process: every robot's raw status in, one fleet snapshot per tick out."""

from __future__ import annotations

import logging
import threading
import time

import numpy as np

from calibration.wheels import DEFAULT_WHEELS, WheelModel
from maru_fleet.clock import FleetClock
from maru_fleet.messages import FleetSnapshot, RobotStatus, WheelCommand
from maru_fleet.pose.estimator import PoseEstimator

log = logging.getLogger(__name__)


class PoseServer:
    """Feeds the estimator from the bus and publishes snapshots at a fixed rate of fleet time."""

    def __init__(
        self,
        bus: object,
        estimator: PoseEstimator,
        clock: FleetClock,
        rate_hz: float = 20.0,
        wheels: dict[int, WheelModel] | None = None,
    ) -> None:
        self.bus = bus
        self.wheels = wheels or {}
        self.estimator = estimator
        self.clock = clock
        self.period = 1.0 / rate_hz
        self.seq = 0
        self._lock = threading.Lock()
        self._received = 0
        self._publisher = bus.publisher(bus.keys.fleet_states, FleetSnapshot, express=True)
        bus.subscribe(bus.keys.status("*"), RobotStatus, self._on_status)
        bus.subscribe(bus.keys.wheels("*"), WheelCommand, self._on_wheels)
        bus.liveliness_token("pose", "server")

    def _on_status(self, status: RobotStatus, _key: str) -> None:
        with self._lock:
            self.estimator.update(status)
            self._received += 1

    def _on_wheels(self, cmd: WheelCommand, _key: str) -> None:
        """Commanded speeds let the estimator correct the lag of its fit."""
        model = self.wheels.get(cmd.robot_id, DEFAULT_WHEELS)
        v, _psi = model.to_motion(np.array([cmd.right], dtype=float), np.array([cmd.left], dtype=float))
        with self._lock:
            self.estimator.command(cmd.robot_id, cmd.t, float(v[0]))

    def tick(self) -> FleetSnapshot:
        """Publish one snapshot at the current fleet time."""
        with self._lock:
            snapshot = self.estimator.snapshot(self.clock.now(), self.seq)
        self._publisher.put(snapshot)
        self.seq += 1
        return snapshot

    def run(self, stop: threading.Event) -> None:
        """Tick until `stop`; a late tick is skipped rather than bunched, and counted."""
        next_t = self.clock.now()
        late = 0
        report_at = time.monotonic() + 5.0
        while not stop.is_set():
            if not self.clock.sleep_until(next_t, stop):
                break
            snapshot = self.tick()
            next_t += self.period
            now = self.clock.now()
            if now > next_t:
                late += int((now - next_t) / self.period) + 1
                next_t = now + self.period
            if time.monotonic() >= report_at:
                lost = [r.robot_id for r in snapshot.robots if r.lost]
                log.info(
                    "pose: %d robots (lost %s), %d reports in, snapshot %d, %d late ticks",
                    len(snapshot.robots), lost or "none", self._received, snapshot.seq, late,
                )
                report_at += 5.0
