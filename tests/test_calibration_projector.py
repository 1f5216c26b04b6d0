"""Projector fit from robots at known points or seen by the camera: residuals reported."""

from __future__ import annotations

import threading

import numpy as np
import typer
from typer.testing import CliRunner

from bus_helpers import endpoint, free_port
from calibration.projector import ProjectorCalibration
from deploy.commands import calibrate_cmd
from maru_fleet.bus import Bus, BusConfig
from maru_fleet.camera.detector import detect_markers, make_detector
from maru_fleet.messages import CameraDetections, RobotStatus
from sim.camera import CameraRenderer, RobotPose


def _pairs(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, ProjectorCalibration]:
    truth = ProjectorCalibration(affine=((0.0102, 0.0004, -3.9), (0.0003, -0.0099, 2.7)))
    world = rng.uniform([-3.8, -2.4], [3.4, 2.4], size=(9, 2))
    px = np.round(truth.world_to_px(world))  # robots report whole pixels
    return px, world, truth


def _max_disagreement(a: ProjectorCalibration, b: ProjectorCalibration) -> float:
    """Largest distance (world units) between where two calibrations put the same pixels."""
    px = np.stack(np.meshgrid(np.linspace(0, 800, 9), np.linspace(0, 520, 6)), axis=-1).reshape(-1, 2)
    return float(np.abs(a.px_to_world(px) - b.px_to_world(px)).max())


def test_residuals_are_the_pixel_rounding_and_flag_a_misplaced_robot() -> None:
    px, world, truth = _pairs(np.random.default_rng(0))
    fitted = ProjectorCalibration.fit(px, world)
    residuals = fitted.residuals(px, world)
    assert residuals.max() < 0.01  # under 1 mm: half a pixel is 0.5 mm
    assert _max_disagreement(fitted, truth) < 0.01
    moved = world.copy()
    moved[4] += [0.2, 0.0]  # one robot 2 cm off its marked spot
    misfit = ProjectorCalibration.fit(px, moved).residuals(px, moved)
    assert int(np.argmax(misfit)) == 4 and misfit[4] > 0.08


def test_calibrate_projector_command(tmp_path) -> None:
    px, world, truth = _pairs(np.random.default_rng(1))
    points = tmp_path / "points.csv"
    lines = ["px_x,px_y,x,y"] + [f"{p[0]:.0f},{p[1]:.0f},{w[0]:.4f},{w[1]:.4f}" for p, w in zip(px, world)]
    points.write_text("\n".join(lines) + "\n")
    out = tmp_path / "projector.json"
    app = typer.Typer()
    calibrate_cmd.register(app)
    result = CliRunner().invoke(app, ["calibrate", "projector", "--points", str(points), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert result.output.startswith("projector: 9 points, residual ") and len(result.output.splitlines()) == 10
    assert _max_disagreement(ProjectorCalibration.load(out), truth) < 0.01
    points.write_text("px_x,px_y,x\n1,2,3\n")
    bad = CliRunner().invoke(app, ["calibrate", "projector", "--points", str(points)])
    assert bad.exit_code == 2
    assert bad.output.strip() == f"error: {points}: expected CSV columns px_x, px_y, x, y with numbers in every row"


def test_calibrate_projector_from_camera_over_zenoh(tmp_path) -> None:
    """Robots report pattern pixels and are seen by the (rendered) camera: no hand-measured points."""
    truth = ProjectorCalibration(affine=((0.0101, 0.0003, -3.95), (0.0002, -0.0100, 2.65)))
    robots = [RobotPose(i + 1, x, y, h) for i, (x, y, h) in
              enumerate([(-3.0, 1.8, 0.0), (2.5, 1.6, 1.0), (2.8, -1.9, 2.0), (-2.6, -1.7, -1.0), (0.1, 0.2, 0.4)])]
    renderer = CameraRenderer(seed=8)
    image, _ = renderer.render(robots, frame=0)
    detections = CameraDetections(camera="top", t=1.0, markers=detect_markers(image, make_detector()))
    statuses = []
    for r in robots:
        x_px, y_px = np.round(truth.world_to_px([r.x, r.y])).astype(int)
        statuses.append(RobotStatus(robot_id=r.robot_id, x_px=int(x_px), y_px=int(y_px), heading_deg=0,
                                    battery_mv=3900, yaw_deg=0.0, pitch_deg=0.0, roll_deg=0.0, t=1.0))
    renderer.camera.true_table(renderer.style.robot_height).save(tmp_path / "table.json")
    renderer.camera.intrinsics().save(tmp_path / "camera.json")
    port = free_port()
    stop = threading.Event()
    with Bus(BusConfig(prefix="projtest", listen=(endpoint(port),), connect=())) as bus:

        def publish() -> None:
            while not stop.wait(0.05):
                bus.publish(bus.keys.detections("top"), detections)
                for status in statuses:
                    bus.publish(bus.keys.status(status.robot_id), status)

        publisher = threading.Thread(target=publish, daemon=True)
        publisher.start()
        app = typer.Typer()
        calibrate_cmd.register(app)
        out = tmp_path / "projector.json"
        try:
            result = CliRunner().invoke(app, [
                "calibrate", "projector", "--from-camera", "--seconds", "1.5", "--prefix", "projtest",
                "--table", str(tmp_path / "table.json"), "--intrinsics", str(tmp_path / "camera.json"),
                "--connect", endpoint(port), "--listen", "tcp/127.0.0.1:0", "--out", str(out)])
        finally:
            stop.set()
            publisher.join(5)
    assert result.exit_code == 0, result.output
    assert result.output.startswith("projector: 5 points") and "robot 5 at (0.10, 0.20)" in result.output
    assert _max_disagreement(ProjectorCalibration.load(out), truth) < 0.01  # under 1 mm over the table


def test_from_camera_needs_the_table_and_one_source(tmp_path) -> None:
    app = typer.Typer()
    calibrate_cmd.register(app)
    neither = CliRunner().invoke(app, ["calibrate", "projector"])
    assert neither.exit_code == 2 and neither.output.strip() == "error: give either --points FILE or --from-camera"
    no_table = CliRunner().invoke(app, ["calibrate", "projector", "--from-camera"])
    assert no_table.exit_code == 2 and "needs --table" in no_table.output
