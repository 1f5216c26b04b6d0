"""The pose server process: every robot's raw status (and camera detections) in, one fleet snapshot per tick out."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence

import numpy as np

from calibration.wheels import DEFAULT_WHEELS, WheelModel
from maru_fleet.bus.interface import FleetBus
from maru_fleet.clock import FleetClock
from maru_fleet.messages import CameraDetections, FleetSnapshot, RobotStatus, WheelCommand
from maru_fleet.pose.cameras import CameraView
from maru_fleet.pose.estimator import PoseEstimator
from maru_fleet.pose.fusion import FusionSettings, pattern_and_camera

log = logging.getLogger(__name__)


class PoseServer:
    """Feeds the estimators from the bus and publishes snapshots at a fixed rate of fleet time.

    Without cameras every state comes from the pattern, as before; with cameras each robot's
    state comes from the source `PoseFusion` chooses, named with its age in the state.
    """

    def __init__(
        self,
        bus: FleetBus,
        estimator: PoseEstimator,
        clock: FleetClock,
        rate_hz: float = 20.0,
        wheels: dict[int, WheelModel] | None = None,
        cameras: Sequence[CameraView] = (),
        fusion: FusionSettings | None = None,
    ) -> None:
        self.bus = bus
        self.wheels = wheels or {}
        self.fusion = pattern_and_camera(estimator, fusion)
        self.cameras = list(cameras)
        self.clock = clock
        self.period = 1.0 / rate_hz
        self._epoch = clock.epoch
        self.seq = 0
        self._lock = threading.Lock()
        self._received = 0
        self._frames = 0
        self._rejected: set[tuple[str, int]] = set()
        self._publisher = bus.publisher(bus.keys.fleet_states, FleetSnapshot, express=True)
        bus.subscribe(bus.keys.status("*"), RobotStatus, self._on_status)
        bus.subscribe(bus.keys.wheels("*"), WheelCommand, self._on_wheels)
        for view in self.cameras:
            bus.subscribe(bus.keys.detections(view.name), CameraDetections, self._camera_callback(view))
        bus.liveliness_token("pose", "server")

    def _follow_clock(self) -> None:
        """After a simulation restart, drop the old timeline (the caller holds the lock).

        Every history is stamped in the old, later times: new reports would count as out of
        order, and robots would stay frozen where they were, looking fresh, until the new clock
        caught up (about a minute at --speed 4).
        """
        if self.clock.epoch != self._epoch:
            self._epoch = self.clock.epoch
            self.fusion.forget()
            log.warning("the fleet clock restarted (a simulated driver restart): pose histories dropped; "
                        "each robot is back with its next report")

    def _on_status(self, status: RobotStatus, _key: str) -> None:
        with self._lock:
            self._follow_clock()
            self.fusion.report(status)
            self._received += 1

    def _camera_callback(self, view: CameraView):
        def on_detections(detections: CameraDetections, _key: str) -> None:
            trusted, rejected = view.poses(detections)
            for pose in rejected:
                if (view.name, pose.robot_id) not in self._rejected:
                    self._rejected.add((view.name, pose.robot_id))
                    log.warning(
                        "camera %s: robot %d's marker measures %.3f units, expected %.3f: ignored; "
                        "check the camera's table calibration and the marker size", view.name, pose.robot_id,
                        pose.side, view.marker_size,
                    )
            counts: dict[int, int] = {}
            for pose in trusted:
                counts[pose.robot_id] = counts.get(pose.robot_id, 0) + 1
            with self._lock:
                self._follow_clock()
                self._frames += 1
                for pose in trusted:
                    if counts[pose.robot_id] == 1:  # a robot seen twice (a reflection) is not trusted
                        self.fusion.camera_seen(pose.robot_id, detections.t, pose.x, pose.y, pose.heading)

        return on_detections

    def _on_wheels(self, cmd: WheelCommand, _key: str) -> None:
        """Commanded speeds let the estimators correct the lag of their fit."""
        model = self.wheels.get(cmd.robot_id, DEFAULT_WHEELS)
        v, _psi = model.to_motion(np.array([cmd.right], dtype=float), np.array([cmd.left], dtype=float))
        with self._lock:
            self._follow_clock()
            self.fusion.command(cmd.robot_id, cmd.t, float(v[0]))

    def flagged(self) -> dict[int, float]:
        """Robots whose pattern and camera positions disagree now (median distance, world units)."""
        with self._lock:
            return self.fusion.flagged()

    def tick(self) -> FleetSnapshot:
        """Publish one snapshot at the current fleet time."""
        with self._lock:
            self._follow_clock()
            snapshot = self.fusion.snapshot(self.clock.now(), self.seq)
        self._publisher.put(snapshot)
        self.seq += 1
        return snapshot

    def run(self, stop: threading.Event) -> None:
        """Tick until `stop`; a late tick is skipped rather than bunched, and counted.

        While the fleet clock is stalled no snapshot goes out: one stamped with a time that
        stands still would look fresh to every agent.
        """
        next_t = self.clock.now()
        late = 0
        report_at = time.monotonic() + 5.0
        while not stop.is_set():
            if not self.clock.sleep_until(next_t, stop, wake_on_stall=True):
                break
            if self.clock.stalled:
                stop.wait(self.period)
                next_t = self.clock.now()
                continue
            snapshot = self.tick()
            next_t += self.period
            now = self.clock.now()
            if now > next_t:
                late += int((now - next_t) / self.period) + 1
                next_t = now + self.period
            elif next_t > now + self.period:  # the simulation restarted: its clock went back
                next_t = now + self.period
            if time.monotonic() >= report_at:
                lost = [r.robot_id for r in snapshot.robots if r.lost]
                on_camera = [r.robot_id for r in snapshot.robots if r.source == "camera"]
                flagged = self.flagged()
                log.info(
                    "pose: %d robots (lost %s, on camera %s%s), %d reports and %d camera frames in, "
                    "snapshot %d, %d late ticks",
                    len(snapshot.robots), lost or "none", on_camera or "none",
                    f", sources disagree for {sorted(flagged)}" if flagged else "",
                    self._received, self._frames, snapshot.seq, late,
                )
                report_at += 5.0
