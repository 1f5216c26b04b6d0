"""`maru camera` on a rendered video file publishes CameraDetections on real Zenoh (loopback)."""

from __future__ import annotations

import logging
import signal
import subprocess
import sys
import threading

import cv2
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from bus_helpers import endpoint, free_port, wait_until
from deploy.commands import camera_cmd
from maru_fleet.bus import Bus, BusConfig
from maru_fleet.camera.detector import make_detector
from maru_fleet.camera.poses import detections_to_poses
from maru_fleet.camera.tracker import CameraTracker, TableView, open_capture
from maru_fleet.messages import CameraDetections
from sim.camera import CameraRenderer, RobotPose

MARKERS = {21: 1, 22: 2, 23: 3, 24: 4}  # marker id -> robot id, as a lab would configure it
ROBOTS = [
    RobotPose(1, -2.5, 1.2, 0.3, marker_id=21),
    RobotPose(2, 1.5, 1.0, -1.2, marker_id=22),
    RobotPose(3, -1.0, -1.5, 2.5, marker_id=23),
    RobotPose(4, 2.8, -1.9, -2.9, marker_id=24),
]

# The command as `maru` runs it once registered; built here so the test does not depend on the CLI list.
RUN_COMMAND = (
    "import logging, sys, typer; from deploy.commands import camera_cmd; logging.basicConfig(level='INFO'); "
    "app = typer.Typer(); camera_cmd.register(app); app(sys.argv[1:])"
)


@pytest.fixture(scope="module")
def video(tmp_path_factory) -> tuple[str, CameraRenderer]:
    renderer = CameraRenderer(seed=5)
    path = str(tmp_path_factory.mktemp("camera") / "table.avi")
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (renderer.camera.width, renderer.camera.height))
    assert writer.isOpened(), "OpenCV cannot write MJPG video here"
    for frame in range(3):
        image, _truth = renderer.render(ROBOTS, frame)
        writer.write(image)
    writer.release()
    return path, renderer


def test_camera_command_publishes_detections_that_map_to_the_robots(video, tmp_path) -> None:
    path, renderer = video
    renderer.camera.intrinsics().save(tmp_path / "camera.json")
    renderer.camera.true_table(renderer.style.robot_height).save(tmp_path / "table.json")
    port = free_port()
    received: list[CameraDetections] = []
    lock = threading.Lock()

    def keep(message: CameraDetections, _key: str) -> None:
        with lock:
            received.append(message)

    config = BusConfig(prefix="camtest", listen=(endpoint(port),), connect=())
    with Bus(config) as bus:
        bus.subscribe(bus.keys.detections("top"), CameraDetections, keep)
        markers = ",".join(f"{m}={r}" for m, r in MARKERS.items())
        command = [sys.executable, "-c", RUN_COMMAND, "--source", path, "--loop", "--name", "top",
                   "--prefix", "camtest", "--markers", markers, "--connect", endpoint(port),
                   "--intrinsics", str(tmp_path / "camera.json"), "--table", str(tmp_path / "table.json")]
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            wait_until(lambda: len(received) >= 5, timeout=30, what="five camera detections")
        finally:
            process.send_signal(signal.SIGTERM)
            _out, err = process.communicate(timeout=15)
        assert process.returncode == 0, err
        assert "robots 1@(-2.50,1.20), 2@(1.50,1.00), 3@(-1.00,-1.50), 4@(2.80,-1.90)" in err  # the status line

    with lock:
        messages = list(received[-3:])
    times = [m.t for m in messages]
    assert times == sorted(times) and len(set(times)) == len(times)
    truth = {r.robot_id: r for r in ROBOTS}
    for message in messages:
        assert message.camera == "top"
        poses = detections_to_poses(message, renderer.camera.true_table(renderer.style.robot_height),
                                    renderer.camera.intrinsics(), MARKERS)
        assert sorted(p.robot_id for p in poses) == [1, 2, 3, 4]
        for pose in poses:
            robot = truth[pose.robot_id]
            assert np.hypot(pose.x - robot.x, pose.y - robot.y) < 0.02  # 2 mm, through MJPG compression
            assert abs(np.angle(np.exp(1j * (pose.heading - robot.heading)))) < np.deg2rad(3.0)


def test_camera_command_refuses_bad_arguments_in_one_line() -> None:
    app = typer.Typer()
    camera_cmd.register(app)
    runner = CliRunner()
    missing = runner.invoke(app, ["--source", "/nonexistent/video.avi"])
    assert missing.exit_code == 2
    assert missing.output.strip() == (
        "error: camera source '/nonexistent/video.avi' is neither a device index nor an existing video file"
    )
    bad_map = runner.invoke(app, ["--markers", "7:1"])
    assert bad_map.exit_code == 2 and "MARKER=ROBOT" in bad_map.output


def test_marker_map_parsing() -> None:
    assert camera_cmd.parse_marker_map("7=1, 8=2") == {7: 1, 8: 2}
    assert camera_cmd.parse_marker_map(None) is None


def test_tracker_in_process_reads_the_file_to_its_end_and_locates_robots(video, caplog) -> None:
    path, renderer = video
    lens = renderer.camera.intrinsics()
    view = TableView(renderer.camera.true_table(renderer.style.robot_height), lens, MARKERS)
    config = BusConfig(prefix="camtest2", listen=(endpoint(free_port()),), connect=())
    caplog.set_level(logging.INFO, logger="maru_fleet.camera.tracker")
    with Bus(config) as bus:
        capture, is_file = open_capture(path)
        tracker = CameraTracker(bus, capture, "side", make_detector(), view=view)
        first = tracker.step()
        assert is_file and first is not None and [m.marker_id for m in first.markers] == sorted(MARKERS)
        for robot in ROBOTS:
            x, y = tracker.stats.seen[robot.robot_id]
            assert np.hypot(x - robot.x, y - robot.y) < 0.02
        stats = tracker.run(threading.Event())
        capture.release()
    assert stats.frames == 3 and stats.markers == 12  # no --loop: the file ends after its 3 frames
    assert any("camera side: 3 frames, 4.0 markers a frame" in r.getMessage() for r in caplog.records)
