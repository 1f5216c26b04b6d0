"""Camera-to-table homography: undistorted camera pixels -> world units on the marker plane.

The markers ride on the robots' tops, a few centimetres above the table; a homography maps one
plane exactly, so it is fitted from markers at that same height placed at known table positions
(robots parked on marked spots), and then maps every robot's marker without parallax error.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field, model_validator

from calibration.files import CalibrationFile

Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]


def _normaliser(points: np.ndarray) -> np.ndarray:
    """Similarity moving points to zero mean and mean distance sqrt(2) (conditions the DLT)."""
    centre = points.mean(axis=0)
    spread = np.mean(np.linalg.norm(points - centre, axis=1)) or 1.0
    s = np.sqrt(2.0) / spread
    return np.array([[s, 0.0, -s * centre[0]], [0.0, s, -s * centre[1]], [0.0, 0.0, 1.0]])


def fit_homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Least-squares (normalised DLT) 3x3 homography with dst ~ H src, from four or more pairs."""
    src = np.asarray(src, dtype=np.float64).reshape(-1, 2)
    dst = np.asarray(dst, dtype=np.float64).reshape(-1, 2)
    if len(src) < 4 or len(src) != len(dst):
        raise ValueError("a table homography needs at least four matching (pixel, table) points")
    ts, td = _normaliser(src), _normaliser(dst)
    a = apply_homography(ts, src)
    b = apply_homography(td, dst)
    zeros, ones = np.zeros(len(a)), np.ones(len(a))
    rows_x = np.column_stack([-a[:, 0], -a[:, 1], -ones, zeros, zeros, zeros, b[:, 0] * a[:, 0], b[:, 0] * a[:, 1], b[:, 0]])
    rows_y = np.column_stack([zeros, zeros, zeros, -a[:, 0], -a[:, 1], -ones, b[:, 1] * a[:, 0], b[:, 1] * a[:, 1], b[:, 1]])
    _, singular, vt = np.linalg.svd(np.vstack([rows_x, rows_y]))
    if singular[-2] < 1e-9 * singular[0]:
        raise ValueError("the table points are degenerate (three or more in a line): spread them over the table")
    h = np.linalg.inv(td) @ vt[-1].reshape(3, 3) @ ts
    return h / h[2, 2]


def apply_homography(h: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(..., 2) points through a 3x3 homography."""
    points = np.asarray(points, dtype=np.float64)
    mapped = points @ h[:, :2].T + h[:, 2]
    return mapped[..., :2] / mapped[..., 2:3]


def square_centres(corners: np.ndarray) -> np.ndarray:
    """(M, 4, 2) image corners of squares -> (M, 2) images of their centres (diagonal intersections).

    Under perspective the mean of the corners is not the image of the centre; the crossing of
    the diagonals is.
    """
    c = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)
    p, r = c[:, 0], c[:, 2] - c[:, 0]
    q, s = c[:, 1], c[:, 3] - c[:, 1]
    cross = r[:, 0] * s[:, 1] - r[:, 1] * s[:, 0]
    t = ((q - p)[:, 0] * s[:, 1] - (q - p)[:, 1] * s[:, 0]) / np.where(np.abs(cross) < 1e-12, 1.0, cross)
    return p + t[:, None] * r


class TableHomography(CalibrationFile):
    """Homography from undistorted camera pixels to world units on the plane of the markers."""

    KIND: ClassVar[str] = "table calibration"
    REDO: ClassVar[str] = "recalibrate the table (`maru calibrate table`)"
    STALE_AFTER_DAYS: ClassVar[float] = 30.0  # cameras get nudged; a month-old fit is suspect

    homography: Matrix3
    rms: float | None = Field(default=None, description="fit residual, world units (RMS)")
    points: int = Field(default=0, ge=0, description="point pairs the fit used")
    note: str = ""

    @model_validator(mode="after")
    def _invertible(self) -> TableHomography:
        if abs(np.linalg.det(self.matrix)) < 1e-15:
            raise ValueError("table homography is singular")
        return self

    @classmethod
    def fit(cls, px: np.ndarray, table: np.ndarray, note: str = "") -> TableHomography:
        """Fit from undistorted pixel positions and their known table positions (world units)."""
        h = fit_homography(px, table)
        matrix = tuple(tuple(float(v) for v in row) for row in h)
        fitted = cls(homography=matrix, points=len(np.reshape(px, (-1, 2))), note=note)
        return fitted.model_copy(update={"rms": float(np.sqrt(np.mean(fitted.residuals(px, table) ** 2)))})

    @classmethod
    def from_markers(
        cls, ids: np.ndarray, corners: np.ndarray, known: dict[int, tuple[float, float]], note: str = ""
    ) -> tuple[TableHomography, np.ndarray, np.ndarray]:
        """Fit from undistorted marker corners (M, 4, 2) and the known table positions of their centres.

        Returns the fit, the marker ids it used and their residuals (world units); a marker
        seen in several frames should be passed once per frame: its centres are averaged.
        """
        ids = np.asarray(ids).ravel()
        centres = square_centres(corners)
        used = np.array(sorted(set(ids.tolist()) & set(known)), dtype=np.int64)
        if len(used) < 4:
            missing = sorted(set(known) - set(ids.tolist()))
            raise ValueError(
                f"the table fit needs at least four known markers in view; saw {len(used)} "
                f"(known but not seen: {missing})"
            )
        px = np.array([centres[ids == i].mean(axis=0) for i in used])
        table = np.array([known[int(i)] for i in used], dtype=np.float64)
        fitted = cls.fit(px, table, note=note)
        return fitted, used, fitted.residuals(px, table)

    @property
    def matrix(self) -> np.ndarray:
        return np.array(self.homography, dtype=np.float64)

    def px_to_table(self, px: np.ndarray) -> np.ndarray:
        """(..., 2) undistorted pixels -> (..., 2) world units."""
        return apply_homography(self.matrix, px)

    def table_to_px(self, table: np.ndarray) -> np.ndarray:
        """(..., 2) world units -> (..., 2) undistorted pixels."""
        return apply_homography(np.linalg.inv(self.matrix), table)

    def residuals(self, px: np.ndarray, table: np.ndarray) -> np.ndarray:
        """Distance in world units between mapped pixels and their known positions, per point."""
        mapped = self.px_to_table(np.asarray(px, dtype=np.float64).reshape(-1, 2))
        return np.linalg.norm(mapped - np.asarray(table, dtype=np.float64).reshape(-1, 2), axis=1)
