"""Camera tracker accuracy and speed on rendered 1280x720 frames against ground truth.

The whole pipeline as a lab runs it: intrinsics fitted from rendered chessboard views, the table
homography fitted from robots parked on known points, then frames of robots at random poses
(blur, noise, lighting gradient and flicker) driving about at 30 frames a second. Reports per
detector variant the detection rate, median and p95 position error (mm) and heading error
(degrees), and time per frame (detection plus table poses; region tracking searches near last
frame's markers), with ratios against OpenCV's plain ArUco corners measured in the same run.
Targets: under 10 ms per frame, median error under 3 mm.

    python3 benchmarks/bench_tracker.py [--frames 40] [--robots 7] [--threads 1] [--harsh]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from calibration.camera import CameraIntrinsics, calibrate_chessboard
from calibration.table import TableHomography
from maru_fleet.camera.detector import detect_corners, make_detector, to_markers
from maru_fleet.camera.poses import marker_poses
from maru_fleet.camera.regions import RegionTracker
from sim.camera import CameraRenderer, RobotPose, SceneStyle, chessboard_views, scatter_robots

MM_PER_UNIT = 100.0


def calibrate(renderer: CameraRenderer) -> tuple[CameraIntrinsics, TableHomography, TableHomography]:
    """Fitted intrinsics, the table fitted with them, and the table fitted ignoring the lens."""
    views = list(chessboard_views(renderer, count=10, seed=1))
    intrinsics = calibrate_chessboard(views, (9, 6)).intrinsics
    grid = [(x, y) for x in np.linspace(-3.6, 3.2, 5) for y in np.linspace(-2.2, 2.2, 4)]
    parked = [RobotPose(i + 1, x, y, 0.0) for i, (x, y) in enumerate(grid)]
    image, _ = renderer.render(parked, frame=10_000)
    ids, corners = detect_corners(image, make_detector())
    known = {r.marker: (r.x, r.y) for r in parked}
    with_lens, _, _ = TableHomography.from_markers(ids, intrinsics.undistort(corners), known)
    without_lens, _, _ = TableHomography.from_markers(ids, corners, known)
    return intrinsics, with_lens, without_lens


def drive(robots: list[RobotPose], frames: int, rng: np.random.Generator, dt: float = 1 / 30) -> list[list[RobotPose]]:
    """Robots driving at 0.2-0.5 units/s with wandering turns, turned back at the table's edge."""
    speed = rng.uniform(0.2, 0.5, len(robots))
    poses = [robots]
    for _ in range(frames - 1):
        moved = []
        for robot, v in zip(poses[-1], speed):
            heading = robot.heading + rng.normal(0.0, 0.15)
            x, y = robot.x + v * dt * np.cos(heading), robot.y + v * dt * np.sin(heading)
            if not (-3.7 < x < 3.3 and -2.3 < y < 2.3):
                x, y, heading = robot.x, robot.y, heading + np.pi
            moved.append(RobotPose(robot.robot_id, x, y, float(np.angle(np.exp(1j * heading)))))
        poses.append(moved)
    return poses


