"""Pattern and camera poses -> one state per robot: which source to trust, and whether they agree.

The projector pattern is the primary source (fast, precise); the overhead camera is the fallback
when a robot cannot read the pattern. A robot switches to the camera as soon as its pattern goes
stale, but back only once the pattern has been fresh for a while, so a flickering pattern does
not make its position jump between two calibrations at every report. While both sources see a
robot they are compared: a robot whose sources disagree by more than a threshold is flagged,
because that means the projector or the camera calibration is off.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from maru_fleet.messages import FleetSnapshot, PoseSource, RobotState, RobotStatus
from maru_fleet.pose.estimator import PoseEstimator

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FusionSettings:
    """When a source counts as fresh, how long the pattern must be back, when sources disagree."""

    pattern_stale_after: float = 0.25  # five missed 20 Hz reports: the robot cannot read the pattern
    pattern_return_after: float = 1.0  # continuously fresh this long before the pattern takes over again
    camera_fresh_within: float = 0.5
    disagree_after: float = 0.15  # world units (15 mm): far above either source's noise
    agree_below: float = 0.10  # a flagged robot is cleared under this (hysteresis of the flag)
    compare_window: float = 2.0  # seconds of paired samples whose median is compared
    compare_min_pairs: int = 5
    pair_within: float = 0.08  # a camera pose is compared with the pattern interpolated at its time


@dataclass
class _Robot:
    source: PoseSource = "none"
    pattern_fresh_since: float = -math.inf
    pattern_last: float = -math.inf
    distances: deque = field(default_factory=deque)  # (t, pattern-camera distance)
    disagreement: float | None = None
    flagged: bool = False


class PoseFusion:
    """Two estimators (pattern, camera) and the per-robot choice between them."""

    def __init__(self, pattern: PoseEstimator, camera: PoseEstimator, settings: FusionSettings | None = None) -> None:
        self.pattern = pattern
        self.camera = camera
        self.settings = settings or FusionSettings()
        self._robots: dict[int, _Robot] = {}

    def forget(self) -> None:
        """Start over on a restarted fleet clock: both estimators' histories and every source choice."""
        self.pattern.forget()
        self.camera.forget()
        self._robots.clear()

    def _robot(self, robot_id: int) -> _Robot:
        return self._robots.setdefault(robot_id, _Robot())

    def report(self, status: RobotStatus) -> None:
        """A robot's pattern report: into the pattern's estimator, and how long the pattern has been continuous."""
        self.pattern.update(status)
        robot, t = self._robot(status.robot_id), status.t
        if t - robot.pattern_last > self.settings.pattern_stale_after:
            robot.pattern_fresh_since = t
        robot.pattern_last = max(robot.pattern_last, t)

    def command(self, robot_id: int, t: float, speed: float) -> None:
        """A commanded linear speed: both estimators correct the lag of their fit with it."""
        self.pattern.command(robot_id, t, speed)
        self.camera.command(robot_id, t, speed)

    def camera_seen(self, robot_id: int, t: float, x: float, y: float, heading: float) -> None:
        """A camera pose in world units; compared with the pattern where both saw the robot."""
        self.camera.update_pose(robot_id, t, x, y, heading)
        robot = self._robot(robot_id)
        s = self.settings
        at = self.pattern.position_at(robot_id, t, s.pair_within)
        if at is not None:
            robot.distances.append((t, math.hypot(x - at[0], y - at[1])))
        while robot.distances and robot.distances[0][0] < t - s.compare_window:
            robot.distances.popleft()
        if len(robot.distances) < s.compare_min_pairs:
            return
        robot.disagreement = float(np.median([d for _, d in robot.distances]))
        if not robot.flagged and robot.disagreement > s.disagree_after:
            robot.flagged = True
            log.warning(
                "robot %d: pattern and camera disagree by %.3f units (limit %.3f): "
                "a calibration is off; check the projector and table calibrations",
                robot_id, robot.disagreement, s.disagree_after,
            )
        elif robot.flagged and robot.disagreement < s.agree_below:
            robot.flagged = False
            log.info("robot %d: pattern and camera agree again (%.3f units)", robot_id, robot.disagreement)

    def _choose(self, robot_id: int, robot: _Robot, now: float) -> PoseSource:
        """Hysteresis: to the camera when the pattern is stale, back once it has been fresh long enough."""
        s = self.settings
        pattern_age = now - self.pattern.last_seen(robot_id)
        camera_age = now - self.camera.last_seen(robot_id)
        pattern_fresh = pattern_age <= s.pattern_stale_after
        camera_fresh = camera_age <= s.camera_fresh_within
        if robot.source == "pattern" or robot.source == "none":
            if not pattern_fresh and camera_fresh and camera_age < pattern_age:
                return "camera"
            return "pattern" if math.isfinite(pattern_age) else "camera"
        back_long_enough = pattern_fresh and now - robot.pattern_fresh_since >= s.pattern_return_after
        if back_long_enough or (pattern_fresh and not camera_fresh):
            return "pattern"
        return "camera"

    def state(self, robot_id: int, now: float) -> RobotState | None:
        """The robot's state from its chosen source, that source and its age; None if never seen."""
        robot = self._robot(robot_id)
        source = self._choose(robot_id, robot, now)
        if source != robot.source and robot.source != "none":
            log.info("robot %d: pose source %s -> %s", robot_id, robot.source, source)
        robot.source = source
        estimator = self.pattern if source == "pattern" else self.camera
        state = estimator.state(robot_id, now)
        if state is None:
            return None
        if source == "camera":
            pattern = self.pattern.state(robot_id, now)
            state = state.model_copy(update={"source": "camera", "tipped": pattern.tipped if pattern else False})
        if robot.flagged:
            state = state.model_copy(update={"inconsistent": True})
        return state

    def snapshot(self, now: float, seq: int) -> FleetSnapshot:
        """One tick: every robot either source has seen, lost ones flagged rather than dropped."""
        ids = sorted(set(self.pattern.robot_ids) | set(self.camera.robot_ids))
        robots = [self.state(rid, now) for rid in ids]
        return FleetSnapshot(t=now, seq=seq, robots=[r for r in robots if r is not None])

    def source(self, robot_id: int) -> PoseSource:
        """The source chosen at the latest snapshot ("none" before any)."""
        robot = self._robots.get(robot_id)
        return robot.source if robot is not None else "none"

    def flagged(self) -> dict[int, float]:
        """Robots whose sources disagree now, with the median distance (world units)."""
        return {rid: r.disagreement for rid, r in sorted(self._robots.items()) if r.flagged and r.disagreement is not None}

    def disagreement(self, robot_id: int) -> float | None:
        robot = self._robots.get(robot_id)
        return robot.disagreement if robot is not None else None


def pattern_and_camera(pattern: PoseEstimator, settings: FusionSettings | None = None) -> PoseFusion:
    """The pattern's estimator beside a camera track of its settings, as the pose server fuses them.

    Camera poses arrive in world units, so the camera track needs no projector calibration; its
    frames come less often than reports, so a longer step between two of them is still motion.
    """
    camera = replace(pattern.settings, jump_reset=max(pattern.settings.jump_reset, 0.5))
    return PoseFusion(pattern, PoseEstimator(settings=camera), settings)
