"""`maru camera`: the camera tracker (frames -> ArUco detections on the bus)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from deploy.stack_options import CONNECT_HELP, LISTEN_HELP, bus_config, fail, load_config_or_exit, stop_on_signals


def parse_marker_map(text: str | None) -> dict[int, int] | None:
    """"7=1,8=2" -> {7: 1, 8: 2} (marker id -> robot id); None or "" -> None (marker id = robot id)."""
    if not text:
        return None
    mapping: dict[int, int] = {}
    for item in text.split(","):
        marker, sep, robot = item.partition("=")
        if not sep or not marker.strip().isdigit() or not robot.strip().isdigit():
            raise ValueError(f"marker map item {item!r} is not MARKER=ROBOT (e.g. --markers 7=1,8=2)")
        mapping[int(marker)] = int(robot)
    return mapping


def register(app: typer.Typer) -> None:
    @app.command("camera")
    def camera(
        source: str = typer.Option("0", "--source", help="camera device index, or a video file to play"),
        name: str = typer.Option("top", "--name", help="camera name in the key space"),
        dictionary: str = typer.Option("4X4_50", help="ArUco dictionary of the robots' markers"),
        fps: Optional[float] = typer.Option(None, help="play a video file at this rate (default: its own)"),
        loop: bool = typer.Option(False, help="replay a video file from the start when it ends"),
        max_frames: Optional[int] = typer.Option(None, help="stop after this many frames"),
        intrinsics: Optional[Path] = typer.Option(None, help="camera calibration, for the status line"),
        table: Optional[Path] = typer.Option(None, help="table calibration, for the status line"),
        markers: Optional[str] = typer.Option(None, help="marker id -> robot id, e.g. 7=1,8=2 (default: equal)"),
        config: Optional[Path] = typer.Option(None, "--config", help="lab configuration to take bus settings from"),
        prefix: Optional[str] = typer.Option(None, help="key prefix of the fleet (default maru)"),
        connect: Optional[list[str]] = typer.Option(None, "--connect", help=CONNECT_HELP),
        listen: Optional[list[str]] = typer.Option(None, "--listen", help=LISTEN_HELP),
    ) -> None:
        """Detect the robots' ArUco markers in camera frames and publish them as camera detections."""
        from calibration.camera import CameraIntrinsics
        from calibration.files import load_or_warn
        from calibration.table import TableHomography
        from maru_fleet.bus import Bus, BusError
        from maru_fleet.camera.detector import make_detector
        from maru_fleet.camera.tracker import CameraTracker, TableView, file_fps, open_capture
        from maru_fleet.clock import FleetClock

        lab = load_config_or_exit(config)
        try:
            marker_map = parse_marker_map(markers)
            detector = make_detector(dictionary)
            lens = load_or_warn(CameraIntrinsics, intrinsics, "lens distortion is not corrected") if intrinsics else None
            plane = load_or_warn(TableHomography, table, "the status line shows no positions") if table else None
            capture, is_file = open_capture(source)
        except ValueError as error:
            raise fail(str(error)) from None
        view = TableView(plane, lens, marker_map) if plane is not None else None
        pace = (fps or file_fps(capture)) if is_file else None
        cfg = bus_config(prefix or (lab.prefix if lab else "maru"), connect, listen, lab.router if lab else None)
        stop = stop_on_signals()
        try:
            with Bus(cfg) as bus:
                clock = FleetClock()
                clock.follow(bus)
                CameraTracker(bus, capture, name, detector, clock, pace, loop, view).run(stop, max_frames)
        except BusError as error:
            raise fail(str(error)) from None
        finally:
            capture.release()
