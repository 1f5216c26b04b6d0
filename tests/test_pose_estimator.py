"""Pose estimator: calibration, velocity from pose history, staleness, tipped and lost flags."""

from __future__ import annotations

import math

import numpy as np
import pytest

from calibration.projector import ProjectorCalibration
from maru_fleet.messages import RobotStatus
from maru_fleet.navigation.robots import DIFF_DRIVE
from maru_fleet.pose.estimator import PoseEstimator, PoseSettings, fit_velocity


def status(rid: int, x_px: float, y_px: float, heading_deg: float, t: float, pitch: float = 0.0) -> RobotStatus:
    return RobotStatus(
        robot_id=rid,
        x_px=int(round(x_px)),
        y_px=int(round(y_px)),
        heading_deg=int(round(heading_deg)),
        battery_mv=3900,
        yaw_deg=heading_deg,
        pitch_deg=pitch,
        roll_deg=0.0,
        t=t,
    )


def test_default_scale_and_calibrated_frame() -> None:
    est = PoseEstimator()
    est.update(status(1, 150, -40, 90, t=1.0))
    s = est.state(1, now=1.0)
    assert (s.x, s.y) == pytest.approx((1.5, -0.4))
    assert s.heading == pytest.approx(math.pi / 2)

    flipped = PoseEstimator(ProjectorCalibration.from_scale(50.0, origin_px=(640, 360), y_up=False))
    flipped.update(status(2, 740, 260, 90, t=1.0))
    s = flipped.state(2, now=1.0)
    assert (s.x, s.y) == pytest.approx((2.0, 2.0))
    assert s.heading == pytest.approx(-math.pi / 2)


def test_fit_velocity_is_the_least_squares_slope() -> None:
    t = np.array([0.0, 0.1, 0.2, 0.3])
    xy = np.stack([1.0 + 0.5 * t, -2.0 - 0.25 * t], axis=1)
    assert fit_velocity(t, xy) == pytest.approx([0.5, -0.25])
    assert fit_velocity(t[:1], xy[:1]) == pytest.approx([0.0, 0.0])


def test_staleness_lost_and_tipped() -> None:
    est = PoseEstimator(settings=PoseSettings(lost_after=0.5, tipped_deg=30))
    for k in range(6):
        est.update(status(3, 10 * k, 0, 0, t=0.05 * k))
    est.update(status(4, 0, 100, 0, t=0.25, pitch=50.0))
    fresh = est.state(3, now=0.3)
    assert fresh.age == pytest.approx(0.05) and not fresh.lost and fresh.vx == pytest.approx(2.0)
    assert est.state(4, now=0.3).tipped
    stale = est.state(3, now=1.0)
    assert stale.lost and (stale.vx, stale.vy) == (0.0, 0.0)
    snap = est.snapshot(now=1.0, seq=7)
    assert [r.robot_id for r in snap.robots] == [3, 4] and snap.seq == 7
    assert est.state(5, now=1.0) is None


def test_out_of_order_reports_are_dropped_and_jumps_restart_the_history() -> None:
    est = PoseEstimator()
    est.update(status(1, 0, 0, 0, t=1.0))
    est.update(status(1, 500, 0, 0, t=0.9))
    assert est.state(1, now=1.0).x == 0.0
    est.update(status(1, 2, 0, 0, t=1.05))
    est.update(status(1, 300, 0, 0, t=1.1))  # teleported: 3 units in 0.05 s, not believed alone
    assert est.state(1, now=1.1).x == 0.02
    est.update(status(1, 300, 0, 0, t=1.15))
    est.update(status(1, 300, 0, 0, t=1.2))  # the third agreeing report confirms the relocation
    moved = est.state(1, now=1.2)
    assert moved.x == 3.0 and (moved.vx, moved.vy) == (0.0, 0.0)


def drive(seed: int, rate_hz: float = 30.0, seconds: float = 8.0, dropout: float = 0.1):
    """Ground-truth diff-drive motion under changing commands, reported at 1 px / 1 degree."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    pos, heading = np.zeros((1, 2)), np.zeros(1)
    vel = np.zeros((1, 2))
    u = np.zeros((1, 2))
    truth, reports = [], []
    for k in range(int(seconds * rate_hz)):
        if k % int(rate_hz) == 0:
            u = np.array([[rng.uniform(0.1, 0.5), rng.uniform(-1.5, 1.5)]])
        target = DIFF_DRIVE.clamp(u)
        pos, vel, heading = DIFF_DRIVE.step(pos, vel, heading, target, dt)
        t = (k + 1) * dt
        truth.append((t, *vel[0]))
        if rng.random() > dropout:
            reports.append(status(1, 100 * pos[0, 0], 100 * pos[0, 1], math.degrees(heading[0]), t))
    return np.array(truth), reports


def test_velocity_estimate_beats_finite_differences_against_ground_truth() -> None:
    errors = {"ls-heading": [], "ls": [], "diff": []}
    for seed in range(3):
        truth, reports = drive(seed)
        along = PoseEstimator(settings=PoseSettings(along_heading=True))
        plain = PoseEstimator(settings=PoseSettings(along_heading=False))
        prev = None
        for rep in reports:
            along.update(rep)
            plain.update(rep)
            true_v = truth[np.searchsorted(truth[:, 0], rep.t - 1e-9), 1:]
            if rep.t > 0.5:
                a, p = along.state(1, rep.t), plain.state(1, rep.t)
                errors["ls-heading"].append(np.hypot(a.vx - true_v[0], a.vy - true_v[1]))
                errors["ls"].append(np.hypot(p.vx - true_v[0], p.vy - true_v[1]))
                d = (np.array([rep.x_px, rep.y_px]) - prev[0]) / 100.0 / (rep.t - prev[1])
                errors["diff"].append(np.hypot(*(d - true_v)))
            prev = (np.array([rep.x_px, rep.y_px], dtype=float), rep.t)
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in errors.items()}
    assert rms["ls-heading"] < rms["ls"] < rms["diff"], rms
    assert rms["ls-heading"] < 0.1, rms


def test_commands_correct_the_lag_of_the_fit() -> None:
    fit, fused = PoseEstimator(), PoseEstimator()
    fused.command(1, 0.0, 0.0)
    fused.command(1, 1.0, 0.5)  # starts moving 40 ms later, as the latency says
    for k in range(27):
        t = 0.05 * k
        x = 0.5 * max(0.0, t - 1.04)
        for est in (fit, fused):
            est.update(status(1, 100 * x, 0, 0, t=t))
    truth = 0.5
    assert abs(fused.state(1, 1.3).vx - truth) < 0.08
    assert abs(fit.state(1, 1.3).vx - truth) > 0.2
