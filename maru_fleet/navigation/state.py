"""What one decision step sees: the egos' own state and the observable state of the others.

Everything is batched over B egos so that one agent process (B = 1), batch evaluation and
training (B = E * N) share the same code path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def as_complex(points: np.ndarray) -> np.ndarray:
    """(..., 2) float points as (...) complex x + iy, a zero-copy view when contiguous."""
    return np.ascontiguousarray(points, dtype=np.float64).view(np.complex128)[..., 0]


def as_points(z: np.ndarray) -> np.ndarray:
    """(...) complex as (..., 2) float (x, y), a zero-copy view when contiguous."""
    return np.ascontiguousarray(z).view(np.float64).reshape(z.shape + (2,))


@dataclass(frozen=True)
class EgoBatch:
    """What each ego knows of itself (its goal and heading are hidden from the others)."""

    pos: np.ndarray  # (B, 2)
    vel: np.ndarray  # (B, 2) world-frame velocity (observed)
    heading: np.ndarray  # (B,) rad
    radius: np.ndarray  # (B,) planning radius
    goal: np.ndarray  # (B, 2)

    @property
    def size(self) -> int:
        return int(self.pos.shape[0])

    def take(self, rows: np.ndarray) -> EgoBatch:
        """The egos selected by an index or boolean mask, in that order."""
        return EgoBatch(
            self.pos[rows], self.vel[rows], self.heading[rows], self.radius[rows], self.goal[rows]
        )


@dataclass(frozen=True)
class NeighbourBatch:
    """Observable states of the others (position, velocity, radius) and nothing more."""

    pos: np.ndarray  # (B, M, 2)
    vel: np.ndarray  # (B, M, 2)
    radius: np.ndarray  # (B, M)
    valid: np.ndarray  # (B, M) bool
    ids: np.ndarray  # (B, M) int, robot ids / agent indices, -1 for padding

    @property
    def max_neighbours(self) -> int:
        return int(self.pos.shape[1])

    def take(self, rows: np.ndarray) -> NeighbourBatch:
        """The rows selected by an index or boolean mask, in that order."""
        return NeighbourBatch(
            self.pos[rows], self.vel[rows], self.radius[rows], self.valid[rows], self.ids[rows]
        )

    @staticmethod
    def empty(batch_size: int, max_neighbours: int) -> NeighbourBatch:
        """All-padding neighbours, for an ego that sees nobody yet."""
        b, m = batch_size, max_neighbours
        return NeighbourBatch(
            np.zeros((b, m, 2)),
            np.zeros((b, m, 2)),
            np.zeros((b, m)),
            np.zeros((b, m), dtype=bool),
            np.full((b, m), -1, dtype=np.int64),
        )


def world_to_batches(
    pos: np.ndarray,
    vel: np.ndarray,
    heading: np.ndarray,
    radius: np.ndarray,
    goal: np.ndarray,
    active: np.ndarray | None = None,
) -> tuple[EgoBatch, NeighbourBatch]:
    """Split E worlds of N agents into B = E*N egos, each seeing the other N-1 (M = N-1).

    Inputs are (E, N, ...) arrays; row ``e * N + i`` of the result is agent i of world e and its
    neighbours are the other agents in index order, ``ids`` holding their agent index. ``active``
    (E, N) bool marks agents that exist (e.g. not removed); inactive ones are padding.
    """
    e, n = pos.shape[:2]
    slots = np.arange(n - 1)[None, :]
    others = slots + (slots >= np.arange(n)[:, None])  # (N, N-1): every index but i
    ego = EgoBatch(
        pos.reshape(e * n, 2).astype(float),
        vel.reshape(e * n, 2).astype(float),
        heading.reshape(e * n).astype(float),
        radius.reshape(e * n).astype(float),
        goal.reshape(e * n, 2).astype(float),
    )
    valid = np.ones((e, n, n - 1), dtype=bool)
    if active is not None:
        valid = active[:, others] & active[:, :, None]
    ids = np.where(valid, others[None], -1)
    nb = NeighbourBatch(
        pos[:, others].reshape(e * n, n - 1, 2).astype(float),
        vel[:, others].reshape(e * n, n - 1, 2).astype(float),
        radius[:, others].reshape(e * n, n - 1).astype(float),
        valid.reshape(e * n, n - 1),
        ids.reshape(e * n, n - 1),
    )
    return ego, nb