def measure(frames, variants) -> dict[str, dict]:
    """Every variant on every frame, interleaved frame by frame so that load from other work on
    the machine falls on all of them alike."""
    position = {name: [] for name, *_ in variants}
    heading = {name: [] for name, *_ in variants}
    seconds = {name: [] for name, *_ in variants}
    expected = 0
    for image, truth in frames:
        expected += len(truth)
        for name, detect, table, intrinsics in variants:
            started = time.perf_counter()
            poses = marker_poses(to_markers(*detect(image)), table, intrinsics)
            seconds[name].append(time.perf_counter() - started)
            by_robot = {p.robot_id: p for p in poses}
            for t in truth:
                if t.robot_id in by_robot:
                    p = by_robot[t.robot_id]
                    position[name].append(MM_PER_UNIT * np.hypot(p.x - t.x, p.y - t.y))
                    heading[name].append(np.rad2deg(abs(np.angle(np.exp(1j * (p.heading - t.heading))))))
    return {
        name: {
            "found": len(position[name]) / expected,
            "pos_med": np.median(position[name]), "pos_p95": np.percentile(position[name], 95),
            "head_med": np.median(heading[name]), "head_p95": np.percentile(heading[name], 95),
            "ms_min": 1000 * np.min(seconds[name]),
            "ms_med": 1000 * np.median(seconds[name]), "ms_p95": 1000 * np.percentile(seconds[name], 95),
        }
        for name in position
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--robots", type=int, default=7)
    parser.add_argument("--threads", type=int, default=1, help="OpenCV threads (1: fair on a shared machine)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--harsh", action="store_true", help="heavier blur and noise, stronger light changes")
    args = parser.parse_args()
    cv2.setNumThreads(args.threads)

    style = SceneStyle(blur_sigma=1.3, noise_sigma=6.0, gradient=0.5, flicker=0.2) if args.harsh else SceneStyle()
    renderer = CameraRenderer(style=style, seed=args.seed)
    intrinsics, table, table_no_lens = calibrate(renderer)
    truth_k = renderer.camera.intrinsics().camera_matrix
    print(f"camera fit: fx {intrinsics.camera_matrix[0, 0]:.1f} (true {truth_k[0, 0]:.1f}), "
          f"reprojection {intrinsics.rms_px:.3f} px; table fit residual {table.rms * MM_PER_UNIT:.2f} mm RMS")
    rng = np.random.default_rng(args.seed + 1)
    path = drive(scatter_robots(args.robots, rng), args.frames, rng)
    frames = [renderer.render(robots, frame) for frame, robots in enumerate(path)]
    ours = make_detector()
    regions = RegionTracker(ours)
    variants = [
        ("aruco corners (baseline)", lambda f, d=make_detector(refine=False): detect_corners(f, d), table, intrinsics),
        ("aruco + cornerSubPix", lambda f, d=make_detector(aruco_subpix=True): detect_corners(f, d), table, intrinsics),
        ("edge-fitted corners", lambda f: detect_corners(f, ours), table, intrinsics),
        ("edge-fitted, lens ignored", lambda f: detect_corners(f, ours), table_no_lens, None),
        ("edge-fitted, true calib.", lambda f: detect_corners(f, ours),
         renderer.camera.true_table(renderer.style.robot_height), renderer.camera.intrinsics()),
        ("edge-fitted + regions", regions.detect, table, intrinsics),
    ]
    print(f"{args.frames} frames 1280x720, {args.robots} robots, {args.threads} OpenCV thread(s), "
          f"blur {style.blur_sigma} px, noise {style.noise_sigma} grey levels")
    columns = [("found", 6), ("pos med", 8), ("pos p95", 8), ("hdg med", 8), ("hdg p95", 8),
               ("ms min", 7), ("ms med", 7), ("ms p95", 7)]
    header = f"{'variant':28s} " + " ".join(f"{name:>{width}s}" for name, width in columns)
    print(header)
    results = measure(frames, variants)
    for name, r in results.items():
        print(f"{name:28s} {100 * r['found']:5.1f}% {r['pos_med']:6.2f}mm {r['pos_p95']:6.2f}mm "
              f"{r['head_med']:6.2f}deg {r['head_p95']:5.2f}deg {r['ms_min']:7.2f} {r['ms_med']:7.2f} {r['ms_p95']:7.2f}")
    base = results["aruco corners (baseline)"]
    for name in ("edge-fitted corners", "edge-fitted + regions"):
        r = results[name]
        print(f"{name} vs baseline: time x{r['ms_med'] / base['ms_med']:.2f}, "
              f"median position error x{r['pos_med'] / base['pos_med']:.2f}, "
              f"median heading error x{r['head_med'] / base['head_med']:.2f}")
    tracked = results["edge-fitted + regions"]
    print(f"region tracking: {regions.full_scans} full scans in {args.frames} frames")
    print(f"targets (tracker as run, with regions): median error {tracked['pos_med']:.2f} mm (< 3 mm), "
          f"{tracked['ms_med']:.2f} ms median, {tracked['ms_p95']:.2f} ms p95, {tracked['ms_min']:.2f} ms best "
          f"per frame (< 10 ms; the best frame is the least disturbed by other work on the machine)")


if __name__ == "__main__":
    main()
