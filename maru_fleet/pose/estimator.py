"""Raw robot reports -> observable world states: the pure part of the pose server.

The published experiment echoed each robot's last command as its velocity. Here velocity is
measured: a least-squares line through the positions of the last 0.5 s (robust to the 1 px
quantisation and to dropped reports), projected on the measured heading, since a
differential-drive robot can only move along it. That fit describes the middle of its window;
when the robot's wheel commands are known, the change of commanded speed since then is added,
which removes the fit's lag without trusting the wheel calibration for the speed itself.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from calibration.projector import ProjectorCalibration
from maru_fleet.messages import FleetSnapshot, RobotState, RobotStatus

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PoseSettings:
    """How much history makes a velocity, and when a robot counts as tipped or lost."""

    window: float = 0.5  # measured best against simulated truth once commands correct the lag
    radius: float = 0.20
    lost_after: float = 1.0
    tipped_deg: float = 35.0
    along_heading: bool = True
    jump_reset: float = 0.3  # a step this long between reports (teleport, misdecode) restarts the history
    max_speed: float = 3.0  # units/s: a jump implying more is physically impossible for a maru
    relocate_after: int = 3  # agreeing reports that make an impossible jump a real relocation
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
    pending: list = field(default_factory=list)  # impossible-jump reports awaiting agreement


class PoseEstimator:
    """Keeps a short pose history per robot and turns it into a fleet snapshot on demand."""

    def __init__(self, calibration: ProjectorCalibration | None = None, settings: PoseSettings | None = None) -> None:
        self.calibration = calibration or ProjectorCalibration()
        self.settings = settings or PoseSettings()
        self._tracks: dict[int, _Track] = {}
        self.rejected_jumps = 0

    def forget(self) -> None:
        """Drop every robot's history: the fleet clock restarted, and old times would hide new reports."""
        self._tracks.clear()

    def update(self, status: RobotStatus) -> None:
        """Take one raw report; out-of-order and repeated reports are dropped."""
        x, y = self.calibration.px_to_world(np.array([status.x_px, status.y_px], dtype=np.float64))
        heading = float(self.calibration.heading_to_world(np.float64(status.heading_deg)))
        tipped = max(abs(status.pitch_deg), abs(status.roll_deg)) > self.settings.tipped_deg
        self.update_pose(status.robot_id, status.t, float(x), float(y), heading, tipped)

    def update_pose(
        self, robot_id: int, t: float, x: float, y: float, heading: float, tipped: bool = False
    ) -> None:
        """Take one pose already in world units (a camera's); out-of-order ones are dropped."""
        track = self._tracks.setdefault(robot_id, _Track())
        if t <= track.last_t:
            return
        if track.samples:
            _, last_x, last_y = track.samples[-1]
            step = math.hypot(x - last_x, y - last_y)
            if step > self.settings.jump_reset:
                if not self._relocated(track, robot_id, t, x, y, step):
                    return
                track.samples.clear()
        track.pending.clear()
        track.samples.append((t, x, y))
        track.heading = heading
        track.tipped = tipped
        track.last_t = t
        horizon = t - self.settings.window
        while len(track.samples) > 2 and track.samples[0][0] < horizon:
            track.samples.popleft()

    def _relocated(self, track: _Track, robot_id: int, t: float, x: float, y: float, step: float) -> bool:
        """Whether a long step is believed: at once if physically possible, else only once
        `relocate_after` reports agree on the new place (a robot carried by hand, a teleport),
        so a single misdecoded report (a robot "at 30 m") never moves it."""
        if step <= self.settings.max_speed * max(t - track.last_t, 1e-3):
            return True
        if track.pending and math.hypot(x - track.pending[-1][0], y - track.pending[-1][1]) > self.settings.jump_reset:
            track.pending.clear()
        track.pending.append((x, y))
        if len(track.pending) >= self.settings.relocate_after:
            log.warning("robot %d relocated by %.2f units (confirmed by %d reports)", robot_id, step, len(track.pending))
            return True
        self.rejected_jumps += 1
        if self.rejected_jumps == 1 or self.rejected_jumps % 100 == 0:
            log.warning(
                "robot %d: ignored a report %.2f units from its last pose (faster than %.1f units/s); "
                "%d such reports so far: check the pattern decoding and the projector calibration",
                robot_id, step, self.settings.max_speed, self.rejected_jumps,
            )
        return False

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

    def last_seen(self, robot_id: int) -> float:
        """Fleet time of the robot's latest pose (-inf if never seen)."""
        track = self._tracks.get(robot_id)
        return track.last_t if track is not None else -math.inf

    def position_at(self, robot_id: int, t: float, within: float) -> tuple[float, float] | None:
        """Position interpolated at `t` between two samples, or None with no sample within `within` s."""
        track = self._tracks.get(robot_id)
        if track is None or not track.samples:
            return None
        history = np.asarray(track.samples, dtype=np.float64)
        nearest = float(np.min(np.abs(history[:, 0] - t)))
        if nearest > within:
            return None
        if history.shape[0] == 1:
            return float(history[0, 1]), float(history[0, 2])
        return float(np.interp(t, history[:, 0], history[:, 1])), float(np.interp(t, history[:, 0], history[:, 2]))

    @property
    def robot_ids(self) -> list[int]:
        return sorted(self._tracks)

    def snapshot(self, now: float, seq: int) -> FleetSnapshot:
        """One tick: every robot ever seen, lost ones flagged rather than dropped."""
        robots = [self.state(rid, now) for rid in sorted(self._tracks)]
        return FleetSnapshot(t=now, seq=seq, robots=[r for r in robots if r is not None])
