"""The detector on rendered frames: poses within a few mm, and undistortion is what gets them there."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.table import TableHomography
from maru_fleet.camera.detector import detect_corners, detect_markers, make_detector
from maru_fleet.camera.poses import detections_to_poses, marker_poses
from maru_fleet.messages import CameraDetections
from sim.camera import CameraRenderer, RobotPose, SceneStyle, robots_from_truth, scatter_robots
from sim.sim_topics import SimRobotTruth, SimTruth


@pytest.fixture(scope="module")
def renderer() -> CameraRenderer:
    return CameraRenderer(seed=11)


def _angle(a: float) -> float:
    return abs(float(np.angle(np.exp(1j * a))))


def test_renderer_is_deterministic_and_its_frames_vary(renderer) -> None:
    robots = scatter_robots(5, np.random.default_rng(3))
    first, truth = renderer.render(robots, frame=4)
    again, _ = renderer.render(robots, frame=4)
    other, _ = renderer.render(robots, frame=5)
    assert first.shape == (720, 1280, 3) and first.dtype == np.uint8
    assert np.array_equal(first, again)
    assert not np.array_equal(first, other)  # noise and flicker change from frame to frame
    assert [t.robot_id for t in truth] == [r.robot_id for r in robots]
    assert np.all((truth[0].corners >= 0) & (truth[0].corners < [1280, 720]))


def test_detector_recovers_poses_within_a_few_mm(renderer) -> None:
    detector = make_detector()
    table = renderer.camera.true_table(renderer.style.robot_height)
    intrinsics = renderer.camera.intrinsics()
    rng = np.random.default_rng(0)
    position_mm, heading_deg, expected = [], [], 0
    for frame in range(4):
        image, truth = renderer.render(scatter_robots(7, rng), frame)
        expected += len(truth)
        poses = {p.robot_id: p for p in marker_poses(detect_markers(image, detector), table, intrinsics)}
        for t in truth:
            if t.robot_id in poses:
                p = poses[t.robot_id]
                position_mm.append(100.0 * np.hypot(p.x - t.x, p.y - t.y))
                heading_deg.append(np.rad2deg(_angle(p.heading - t.heading)))
                assert p.side == pytest.approx(renderer.style.marker_size, rel=0.05)
    assert len(position_mm) >= 0.9 * expected
    assert np.median(position_mm) < 1.0 and max(position_mm) < 3.0
    assert np.median(heading_deg) < 1.5 and max(heading_deg) < 5.0


def test_edge_refinement_beats_the_raw_aruco_corners(renderer) -> None:
    image, truth = renderer.render(scatter_robots(8, np.random.default_rng(1)), frame=2)
    errors = {}
    for name, detector in {"raw": make_detector(refine=False), "edges": make_detector()}.items():
        ids, corners = detect_corners(image, detector)
        found = [(corners[list(ids).index(t.marker_id)], t.corners) for t in truth if t.marker_id in ids]
        errors[name] = np.median([np.linalg.norm(c - e, axis=1) for c, e in found])
    assert errors["edges"] < 0.6 * errors["raw"]


def test_undistortion_matters(renderer) -> None:
    """Fit the table on a grid of parked robots with and without the intrinsics; test elsewhere."""
    detector = make_detector()
    intrinsics = renderer.camera.intrinsics()
    grid = [(x, y) for x in np.linspace(-3.6, 3.2, 5) for y in np.linspace(-2.2, 2.2, 4)]
    parked = [RobotPose(i + 1, x, y, 0.0) for i, (x, y) in enumerate(grid)]
    image, _ = renderer.render(parked, frame=0)
    ids, corners = detect_corners(image, detector)
    known = {r.marker: (r.x, r.y) for r in parked}
    with_lens, _, _ = TableHomography.from_markers(ids, intrinsics.undistort(corners), known)
    without_lens, _, _ = TableHomography.from_markers(ids, corners, known)

    test_image, truth = renderer.render(scatter_robots(8, np.random.default_rng(7)), frame=1)
    markers = detect_markers(test_image, detector)
    errors = {}
    for name, table, lens in [("with", with_lens, intrinsics), ("without", without_lens, None)]:
        poses = {p.robot_id: p for p in marker_poses(markers, table, lens)}
        errors[name] = np.median([100.0 * np.hypot(poses[t.robot_id].x - t.x, poses[t.robot_id].y - t.y)
                                  for t in truth if t.robot_id in poses])
    assert errors["with"] < 1.5
    assert errors["without"] > 3.0 * errors["with"] and errors["without"] > 2.0


def test_marker_map_names_robots_and_drops_strangers(renderer) -> None:
    robots = [RobotPose(3, -1.0, 0.5, 0.2, marker_id=40), RobotPose(9, 1.5, -1.0, -2.0, marker_id=41),
              RobotPose(5, 0.0, -2.0, 1.0, marker_id=49)]
    image, _ = renderer.render(robots, frame=0)
    message = CameraDetections(camera="top", t=12.5, markers=detect_markers(image, make_detector()))
    assert [m.marker_id for m in message.markers] == [40, 41, 49]
    poses = detections_to_poses(message, renderer.camera.true_table(renderer.style.robot_height),
                                renderer.camera.intrinsics(), {40: 3, 41: 9})
    assert [(p.marker_id, p.robot_id) for p in poses] == [(40, 3), (41, 9)]
    assert poses[1].x == pytest.approx(1.5, abs=0.01) and poses[1].y == pytest.approx(-1.0, abs=0.01)


def test_harsher_images_still_read(renderer) -> None:
    harsh = CameraRenderer(renderer.camera, SceneStyle(blur_sigma=1.3, noise_sigma=6.0, gradient=0.5, flicker=0.2), seed=2)
    robots = scatter_robots(6, np.random.default_rng(5))
    image, truth = harsh.render(robots, frame=3)
    table = harsh.camera.true_table(harsh.style.robot_height)
    poses = {p.robot_id: p for p in marker_poses(detect_markers(image, make_detector()), table, harsh.camera.intrinsics())}
    assert len(poses) >= 5
    assert all(100.0 * np.hypot(poses[t.robot_id].x - t.x, poses[t.robot_id].y - t.y) < 5.0 for t in truth if t.robot_id in poses)


def test_simulated_robots_render_where_the_simulation_has_them(renderer) -> None:
    state = dict(vx=0.0, vy=0.0, v=0.0, psi=0.0, dropout=False)
    truth = SimTruth(t=3.0, robots=[SimRobotTruth(robot_id=2, x=0.7, y=-0.4, heading=1.0, **state),
                                    SimRobotTruth(robot_id=5, x=-2.2, y=1.3, heading=-2.0, **state)])
    robots = robots_from_truth(truth, {2: 12, 5: 15})
    image, _ = renderer.render(robots, frame=0)
    poses = marker_poses(detect_markers(image, make_detector()), renderer.camera.true_table(renderer.style.robot_height),
                         renderer.camera.intrinsics(), {12: 2, 15: 5})
    assert [(p.robot_id, round(p.x, 2), round(p.y, 2)) for p in poses] == [(2, 0.7, -0.4), (5, -2.2, 1.3)]
