"""Raw robot reports -> observable world states: the pure part of the pose server.

The published experiment echoed each robot's last command as its velocity. Here velocity is
measured: a least-squares line through the positions of the last 0.5 s (robust to the 1 px
quantisation and to dropped reports), projected on the measured heading, since a
differential-drive robot can only move along it. That fit describes the middle of its window;
when the robot's wheel commands are known, the change of commanded speed since then is added,
which removes the fit's lag without trusting the wheel calibration for the speed itself.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from calibration.projector import ProjectorCalibration
from maru_fleet.messages import FleetSnapshot, RobotState, RobotStatus


@dataclass(frozen=True)
class PoseSettings:
    """How much history makes a velocity, and when a robot counts as tipped or lost."""

    window: float = 0.5  # measured best against simulated truth once commands correct the lag
    radius: float = 0.20
    lost_after: float = 1.0
    tipped_deg: float = 35.0
    along_heading: bool = True
    jump_reset: float = 0.3  # a step this long between reports (teleport, misdecode) restarts the history
    command_latency: float = 0.04  # wheel command -> wheels moving, for the lag correction


def fit_velocity(t: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Least-squares slope of positions (K, 2) against times (K,); zero with fewer than 2."""
    if t.size < 2:
        return np.zeros(2)
    dt = t - t.mean()
    denom = float(dt @ dt)
    if denom <= 1e-12:
        return np.zeros(2)
    return dt @ (xy - xy.mean(axis=0)) / denom


@dataclass
class _Track:
    samples: deque = field(default_factory=deque)  # (t, x, y) world units
    heading: float = 0.0
    tipped: bool = False
    last_t: float = -math.inf
    commands: deque = field(default_factory=deque)  # (t, commanded linear speed)


class PoseEstimator:
    """Keeps a short pose history per robot and turns it into a fleet snapshot on demand."""

    def __init__(self, calibration: ProjectorCalibration | None = None, settings: PoseSettings | None = None) -> None:
        self.calibration = calibration or ProjectorCalibration()
        self.settings = settings or PoseSettings()
        self._tracks: dict[int, _Track] = {}

    def update(self, status: RobotStatus) -> None:
        """Take one raw report; out-of-order and repeated reports are dropped."""
        track = self._tracks.setdefault(status.robot_id, _Track())
        if status.t <= track.last_t:
            return
        x, y = self.calibration.px_to_world(np.array([status.x_px, status.y_px], dtype=np.float64))
        if track.samples and math.hypot(x - track.samples[-1][1], y - track.samples[-1][2]) > self.settings.jump_reset:
            track.samples.clear()
        track.samples.append((status.t, float(x), float(y)))
        track.heading = float(self.calibration.heading_to_world(np.float64(status.heading_deg)))
        track.tipped = max(abs(status.pitch_deg), abs(status.roll_deg)) > self.settings.tipped_deg
        track.last_t = status.t
        horizon = status.t - self.settings.window
        while len(track.samples) > 2 and track.samples[0][0] < horizon:
            track.samples.popleft()

    def command(self, robot_id: int, t: float, speed: float) -> None:
        """A wheel command sent to a robot at fleet time `t`, as linear speed (units/s)."""
        track = self._tracks.setdefault(robot_id, _Track())
        track.commands.append((t, speed))
        horizon = t - 4.0 * self.settings.window
        while len(track.commands) > 1 and track.commands[1][0] < horizon:
            track.commands.popleft()

    def _lag_correction(self, track: _Track, times: np.ndarray) -> float:
        """Commanded speed now minus its mean over the fitted samples (0 without commands)."""
        if not track.commands:
            return 0.0
        sent = np.asarray(track.commands, dtype=np.float64)
        at = np.searchsorted(sent[:, 0], np.append(times, track.last_t) - self.settings.command_latency, "right") - 1
        if at.min() < 0:
            return 0.0
        speeds = sent[at, 1]
        return float(speeds[-1] - speeds[:-1].mean())

    def _velocity(self, track: _Track) -> tuple[float, float]:
        history = np.asarray(track.samples, dtype=np.float64)
        recent = history[history[:, 0] >= track.last_t - 2.0 * self.settings.window]
        v = fit_velocity(recent[:, 0], recent[:, 1:])
        if self.settings.along_heading:
            direction = np.array([math.cos(track.heading), math.sin(track.heading)])
            speed = float(v @ direction)
            if recent.shape[0] >= 2:
                speed += self._lag_correction(track, recent[:, 0])
            v = direction * speed
        return float(v[0]), float(v[1])

    def state(self, robot_id: int, now: float) -> RobotState | None:
        """Observable state of one robot at fleet time `now`, None if never seen."""
        track = self._tracks.get(robot_id)
        if track is None or not track.samples:
            return None
        age = max(0.0, now - track.last_t)
        lost = age > self.settings.lost_after
        _, x, y = track.samples[-1]
        vx, vy = (0.0, 0.0) if lost else self._velocity(track)
        return RobotState(
            robot_id=robot_id,
            x=x,
            y=y,
            vx=vx,
            vy=vy,
            heading=track.heading,
            radius=self.settings.radius,
            source="pattern",
            age=age,
            tipped=track.tipped,
            lost=lost,
        )

    def snapshot(self, now: float, seq: int) -> FleetSnapshot:
        """One tick: every robot ever seen, lost ones flagged rather than dropped."""
        robots = [self.state(rid, now) for rid in sorted(self._tracks)]
        return FleetSnapshot(t=now, seq=seq, robots=[r for r in robots if r is not None])
