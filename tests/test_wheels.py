"""Wheel calibration: the published fit, int8 bytes, the inverse, fitting, files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration.wheels import DEFAULT_WHEELS, WheelModel, round_to_int8, wheel_motion, wheel_speeds


def test_default_is_the_published_fit() -> None:
    right, left = DEFAULT_WHEELS.speeds(0.4, 1.5)
    mean = (37 + 3.7 * 1.5**2) * 0.4
    diff = (5.2 - 3 * 0.4) * 1.5
    assert right == pytest.approx(mean + diff)
    assert left == pytest.approx(mean - diff)


def test_to_bytes_rounds_clamps_and_vectorises() -> None:
    v = np.array([0.0, 0.5, 10.0, -10.0, 0.2])
    psi = np.array([0.0, 0.0, 0.0, 0.0, -2.0])
    right, left = DEFAULT_WHEELS.to_bytes(v, psi)
    assert right.dtype == np.int8 and right.shape == (5,)
    assert right[0] == 0 and left[0] == 0
    assert right[1] == left[1] == 19  # 18.5 rounds away from zero
    assert right[2] == 127 and left[3] == -128
    r, l = DEFAULT_WHEELS.speeds(0.2, -2.0)
    assert (right[4], left[4]) == (round(float(r)), round(float(l)))
    assert right[4] < left[4]  # turning clockwise: the right wheel slower


def test_round_half_away_from_zero() -> None:
    assert list(round_to_int8([0.5, -0.5, 1.49, -2.5, 300, -300])) == [1, -1, 1, -3, 127, -128]


def _feasible(v: float, psi: float) -> bool:
    return abs(v + psi / 7.5) <= 0.6 and abs(v - psi / 7.5) <= 0.6


@settings(max_examples=100, deadline=None)
@given(st.floats(-0.6, 0.6), st.floats(-4.5, 4.5))
def test_motion_round_trip_over_the_control_region(v: float, psi: float) -> None:
    if not _feasible(v, psi):
        return
    right, left = DEFAULT_WHEELS.speeds(v, psi)
    v2, psi2 = DEFAULT_WHEELS.to_motion(right, left)
    assert v2 == pytest.approx(v, abs=1e-9)
    assert psi2 == pytest.approx(psi, abs=1e-9)


def test_bytes_round_trip_for_every_invertible_byte_pair() -> None:
    right, left = np.meshgrid(np.arange(-128, 128), np.arange(-128, 128))
    v, psi = DEFAULT_WHEELS.to_motion(right, left)
    invertible = np.abs((right + left) / 2) < 37 * 5.2 / 3
    r2, l2 = DEFAULT_WHEELS.to_bytes(v, psi)
    assert np.array_equal(r2[invertible], right[invertible].astype(np.int8))
    assert np.array_equal(l2[invertible], left[invertible].astype(np.int8))
    assert np.isfinite(v).all() and np.isfinite(psi).all()
    # Outside the fitted region the answer still turns the way the bytes say.
    assert np.all(np.sign(psi[~invertible]) == np.sign(right - left)[~invertible])


def test_quantised_bytes_lose_little_motion() -> None:
    v, psi = np.meshgrid(np.linspace(-0.6, 0.6, 25), np.linspace(-4.5, 4.5, 25))
    mask = np.vectorize(_feasible)(v, psi)
    v2, psi2 = DEFAULT_WHEELS.to_motion(*DEFAULT_WHEELS.to_bytes(v, psi))
    assert np.abs(v2 - v)[mask].max() < 0.5 / 37 * 1.01
    assert np.abs(psi2 - psi)[mask].max() < 0.5 / 2.0


def test_per_robot_coefficients_broadcast() -> None:
    coeffs = np.array([[37.0, 3.7, 5.2, 3.0], [48.0, 9.0, 5.2, 3.0]])
    right, left = wheel_speeds(np.array([0.3, 0.3]), np.array([1.0, 1.0]), coeffs)
    assert right[1] > right[0]
    v, psi = wheel_motion(right, left, coeffs)
    assert np.allclose(v, 0.3) and np.allclose(psi, 1.0)


def test_fit_recovers_coefficients() -> None:
    rng = np.random.default_rng(3)
    truth = WheelModel(a=48, b=9, c=6.1, d=2.5)
    v = rng.uniform(-0.6, 0.6, 200)
    psi = rng.uniform(-4, 4, 200)
    right, left = truth.speeds(v, psi)
    fitted = WheelModel.fit(v, psi, right + rng.normal(0, 0.05, 200), left + rng.normal(0, 0.05, 200), robot_id=4)
    assert fitted.robot_id == 4
    assert np.allclose(fitted.coeffs, truth.coeffs, rtol=0.03)


def test_save_load_round_trip(tmp_path) -> None:
    model = WheelModel(robot_id=3, a=48, b=9)
    path = tmp_path / "wheels-3.json"
    model.save(path)
    data = json.loads(path.read_text())
    assert data["version"] == 1 and data["date"]
    assert WheelModel.load(path) == model


def test_load_refuses_other_versions_and_garbage(tmp_path) -> None:
    path = tmp_path / "w.json"
    path.write_text(json.dumps({"version": 2, "a": 37}))
    with pytest.raises(ValueError, match="version 2"):
        WheelModel.load(path)
    path.write_text("{not json")
    with pytest.raises(ValueError, match="cannot read"):
        WheelModel.load(path)
