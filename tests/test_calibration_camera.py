"""Camera calibration on rendered chessboard views recovers the intrinsics used to render them."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from calibration.camera import CameraIntrinsics, calibrate_chessboard
from deploy.commands import calibrate_cmd
from sim.camera import CameraRenderer, chessboard_views

INNER = (9, 6)


@pytest.fixture(scope="module")
def views() -> tuple[CameraRenderer, list[np.ndarray]]:
    renderer = CameraRenderer(seed=3)
    return renderer, [cv2.cvtColor(v, cv2.COLOR_BGR2GRAY) for v in chessboard_views(renderer, INNER, count=8, seed=1)]


def test_chessboard_fit_recovers_the_rendering_intrinsics(views) -> None:
    renderer, images = views
    fit = calibrate_chessboard(images, INNER)
    truth = renderer.camera.intrinsics()
    found = fit.intrinsics
    assert fit.skipped == [] and found.views == len(images) and found.image_size == (1280, 720)
    assert found.rms_px < 0.3 and max(fit.view_rms_px) < 0.5
    k, k_true = found.camera_matrix, truth.camera_matrix
    assert k[0, 0] == pytest.approx(k_true[0, 0], rel=0.01) and k[1, 1] == pytest.approx(k_true[1, 1], rel=0.01)
    assert np.allclose(k[:2, 2], k_true[:2, 2], atol=5.0)
    # Coefficients trade off against each other; what matters is that both undistort alike.
    u, v = np.meshgrid(np.linspace(130, 1150, 12), np.linspace(70, 650, 8))
    pixels = np.stack([u.ravel(), v.ravel()], axis=1)
    rays = [(lens.undistort(pixels) - lens.camera_matrix[:2, 2]) / lens.camera_matrix[0, 0] for lens in (found, truth)]
    assert np.abs(rays[0] - rays[1]).max() * k_true[0, 0] < 1.0
    ideal = CameraIntrinsics.pinhole(1280, 720, k_true[0, 0])
    assert np.abs(ideal.undistort(pixels) - truth.undistort(pixels)).max() > 20.0  # the lens is strong


def test_too_few_views_are_refused(views) -> None:
    _, images = views
    blank = np.full_like(images[0], 128)
    with pytest.raises(ValueError, match="found in 2 image"):
        calibrate_chessboard([images[0], images[1], blank], INNER)


def test_calibrate_camera_command_writes_and_reports(tmp_path, views) -> None:
    _, images = views
    paths = []
    for i, image in enumerate(images[:5]):
        paths.append(tmp_path / f"view{i}.png")
        cv2.imwrite(str(paths[-1]), image)
    app = typer.Typer()
    calibrate_cmd.register(app)
    out = tmp_path / "camera.json"
    result = CliRunner().invoke(app, ["calibrate", "camera", *map(str, paths), "--inner", "9x6", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "camera: 5 views, reprojection error" in result.output and "view4.png:" in result.output
    assert CameraIntrinsics.load(out).views == 5
    bad = CliRunner().invoke(app, ["calibrate", "camera", str(paths[0]), "--inner", "9by6"])
    assert bad.exit_code == 2 and bad.output.strip() == "error: --inner '9by6' is not COLSxROWS (e.g. 9x6)"
