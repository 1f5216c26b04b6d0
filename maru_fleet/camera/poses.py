"""Camera detections -> robot poses on the table (the pure half of the camera fallback).

Corners arrive as the camera saw them (distorted pixels). They are undistorted with the camera's
intrinsics and mapped through the table homography onto the plane of the markers, where each
marker is a true square: its centre is the mean of its corners and its +x edge (TL -> TR, with
BL -> BR) points where the robot faces.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from calibration.camera import CameraIntrinsics
from calibration.table import TableHomography
from maru_fleet.messages import CameraDetections, Marker

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MarkerPose:
    """Where one robot's marker is on the table: world units and radians (CCW from +x)."""

    marker_id: int
    robot_id: int
    x: float
    y: float
    heading: float
    side: float  # measured marker side, world units: a sanity check on the calibration


def corners_to_table(
    corners: np.ndarray, table: TableHomography, intrinsics: CameraIntrinsics | None = None
) -> np.ndarray:
    """(M, 4, 2) distorted pixel corners -> (M, 4, 2) table positions of the corners."""
    corners = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)
    ideal = intrinsics.undistort(corners) if intrinsics is not None else corners
    return table.px_to_table(ideal)


def table_poses(table_corners: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres (M, 2), headings (M,) and mean side lengths (M,) of squares given by their corners."""
    c = np.asarray(table_corners, dtype=np.float64).reshape(-1, 4, 2)
    centres = c.mean(axis=1)
    forward = (c[:, 1] - c[:, 0]) + (c[:, 2] - c[:, 3])
    headings = np.arctan2(forward[:, 1], forward[:, 0])
    sides = np.linalg.norm(c - np.roll(c, -1, axis=1), axis=2).mean(axis=1)
    return centres, headings, sides


def marker_poses(
    markers: list[Marker],
    table: TableHomography,
    intrinsics: CameraIntrinsics | None = None,
    marker_to_robot: Mapping[int, int] | None = None,
) -> list[MarkerPose]:
    """Table poses of the markers that belong to robots (`marker_to_robot`; None: id = robot id).

    Markers of no robot are skipped; a robot seen twice (a reflection, a stray print) gets two
    poses, and the caller decides which to trust.
    """
    known = [m for m in markers if marker_to_robot is None or m.marker_id in marker_to_robot]
    if len(known) < len(markers):
        log.debug("ignoring markers of no robot: %s", sorted({m.marker_id for m in markers} - {m.marker_id for m in known}))
    if not known:
        return []
    corners = np.array([m.corners for m in known], dtype=np.float64)
    centres, headings, sides = table_poses(corners_to_table(corners, table, intrinsics))
    return [
        MarkerPose(
            marker_id=m.marker_id,
            robot_id=m.marker_id if marker_to_robot is None else marker_to_robot[m.marker_id],
            x=float(centre[0]),
            y=float(centre[1]),
            heading=float(heading),
            side=float(side),
        )
        for m, centre, heading, side in zip(known, centres, headings, sides)
    ]


def detections_to_poses(
    detections: CameraDetections,
    table: TableHomography,
    intrinsics: CameraIntrinsics | None = None,
    marker_to_robot: Mapping[int, int] | None = None,
) -> list[MarkerPose]:
    """`marker_poses` of one bus message (the pose server's entry point; `detections.t` is the time)."""
    return marker_poses(detections.markers, table, intrinsics, marker_to_robot)
