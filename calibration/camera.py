"""Camera intrinsics: the pinhole matrix and lens distortion, fitted from chessboard views.

A table-top camera with a wide lens bends straight lines by several pixels towards the image
corners, which a homography cannot absorb; the camera tracker therefore undistorts marker
corners with these intrinsics before mapping them to the table.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import ClassVar

import cv2
import numpy as np
from pydantic import Field, field_validator

from calibration.files import CalibrationFile

# undistortPoints runs a fixed 5 iterations by default, which leaves pixels of error in the
# corners of a wide lens; iterate to convergence instead.
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-9)

Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]


class CameraIntrinsics(CalibrationFile):
    """Camera matrix and OpenCV distortion coefficients (k1, k2, p1, p2, k3) for one image size."""

    KIND: ClassVar[str] = "camera calibration"
    REDO: ClassVar[str] = "recalibrate the camera (`maru calibrate camera`)"
    STALE_AFTER_DAYS: ClassVar[float] = 365.0

    image_size: tuple[int, int] = Field(description="width, height in pixels")
    matrix: Matrix3
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    rms_px: float | None = Field(default=None, description="reprojection error of the fit")
    views: int = Field(default=0, ge=0, description="calibration views the fit used")
    note: str = ""

    @field_validator("distortion")
    @classmethod
    def _opencv_length(cls, value: tuple[float, ...]) -> tuple[float, ...]:
        if len(value) not in (4, 5, 8, 12, 14):
            raise ValueError(f"OpenCV takes 4, 5, 8, 12 or 14 distortion coefficients, not {len(value)}")
        return value

    @classmethod
    def pinhole(cls, width: int, height: int, focal_px: float, distortion: Iterable[float] = ()) -> CameraIntrinsics:
        """Square pixels, principal point at the image centre."""
        coeffs = tuple(float(c) for c in distortion) or (0.0,) * 5
        matrix = ((focal_px, 0.0, (width - 1) / 2.0), (0.0, focal_px, (height - 1) / 2.0), (0.0, 0.0, 1.0))
        return cls(image_size=(width, height), matrix=matrix, distortion=coeffs)

    @property
    def camera_matrix(self) -> np.ndarray:
        return np.array(self.matrix, dtype=np.float64)

    @property
    def dist_coeffs(self) -> np.ndarray:
        return np.array(self.distortion, dtype=np.float64)

    def undistort(self, px: np.ndarray) -> np.ndarray:
        """(..., 2) observed pixels -> where an ideal pinhole camera with the same matrix sees them."""
        px = np.asarray(px, dtype=np.float64)
        if px.size == 0 or not np.any(self.dist_coeffs):
            return px.copy()
        flat = px.reshape(-1, 1, 2)
        ideal = cv2.undistortPoints(
            flat, self.camera_matrix, self.dist_coeffs, P=self.camera_matrix, criteria=UNDISTORT_CRITERIA
        )
        return ideal.reshape(px.shape)


@dataclass(frozen=True)
class CameraFit:
    """A camera calibration and how well each view agreed with it."""

    intrinsics: CameraIntrinsics
    view_rms_px: list[float]
    skipped: list[int]  # indices of images in which the board was not found


def chessboard_points(inner: tuple[int, int], square: float) -> np.ndarray:
    """(cols*rows, 3) board coordinates of the inner corners, row by row, z = 0."""
    cols, rows = inner
    grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float64) * square
    return np.column_stack([grid, np.zeros(len(grid))])


def find_chessboard(image: np.ndarray, inner: tuple[int, int]) -> np.ndarray | None:
    """Subpixel inner corners (cols*rows, 2) of a chessboard, or None when it is not fully seen.

    The classic detector with `cornerSubPix` is about ten times faster than the sector-based one,
    which is kept for the views the classic one cannot read (strong blur, uneven light).
    """
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    found, corners = cv2.findChessboardCorners(gray, inner, flags=flags)
    if found:
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 40, 1e-3)
        corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)
    else:
        found, corners = cv2.findChessboardCornersSB(gray, inner, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
    return corners.reshape(-1, 2).astype(np.float64) if found else None


def calibrate_chessboard(
    images: Iterable[np.ndarray],
    inner: tuple[int, int] = (9, 6),
    square: float = 1.0,
    note: str = "",
    fit_k3: bool = False,
) -> CameraFit:
    """Fit intrinsics from views of a flat chessboard with `inner` (cols, rows) inner corners.

    Needs at least three views in which the whole board is seen, tilted differently; the
    reprojection error (RMS over all corners, and per view) tells whether the fit is usable.
    k3 stays 0 unless `fit_k3`: for an ordinary lens it mostly fits noise and then bends the
    image corners, where few views reach, by pixels.
    """
    board = chessboard_points(inner, square).astype(np.float32)
    object_points, image_points, skipped = [], [], []
    size: tuple[int, int] | None = None
    for index, image in enumerate(images):
        height, width = image.shape[:2]
        if size is None:
            size = (width, height)
        elif size != (width, height):
            raise ValueError(f"calibration image {index} is {width}x{height}, the others {size[0]}x{size[1]}")
        corners = find_chessboard(image, inner)
        if corners is None:
            skipped.append(index)
            continue
        object_points.append(board)
        image_points.append(corners.astype(np.float32).reshape(-1, 1, 2))
    if size is None or len(image_points) < 3:
        raise ValueError(
            f"the chessboard ({inner[0]}x{inner[1]} inner corners) was found in {len(image_points)} "
            "image(s); capture at least three (ideally 10+) views of the whole board, tilted differently"
        )
    flags = 0 if fit_k3 else cv2.CALIB_FIX_K3
    rms, matrix, dist, rvecs, tvecs = cv2.calibrateCamera(object_points, image_points, size, None, None, flags=flags)
    view_rms = []
    for obj, img, rvec, tvec in zip(object_points, image_points, rvecs, tvecs):
        projected, _ = cv2.projectPoints(obj, rvec, tvec, matrix, dist)
        view_rms.append(float(np.sqrt(np.mean(np.sum((projected - img) ** 2, axis=-1)))))
    intrinsics = CameraIntrinsics(
        image_size=size,
        matrix=tuple(tuple(float(v) for v in row) for row in matrix),
        distortion=tuple(float(v) for v in np.ravel(dist)),
        rms_px=float(rms),
        views=len(image_points),
        note=note,
    )
    return CameraFit(intrinsics=intrinsics, view_rms_px=view_rms, skipped=skipped)
