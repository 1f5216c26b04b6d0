"""The cameras the pose server listens to: each one's calibration, from the lab configuration."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass

from calibration.camera import CameraIntrinsics
from calibration.table import TableHomography
from maru_fleet.camera.poses import MarkerPose, detections_to_poses
from maru_fleet.config import LabConfig
from maru_fleet.messages import CameraDetections

log = logging.getLogger(__name__)

SIDE_TOLERANCE = 0.25  # a marker whose measured side is off by more than this fraction is not trusted


@dataclass(frozen=True)
class CameraView:
    """One camera as the pose server maps it: name, lens, table homography, marker ids, marker size."""

    name: str
    table: TableHomography
    intrinsics: CameraIntrinsics | None = None
    marker_to_robot: Mapping[int, int] | None = None
    marker_size: float | None = None  # expected marker side, world units; None: no check

    def poses(self, detections: CameraDetections) -> tuple[list[MarkerPose], list[MarkerPose]]:
        """(trusted, rejected) poses of one frame: a marker of the wrong size means a bad calibration."""
        poses = detections_to_poses(detections, self.table, self.intrinsics, self.marker_to_robot)
        if self.marker_size is None:
            return poses, []
        ok = [p for p in poses if abs(p.side - self.marker_size) <= SIDE_TOLERANCE * self.marker_size]
        return ok, [p for p in poses if p not in ok]


def camera_views(lab: LabConfig) -> list[CameraView]:
    """The configured cameras with their calibration loaded; a sim camera without files is skipped.

    Raises ValueError (naming the file) when a calibration cannot be loaded.
    """
    views = []
    for camera in lab.cameras:
        if camera.table is None:
            log.warning(
                "camera %s has no table calibration: the pose server ignores it "
                "(maru up writes the simulated camera's true calibration for you)", camera.name,
            )
            continue
        intrinsics = CameraIntrinsics.load(camera.intrinsics) if camera.intrinsics else None
        views.append(CameraView(
            camera.name, TableHomography.load(camera.table), intrinsics, lab.marker_map, camera.marker_size,
        ))
    return views
