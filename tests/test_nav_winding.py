"""Winding numbers on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from maru_fleet.navigation.winding import (
    winding_from_bearings,
    winding_number,
    winding_number_of_pair,
    wrap_angle,
)


def _circle(turns: float, n: int) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * np.pi * turns, n)
    return np.stack((np.cos(t), np.sin(t)), axis=-1)


def test_full_turn_is_one() -> None:
    assert winding_number(_circle(1.0, 9)) == pytest.approx(1.0)
    assert winding_number(_circle(-1.0, 9)) == pytest.approx(-1.0)


def test_half_pass_on_each_side_is_half() -> None:
    left = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    right = np.array([[1.0, 0.0], [0.0, -1.0], [-1.0, 0.0]])
    assert winding_number(left) == pytest.approx(0.5)
    assert winding_number(right) == pytest.approx(-0.5)


def test_straight_pass_matches_the_subtended_angle() -> None:
    # ego at the origin, a neighbour moving along y = d from x = -a to x = +a (left of the ego's
    # +x axis as seen from above): the bearing sweeps from pi - atan(d/a) down to atan(d/a).
    a, d = 3.0, 0.5
    xs = np.linspace(-a, a, 41)
    rel = np.stack((xs, np.full_like(xs, d)), axis=-1)
    expected = -(np.pi - 2.0 * np.arctan(d / a)) / (2.0 * np.pi)
    assert winding_number(rel) == pytest.approx(expected)
    mirrored = rel * np.array([1.0, -1.0])
    assert winding_number(mirrored) == pytest.approx(-expected)


def test_wrap_across_pi_takes_the_short_way() -> None:
    theta = np.deg2rad([170.0, -170.0])  # +20 degrees through pi, not -340
    assert winding_from_bearings(theta) == pytest.approx(20.0 / 360.0)
    rel = np.stack((np.cos(theta), np.sin(theta)), axis=-1)
    assert winding_number(rel) == pytest.approx(20.0 / 360.0)


def test_stationary_is_zero() -> None:
    rel = np.tile([[0.3, -1.2]], (11, 1))
    assert winding_number(rel) == 0.0


def test_wrap_interval_is_half_open() -> None:
    assert wrap_angle(np.pi) == pytest.approx(np.pi)
    assert wrap_angle(-np.pi) == pytest.approx(np.pi)
    assert wrap_angle(3.0 * np.pi / 2.0) == pytest.approx(-np.pi / 2.0)


def test_batched_over_leading_dims_and_pair_form() -> None:
    rels = np.stack([_circle(1.0, 9), _circle(0.5, 9), np.tile([[1.0, 0.0]], (9, 1))])
    batch = np.broadcast_to(rels, (2, 3, 9, 2))
    np.testing.assert_allclose(winding_number(batch), [[1.0, 0.5, 0.0]] * 2, atol=1e-12)
    ego = np.zeros((9, 2)) + 2.0
    assert winding_number_of_pair(ego, ego + _circle(1.0, 9)) == pytest.approx(1.0)
