"""Table homography: exact on synthetic points, and fitted from rendered markers at known points."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import typer
import yaml
from typer.testing import CliRunner

from calibration.table import TableHomography, fit_homography, square_centres
from deploy.commands import calibrate_cmd
from maru_fleet.camera.detector import detect_corners, make_detector
from sim.camera import CameraRenderer, RobotPose

PARKED = [RobotPose(i + 1, x, y, h) for i, (x, y, h) in enumerate(
    [(-3.5, -2.2, 0.0), (-3.5, 2.2, 1.0), (3.1, -2.2, 2.0), (3.1, 2.2, -1.0), (-0.2, 0.0, 0.5), (-1.8, 1.0, -2.5),
     (1.5, -1.2, 3.0)])]


def test_fit_is_exact_on_a_true_homography() -> None:
    h = np.array([[0.011, 0.002, -4.1], [-0.001, -0.012, 2.9], [1e-5, 2e-5, 1.0]])
    px = np.random.default_rng(0).uniform([0, 0], [1280, 720], size=(12, 2))
    table = (px @ h[:, :2].T + h[:, 2])[:, :2] / (px @ h[2, :2] + h[2, 2])[:, None]
    fitted = TableHomography.fit(px, table)
    assert np.allclose(fitted.matrix, h / h[2, 2], rtol=1e-6, atol=1e-10)
    assert fitted.rms < 1e-9 and fitted.points == 12
    assert np.allclose(fitted.table_to_px(fitted.px_to_table(px)), px)


def test_degenerate_and_too_few_points_are_refused() -> None:
    with pytest.raises(ValueError, match="four"):
        fit_homography(np.zeros((3, 2)), np.zeros((3, 2)))
    line = np.column_stack([np.arange(6.0), 2 * np.arange(6.0)])
    with pytest.raises(ValueError, match="degenerate"):
        fit_homography(line, line)


def test_square_centres_are_perspective_correct() -> None:
    h = np.array([[1.0, 0.2, 5.0], [0.1, 1.3, 2.0], [0.004, 0.002, 1.0]])
    square = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]]) * 20 + 100
    image = (square @ h[:, :2].T + h[:, 2])
    image = image[:, :2] / image[:, 2:]
    centre = np.array([100.0, 100.0, 1.0]) @ h.T
    assert np.allclose(square_centres(image[None])[0], centre[:2] / centre[2])
    assert not np.allclose(image.mean(axis=0), centre[:2] / centre[2], atol=0.05)


@pytest.fixture(scope="module")
def parked_frames() -> tuple[CameraRenderer, list[np.ndarray]]:
    renderer = CameraRenderer(seed=4)
    return renderer, [renderer.render(PARKED, frame)[0] for frame in range(2)]


def test_table_fit_from_rendered_markers_matches_the_truth(parked_frames) -> None:
    renderer, frames = parked_frames
    intrinsics = renderer.camera.intrinsics()
    found = [detect_corners(f, make_detector()) for f in frames]
    ids = np.concatenate([f[0] for f in found])
    corners = intrinsics.undistort(np.concatenate([f[1] for f in found]))
    known = {r.marker: (r.x, r.y) for r in PARKED}
    fitted, used, residuals = TableHomography.from_markers(ids, corners, known)
    assert list(used) == sorted(known) and residuals.max() < 0.005  # 0.5 mm
    truth = renderer.camera.true_table(renderer.style.robot_height)
    xy = np.stack(np.meshgrid(np.linspace(-4, 3.6, 9), np.linspace(-2.6, 2.6, 6)), axis=-1).reshape(-1, 2)
    px = truth.table_to_px(xy)
    assert np.abs(fitted.px_to_table(px) - xy).max() < 0.01  # within 1 mm over the whole table
    with pytest.raises(ValueError, match=r"saw 3 .*known but not seen: \[90, 91\]"):
        TableHomography.from_markers(ids[:3], corners[:3], {**{int(i): known[int(i)] for i in ids[:3]}, 90: (0, 0), 91: (1, 1)})


def test_calibrate_table_command(tmp_path, parked_frames) -> None:
    renderer, frames = parked_frames
    image = tmp_path / "parked.png"
    cv2.imwrite(str(image), frames[0])
    known = tmp_path / "known.yaml"
    known.write_text(yaml.safe_dump({r.marker: [r.x, r.y] for r in PARKED}))
    lens = tmp_path / "camera.json"
    renderer.camera.intrinsics().save(lens)
    out = tmp_path / "table.json"
    app = typer.Typer()
    calibrate_cmd.register(app)
    result = CliRunner().invoke(app, ["calibrate", "table", str(image), "--known", str(known),
                                      "--intrinsics", str(lens), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert result.output.startswith("table: 7 markers, residual ") and "marker 7:" in result.output
    assert TableHomography.load(out).points == 7
    known.write_text("1: [0.0]\n")
    bad = CliRunner().invoke(app, ["calibrate", "table", str(image), "--known", str(known)])
    assert bad.exit_code == 2 and "entry 1: expected MARKER_ID: [x, y]" in bad.output
