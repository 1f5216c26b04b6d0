"""Winding numbers of pairs of planar trajectories (the paper's definition).

w = (1 / 2 pi) * sum_k dtheta_k, where dtheta_k in (-pi, pi] is the signed angle from the
bearing at step k to the bearing at step k + 1. The signed angle is taken directly from
consecutive relative vectors (atan2 of cross and dot), which equals the wrapped bearing
difference without computing and unwrapping bearings.
"""

from __future__ import annotations

import numpy as np

TWO_PI = 2.0 * np.pi


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-pi, pi]."""
    wrapped = np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), TWO_PI)
    return wrapped


def signed_increments(rel: np.ndarray) -> np.ndarray:
    """Signed angles (-pi, pi] between consecutive relative vectors: (..., T, 2) -> (..., T-1)."""
    a = rel[..., :-1, :]
    b = rel[..., 1:, :]
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    dot = a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]
    inc = np.arctan2(cross, dot)
    return np.where(inc <= -np.pi, np.pi, inc)


def winding_number(rel: np.ndarray) -> np.ndarray:
    """Winding number of a relative trajectory p_j - p_i over time: (..., T, 2) -> (...)."""
    return signed_increments(rel).sum(axis=-1) / TWO_PI


def winding_number_of_pair(traj_i: np.ndarray, traj_j: np.ndarray) -> np.ndarray:
    """Winding number of the bearing of j seen from i; trajectories (..., T, 2)."""
    return winding_number(np.asarray(traj_j) - np.asarray(traj_i))


def winding_from_bearings(theta: np.ndarray) -> np.ndarray:
    """Winding number from a bearing sequence (..., T) in rad."""
    return wrap_angle(np.diff(theta, axis=-1)).sum(axis=-1) / TWO_PI
