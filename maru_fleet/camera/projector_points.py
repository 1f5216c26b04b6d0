"""Point pairs for the projector fit from the camera: where each robot says it is, where it is seen.

With the camera calibrated, robots standing anywhere on the table give projector-pixel / table
pairs without measuring a single position by hand: the robot reports the pattern's pixel, the
camera sees its marker. Both are averaged over the collection window (robots stand still), which
also averages away the pattern's whole-pixel rounding.
"""

from __future__ import annotations

import threading
from collections import defaultdict
from collections.abc import Mapping

import numpy as np

from calibration.camera import CameraIntrinsics
from calibration.table import TableHomography
from maru_fleet.camera.poses import marker_poses
from maru_fleet.messages import CameraDetections, RobotStatus


class ProjectorPointCollector:
    """Bus callbacks that gather each robot's reported pixels and camera positions."""

    def __init__(
        self,
        table: TableHomography,
        intrinsics: CameraIntrinsics | None = None,
        marker_to_robot: Mapping[int, int] | None = None,
    ) -> None:
        self.table = table
        self.intrinsics = intrinsics
        self.marker_to_robot = marker_to_robot
        self._lock = threading.Lock()
        self._pixels: dict[int, list[tuple[float, float]]] = defaultdict(list)
        self._seen: dict[int, list[tuple[float, float]]] = defaultdict(list)

    def on_status(self, status: RobotStatus, _key: str = "") -> None:
        with self._lock:
            self._pixels[status.robot_id].append((status.x_px, status.y_px))

    def on_detections(self, detections: CameraDetections, _key: str = "") -> None:
        poses = marker_poses(detections.markers, self.table, self.intrinsics, self.marker_to_robot)
        with self._lock:
            for pose in poses:
                self._seen[pose.robot_id].append((pose.x, pose.y))

    def pairs(self, min_samples: int = 3) -> tuple[list[int], np.ndarray, np.ndarray]:
        """Robot ids with enough of both, their mean pixels (N, 2) and mean table positions (N, 2)."""
        with self._lock:
            ids = sorted(
                r for r in self._pixels
                if len(self._pixels[r]) >= min_samples and len(self._seen.get(r, ())) >= min_samples
            )
            px = np.array([np.mean(self._pixels[r], axis=0) for r in ids]).reshape(-1, 2)
            world = np.array([np.mean(self._seen[r], axis=0) for r in ids]).reshape(-1, 2)
        return ids, px, world

    def counts(self) -> dict[int, tuple[int, int]]:
        """Per robot: status reports and camera sightings so far (to say what is missing)."""
        with self._lock:
            robots = set(self._pixels) | set(self._seen)
            return {r: (len(self._pixels.get(r, ())), len(self._seen.get(r, ()))) for r in sorted(robots)}
