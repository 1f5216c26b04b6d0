"""The camera fallback's eyes: ArUco detection, detections -> table poses, the tracker process."""

from maru_fleet.camera.detector import DEFAULT_DICTIONARY, MarkerDetector, detect_corners, detect_markers, make_detector
from maru_fleet.camera.poses import MarkerPose, corners_to_table, detections_to_poses, marker_poses, table_poses
from maru_fleet.camera.regions import RegionTracker

__all__ = [
    "DEFAULT_DICTIONARY",
    "MarkerDetector",
    "MarkerPose",
    "RegionTracker",
    "corners_to_table",
    "detect_corners",
    "detect_markers",
    "detections_to_poses",
    "make_detector",
    "marker_poses",
    "table_poses",
]
