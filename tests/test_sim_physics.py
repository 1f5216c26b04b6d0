"""Simulated maru physics and the imperfection functions (pure, no bus)."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.wheels import DEFAULT_WHEELS, WheelModel
from maru_fleet.navigation.robots import DIFF_DRIVE
from sim.imperfections import (
    ImperfectionConfig,
    advance_dropouts,
    apply_wheel_imbalance,
    draw_wheel_coefficients,
    draw_wheel_imbalance,
    ideal,
    latency_steps,
    observe_pose,
    packets_lost,
    status_intervals,
)
from sim.physics import MaruPhysics, actual_motion

NOMINAL = DEFAULT_WHEELS.coeffs


def nominal_physics(ids=(1,), latency: int = 0) -> MaruPhysics:
    n = len(ids)
    return MaruPhysics(list(ids), np.tile(NOMINAL, (n, 1)), np.zeros(n), latency_steps=latency, dt=0.01)


def test_commanded_wheels_move_the_robot_as_the_model_says() -> None:
    physics = nominal_physics((3, 5))
    physics.set_poses({3: (0.0, 0.0, 0.0), 5: (1.0, 1.0, np.pi / 2)})
    right, left = DEFAULT_WHEELS.to_bytes(np.array([0.3, 0.2]), np.array([0.0, 1.0]))
    physics.command(3, int(right[0]), int(left[0]))
    physics.command(5, int(right[1]), int(left[1]))
    v, psi = DEFAULT_WHEELS.to_motion(right, left)
    pos, vel, heading = physics.pos.copy(), physics.vel.copy(), physics.heading.copy()
    for _ in range(100):
        physics.step()
        pos, vel, heading = DIFF_DRIVE.step(pos, vel, heading, np.stack([v, psi], axis=1), 0.01)
    assert np.allclose(physics.pos, pos) and np.allclose(physics.heading, heading)
    assert physics.pos[0, 0] == pytest.approx(v[0], rel=1e-9)  # straight ahead for one second
    assert abs(v[0] - 0.3) < 0.5 / 37 and abs(psi[1] - 1.0) < 0.1
    assert physics.pos[1, 0] < 1.0  # robot 5 turned left from +y, towards -x


def test_latency_delays_the_command() -> None:
    physics = nominal_physics(latency=4)
    physics.command(1, 20, 20)
    for _ in range(4):
        physics.step()
    assert physics.pos[0, 0] == 0.0
    physics.step()
    assert physics.pos[0, 0] > 0.0


def test_placing_a_robot_stops_it_and_drops_queued_commands() -> None:
    physics = nominal_physics(latency=3)
    physics.command(1, 20, 20)
    physics.set_poses({1: (0.5, -0.5, 1.0)})
    for _ in range(10):
        physics.step()
    assert np.allclose(physics.pos[0], (0.5, -0.5)) and physics.heading[0] == pytest.approx(1.0)


def test_wheel_mismatch_is_seeded_per_robot_and_off_when_ideal() -> None:
    cfg = ImperfectionConfig()
    a = draw_wheel_coefficients(cfg, np.random.default_rng(7), NOMINAL, 16)
    b = draw_wheel_coefficients(cfg, np.random.default_rng(7), NOMINAL, 16)
    assert np.array_equal(a, b) and a.shape == (16, 4)
    assert np.std(a[:, 0] / NOMINAL[0]) > 0.02
    assert np.allclose(draw_wheel_coefficients(ideal(), np.random.default_rng(7), NOMINAL, 4), NOMINAL)
    assert np.all(draw_wheel_imbalance(ideal(), np.random.default_rng(0), 4) == 0)


def test_a_mismatched_robot_misses_the_commanded_motion() -> None:
    v, psi = np.full(3, 0.4), np.array([0.0, 1.0, -2.0])
    exact_v, exact_psi = actual_motion(v, psi, np.tile(NOMINAL, (3, 1)), np.zeros(3))
    assert np.allclose(exact_v, v, atol=0.02) and np.allclose(exact_psi, psi, atol=0.15)
    strong = WheelModel(a=48, b=9).coeffs
    slow_v, _ = actual_motion(v, psi, np.tile(strong, (3, 1)), np.zeros(3))
    assert np.all(slow_v < exact_v)  # a stronger gain means fewer units/s per byte
    _, curve = actual_motion(np.array([0.4]), np.array([0.0]), NOMINAL[None], np.array([0.05]))
    assert curve[0] > 0  # a stronger right wheel turns a straight command left
    right, left = apply_wheel_imbalance(np.array([10.0]), np.array([10.0]), np.array([0.1]))
    assert (right[0], left[0]) == pytest.approx((11.0, 9.0))


def test_observed_poses_are_integer_pixels_and_degrees() -> None:
    rng = np.random.default_rng(0)
    px = np.array([[12.34, -56.78], [100.5, 0.2]])
    obs_px, obs_deg = observe_pose(ImperfectionConfig(), rng, px, np.array([12.6, 179.9]))
    assert np.all(obs_px == np.rint(obs_px)) and np.all(obs_deg == np.rint(obs_deg))
    assert np.all(np.abs(obs_px - px) < 5) and np.all((obs_deg >= -180) & (obs_deg <= 180))
    exact_px, exact_deg = observe_pose(ideal(), rng, px, np.array([12.6, 179.9]))
    assert np.array_equal(exact_px, px) and exact_deg == pytest.approx([12.6, 179.9])


def test_rates_losses_and_dropouts_follow_their_settings() -> None:
    rng = np.random.default_rng(1)
    cfg = ImperfectionConfig(status_hz=20.0, status_jitter_s=0.005, packet_loss=0.1, dropout_rate_hz=0.5)
    intervals = status_intervals(cfg, rng, 10_000)
    assert intervals.mean() == pytest.approx(0.05, abs=0.001) and intervals.std() > 0.003
    assert np.all(status_intervals(ideal(20.0), rng, 5) == 0.05)
    assert packets_lost(cfg, rng, 20_000).mean() == pytest.approx(0.1, abs=0.01)
    assert not packets_lost(ideal(), rng, 100).any()
    remaining = np.zeros(200)
    in_dropout = 0
    for _ in range(1000):  # 10 s of 10 ms steps
        remaining = advance_dropouts(cfg, rng, remaining, 0.01)
        in_dropout += int((remaining > 0).sum())
    fraction = in_dropout / (200 * 1000)
    assert 0.1 < fraction < 0.4  # about rate x mean duration = 0.5 x 0.6 s, less overlap
    assert not advance_dropouts(ideal(), rng, np.zeros(5), 0.01).any()
    assert latency_steps(ImperfectionConfig(latency_s=0.04), 0.01) == 4
