"""Prediction of the others over the MPC horizon, behind a small protocol.

The paper extrapolates each neighbour at constant velocity from its current observed velocity;
any other predictor that returns (B, M, H, 2) positions can be plugged into the Controller.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Protocol

import numpy as np

from maru_fleet.navigation.state import NeighbourBatch


class Predictor(Protocol):
    def predict(self, nb: NeighbourBatch, horizon: int, dt: float) -> np.ndarray:
        """Predicted neighbour positions (B, M, H, 2) at steps 1..H."""
        ...


class ConstantVelocityPredictor:
    """p_j(k) = p_j + k dt v_j.

    The (B, M, H, 2) result is a view of a step-major (B, H, M, 2) array, the layout the cost
    terms work in, so the Controller takes it without a copy.
    """

    def predict(self, nb: NeighbourBatch, horizon: int, dt: float) -> np.ndarray:
        out = _step_times(horizon, dt) * nb.vel[:, None]
        out += nb.pos[:, None]
        return out.transpose(0, 2, 1, 3)


@lru_cache(maxsize=8)
def _step_times(horizon: int, dt: float) -> np.ndarray:
    """(H, 1, 1) times k dt of steps 1..H (read-only: shared by every call)."""
    t = dt * np.arange(1, horizon + 1, dtype=float)[:, None, None]
    t.flags.writeable = False
    return t
