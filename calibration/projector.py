"""Projector calibration: the affine map between projector pixels and world units.

Robots report where the projected gray-code pattern says they are, in projector pixels and
degrees; everything above the driver works in world units (1 unit = 100 px by default, origin at
the table centre, y up). The map is a 2x3 affine `world = A px + b`, so a rotated, flipped or
shifted projector is one fit away, and headings turn through the same linear part.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import model_validator

from calibration.files import CalibrationFile

DEFAULT_PX_PER_UNIT = 100.0


class ProjectorCalibration(CalibrationFile):
    """px -> world affine (row-major 2x3), saved as JSON with its schema version and date."""

    KIND: ClassVar[str] = "projector calibration"
    REDO: ClassVar[str] = "recalibrate the projector (`maru calibrate projector`)"

    affine: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (1.0 / DEFAULT_PX_PER_UNIT, 0.0, 0.0),
        (0.0, 1.0 / DEFAULT_PX_PER_UNIT, 0.0),
    )
    note: str = ""

    @model_validator(mode="after")
    def _invertible(self) -> ProjectorCalibration:
        if abs(np.linalg.det(self.linear)) < 1e-12:
            raise ValueError("projector affine is singular: the fit points were collinear")
        return self

    @classmethod
    def from_scale(
        cls, px_per_unit: float = DEFAULT_PX_PER_UNIT, origin_px: tuple[float, float] = (0.0, 0.0), y_up: bool = True
    ) -> ProjectorCalibration:
        """Axis-aligned calibration: the pixel at `origin_px` is the world origin."""
        sy = 1.0 if y_up else -1.0
        k = 1.0 / px_per_unit
        return cls(affine=((k, 0.0, -k * origin_px[0]), (0.0, sy * k, -sy * k * origin_px[1])))

    @classmethod
    def fit(cls, px: np.ndarray, world: np.ndarray) -> ProjectorCalibration:
        """Least-squares affine from three or more (pixel, world) point pairs."""
        px, world = np.asarray(px, dtype=np.float64).reshape(-1, 2), np.asarray(world, dtype=np.float64).reshape(-1, 2)
        if len(px) < 3 or len(px) != len(world):
            raise ValueError("a projector fit needs at least three matching (pixel, world) points")
        design = np.hstack([px, np.ones((len(px), 1))])
        solution, *_ = np.linalg.lstsq(design, world, rcond=None)
        rows = solution.T
        return cls(affine=(tuple(rows[0]), tuple(rows[1])))

    @property
    def linear(self) -> np.ndarray:
        return np.array(self.affine)[:, :2]

    @property
    def offset(self) -> np.ndarray:
        return np.array(self.affine)[:, 2]

    def px_to_world(self, px: np.ndarray) -> np.ndarray:
        """(..., 2) pixels -> (..., 2) world units."""
        return np.asarray(px, dtype=np.float64) @ self.linear.T + self.offset

    def world_to_px(self, world: np.ndarray) -> np.ndarray:
        """(..., 2) world units -> (..., 2) pixels, unrounded (the robot rounds)."""
        inverse = np.linalg.inv(self.linear)
        return (np.asarray(world, dtype=np.float64) - self.offset) @ inverse.T

    def heading_to_world(self, heading_deg: np.ndarray) -> np.ndarray:
        """Pixel-frame heading in degrees -> world heading in radians, in (-pi, pi]."""
        h = np.deg2rad(np.asarray(heading_deg, dtype=np.float64))
        direction = np.stack([np.cos(h), np.sin(h)], axis=-1) @ self.linear.T
        return np.arctan2(direction[..., 1], direction[..., 0])

    def heading_to_px(self, heading: np.ndarray) -> np.ndarray:
        """World heading in radians -> pixel-frame heading in degrees, in (-180, 180], unrounded."""
        h = np.asarray(heading, dtype=np.float64)
        direction = np.stack([np.cos(h), np.sin(h)], axis=-1) @ np.linalg.inv(self.linear).T
        return np.rad2deg(np.arctan2(direction[..., 1], direction[..., 0]))

    def residuals(self, px: np.ndarray, world: np.ndarray) -> np.ndarray:
        """Distance in world units between mapped pixels and where they truly are, per point."""
        mapped = self.px_to_world(np.asarray(px, dtype=np.float64).reshape(-1, 2))
        return np.linalg.norm(mapped - np.asarray(world, dtype=np.float64).reshape(-1, 2), axis=1)
