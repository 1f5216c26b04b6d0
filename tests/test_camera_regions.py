"""Region tracking gives what full-frame detection gives, and falls back to the full frame in time."""

from __future__ import annotations

import numpy as np
import pytest

from maru_fleet.camera.detector import detect_corners, make_detector
from maru_fleet.camera.regions import RegionTracker
from sim.camera import CameraRenderer, RobotPose


@pytest.fixture(scope="module")
def renderer() -> CameraRenderer:
    return CameraRenderer(seed=21)


def _moving(step: int) -> list[RobotPose]:
    """Three robots driving 0.4 units/s at 30 frames a second; robot 3 turns on the spot."""
    d = 0.4 / 30 * step
    return [RobotPose(1, -3.0 + d, 1.5, 0.0), RobotPose(2, 2.0, -1.0 - d, -np.pi / 2),
            RobotPose(3, 0.5, 0.5, 0.1 * step)]


def test_tracked_markers_match_full_frame_detection(renderer) -> None:
    detector = make_detector()
    regions = RegionTracker(detector, full_every=100)
    for step in range(8):
        image, _ = renderer.render(_moving(step), frame=step)
        ids, corners = regions.detect(image)
        full_ids, full_corners = detect_corners(image, detector)
        assert list(ids) == list(full_ids) == [1, 2, 3]
        assert np.abs(corners - full_corners).max() < 0.1
    assert regions.full_scans == 1


def test_new_and_vanished_robots(renderer) -> None:
    regions = RegionTracker(make_detector(), full_every=4)
    robots = _moving(0)
    regions.detect(renderer.render(robots, frame=0)[0])
    newcomer = robots + [RobotPose(4, -1.0, -2.0, 1.0)]
    seen = [list(regions.detect(renderer.render(newcomer, frame=f)[0])[0]) for f in range(1, 5)]
    assert seen[:3] == [[1, 2, 3]] * 3 and seen[3] == [1, 2, 3, 4]  # picked up at the periodic full scan
    scans = regions.full_scans
    ids, _ = regions.detect(renderer.render(newcomer[1:], frame=6)[0])
    assert list(ids) == [2, 3, 4] and regions.full_scans == scans + 1  # robot 1 lost: full frame at once
