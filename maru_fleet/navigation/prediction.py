"""Prediction of the others over the MPC horizon, behind a small protocol.

The paper extrapolates each neighbour at constant velocity from its current observed velocity;
any other predictor that returns (B, M, H, 2) positions can be plugged into the Controller.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from maru_fleet.navigation.state import NeighbourBatch


class Predictor(Protocol):
    def predict(self, nb: NeighbourBatch, horizon: int, dt: float) -> np.ndarray:
        """Predicted neighbour positions (B, M, H, 2) at steps 1..H."""
        ...


class ConstantVelocityPredictor:
    """p_j(k) = p_j + k dt v_j."""

    def predict(self, nb: NeighbourBatch, horizon: int, dt: float) -> np.ndarray:
        t = dt * np.arange(1, horizon + 1, dtype=float)[:, None]  # (H, 1)
        out = t * nb.vel[:, :, None, :]
        out += nb.pos[:, :, None, :]
        return out
