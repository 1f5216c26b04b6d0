"""Projector calibration: px <-> world affine, headings, fitting, files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibration.projector import ProjectorCalibration


def test_default_is_100_px_per_unit_centred_y_up() -> None:
    cal = ProjectorCalibration()
    assert np.allclose(cal.px_to_world([[100, 0], [0, 100], [-400, -260]]), [[1, 0], [0, 1], [-4, -2.6]])
    assert cal.heading_to_world(90.0) == pytest.approx(np.pi / 2)


def test_vectorised_round_trip() -> None:
    cal = ProjectorCalibration.from_scale(px_per_unit=95.0, origin_px=(640.0, 360.0), y_up=False)
    rng = np.random.default_rng(0)
    world = rng.uniform(-4, 4, size=(3, 50, 2))
    px = cal.world_to_px(world)
    assert px.shape == world.shape
    assert np.allclose(cal.px_to_world(px), world)
    assert np.allclose(cal.px_to_world([640.0, 360.0]), [0.0, 0.0])
    # y down in pixels: a pixel below the origin is up in the world.
    assert cal.px_to_world([640.0, 260.0])[1] > 0


def test_headings_follow_a_flipped_axis() -> None:
    cal = ProjectorCalibration.from_scale(y_up=False)
    headings = np.array([0.0, 30.0, 90.0, -135.0])
    world = cal.heading_to_world(headings)
    assert np.allclose(world, np.deg2rad(-headings))
    assert np.allclose(cal.heading_to_px(world), headings)


def test_fit_recovers_a_rotated_projector() -> None:
    angle = np.deg2rad(7.0)
    linear = 0.0101 * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    offset = np.array([0.3, -0.2])
    rng = np.random.default_rng(1)
    px = rng.uniform(-400, 400, size=(20, 2))
    world = px @ linear.T + offset
    cal = ProjectorCalibration.fit(px, world)
    assert np.allclose(cal.linear, linear) and np.allclose(cal.offset, offset)
    assert cal.heading_to_world(0.0) == pytest.approx(angle)


def test_singular_and_underdetermined_fits_are_refused() -> None:
    with pytest.raises(ValueError, match="three"):
        ProjectorCalibration.fit([[0, 0], [1, 1]], [[0, 0], [1, 1]])
    with pytest.raises(ValueError, match="singular"):
        ProjectorCalibration.fit([[0, 0], [1, 1], [2, 2]], [[0, 0], [1, 1], [2, 2]])


def test_save_load_round_trip(tmp_path) -> None:
    cal = ProjectorCalibration.from_scale(px_per_unit=98.0, origin_px=(3.0, -2.0))
    path = tmp_path / "projector.json"
    cal.save(path)
    assert json.loads(path.read_text())["version"] == 1
    assert ProjectorCalibration.load(path) == cal
    path.write_text(json.dumps({"version": 0}))
    with pytest.raises(ValueError, match="version 0"):
        ProjectorCalibration.load(path)
