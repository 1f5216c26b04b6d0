"""The fused float32 kernel behind ``costs.interactions``: obstacle density and windings.

All offsets of one chunk of egos come from one stacked matrix product into (2, H + 1, M, C)
float32 planes of along and side (in units folded with the Gaussian's constants); the density
and the windings are then elementwise passes over those planes. At one ego (an agent
process) every pass is a few microseconds of arithmetic and about as much call overhead, so
the kernel makes its arrays, and every view of them it uses, once per chunk shape and keeps
them (``scratch``): a call is then the numpy calls of the arithmetic and nothing else.
"""

from __future__ import annotations

import numpy as np

SIGMA_AHEAD = 0.5
SIGMA_BEHIND = 0.3
SIGMA_SIDE = 0.35
# Offsets are scaled by 1 / (sqrt(2) sigma_side) in the neighbour frame; the along-track part is
# then rescaled by sigma_side / sigma_along, chosen by its sign (see Offsets).
SIDE_SCALE = np.sqrt(0.5) / SIGMA_SIDE
_ALONG_RATIOS = np.array([SIGMA_SIDE / SIGMA_AHEAD, -SIGMA_SIDE / SIGMA_BEHIND], dtype=np.float32)[
    :, None, None, None
]  # ahead, behind: broadcast over (2, H, M, C)
# exp(-60) ~ 1e-26 counts as nothing next to any nearer neighbour, and clamping there keeps exp
# off its (tenfold slower) underflow path
MAX_GAUSS_EXPONENT = 60.0


def _points(z: np.ndarray) -> np.ndarray:
    """(...) complex as (..., 2) float (x, y): a view whenever the last axis is contiguous."""
    if z.ndim == 0 or z.strides[-1] != z.itemsize:
        z = np.ascontiguousarray(z)
    return z.view(np.float64).reshape(z.shape + (2,))


class Offsets:
    """The two factors of the offset product for k egos: rows (k, 2, S, M, 3) and ego (k, 1, S, 3, C).

    [along; side] of step s = rows[s] @ [x; y; 1]: the rows are each neighbour's scaled
    conj(frame) = (cos, sin) and i conj(frame) = (-sin, cos) with minus its rotated position as
    the constant column; S = H + 1 steps with ``now`` (step 0, the current positions) first.
    """

    def __init__(self, k: int, h: int, m: int, c: int, now: bool) -> None:
        first = int(now)
        steps = h + first
        self.ego = np.empty((k, 1, steps, 3, c), dtype=np.float32)
        self.ego[:, 0, :, 2] = 1.0
        self._ego_path = self.ego[:, 0, first:, :2]
        self._ego_now = self.ego[:, 0, 0, :2]
        self._frames = np.empty((k, m), dtype=np.complex128)
        self._frames_path = self._frames[:, None, :]
        basis = np.empty((k, 2, m), dtype=np.complex128)
        self._heading, self._side = basis[:, 0], basis[:, 1]
        self._basis_rows = _points(basis)[:, :, None]
        self.rows = np.empty((k, 2, steps, m, 3), dtype=np.float32)
        self._rows_axes = self.rows[..., :2]
        self._rows_constant = self.rows[..., 2]
        rotated = np.empty((k, steps, m), dtype=np.complex128)
        self._rotated_now, self._rotated_path = rotated[:, 0], rotated[:, first:]
        self._rotated_points = _points(rotated).transpose(0, 3, 1, 2)
        self.weights = np.empty((k, 1, m), dtype=np.float32)
        self._weights_row = self.weights[:, 0]

    def load(
        self,
        traj: np.ndarray,
        nb_traj: np.ndarray,
        frames: np.ndarray,
        weights: np.ndarray,
        start: tuple[np.ndarray, np.ndarray] | None,
    ) -> Offsets:
        """Fill both factors and the float32 neighbour weights (k, 1, M) from one batch."""
        self._ego_path[...] = _points(traj).transpose(0, 1, 3, 2)
        scaled = np.multiply(frames, SIDE_SCALE, out=self._frames)  # along + i side = offset * frame
        np.conjugate(scaled, out=self._heading)
        np.multiply(1j, self._heading, out=self._side)
        self._rows_axes[...] = self._basis_rows
        if start is not None:
            self._ego_now[...] = _points(start[0])[:, :, None]
            np.multiply(start[1], scaled, out=self._rotated_now)
        np.multiply(nb_traj, self._frames_path, out=self._rotated_path)
        np.negative(self._rotated_points, out=self._rows_constant)
        self._weights_row[...] = weights
        return self


class Chunk:
    """Work space for the elementwise passes over one chunk of k egos' planes."""

    def __init__(self, k: int, h: int, m: int, c: int, now: bool) -> None:
        first = int(now)
        steps = h + first
        self.planes = planes = np.empty((k, 2, steps, m, c), dtype=np.float32)
        work = np.empty((k, 2, h, m, c), dtype=np.float32)
        self._work, self._work0, self._work1 = work, work[:, 0], work[:, 1]
        # density: the planes from step 1 on
        self._path = planes[:, :, first:]
        self._along_path = planes[:, 0, first:]
        self._along_path_pair = self._along_path[:, None]
        self._cap = np.full((k, h, m, c), MAX_GAUSS_EXPONENT, dtype=np.float32)
        self._gauss_sum = np.empty((k, m, c), dtype=np.float32)
        if not now:
            return
        a, s = planes[:, 0], planes[:, 1]
        self._a, self._s = a, s
        self._before, self._after_swapped = planes[:, :, :-1], planes[:, ::-1, 1:]
        masks = np.empty((3, k, steps, m, c), dtype=bool)
        self._upper, self._on_axis, self._left = masks
        self._upper_from, self._agree = self._upper[:, :-1], self._left[:, :-1]
        self._leaves = self._upper_from.view(np.int8)
        self._enters = self._upper[:, 1:].view(np.int8)
        self._agree_int = self._agree.view(np.int8)
        self._turns = np.empty((k, h, m, c), dtype=np.int8)
        self._turn_sum = np.empty((k, m, c), dtype=np.int8 if h < 128 else np.int16)  # |n| <= H
        self._s_end, self._a_end = s[:, -1], a[:, -1]
        self._s_now, self._a_now = s[:, 0, :, :1], a[:, 0, :, :1]
        self._theta = np.empty((k, m, c), dtype=np.float32)
        self._theta_now = np.empty((k, m, 1), dtype=np.float32)

    def windings(self, out: np.ndarray) -> np.ndarray:
        """Winding numbers x 2 pi (k, M, C) of the offsets a + i s into ``out``; step 0 is now.

        The sum of the signed increments delta_k in (-pi, pi] (an exact reversal counts as +pi)
        equals theta_H - theta_0 + 2 pi n, theta = atan2 in (-pi, pi] and n the net number of
        times the increments cross the cut at pi: from theta in (0, pi] ("upper") to (-pi, 0]
        counter-clockwise (cross >= 0) counts +1, from (-pi, 0] to (0, pi] clockwise (cross < 0)
        counts -1. Two arctangents per neighbour and candidate instead of H (step 0 is the same
        for every candidate); the cut test needs only signs, and the sign of the cross product
        a_k s_k+1 - s_k a_k+1 only a comparison of its two products, made in one call from the
        planes and their swapped, shifted selves. Call before ``density``, which overwrites
        the along plane.
        """
        np.multiply(self._before, self._after_swapped, out=self._work)  # a_k s_k+1, s_k a_k+1
        np.greater(self._s, 0.0, out=self._upper)
        np.equal(self._s, 0.0, out=self._on_axis)
        if np.count_nonzero(self._on_axis):
            # an offset on the x axis: theta = pi on its negative side counts as upper, and
            # -0.0 -> +0.0 so that atan2 agrees (no comparison above sees the sign of a zero)
            self.planes += np.float32(0.0)
            np.less(self._a, 0.0, out=self._left)
            self._on_axis &= self._left
            self._upper |= self._on_axis
        np.greater_equal(self._work0, self._work1, out=self._agree)  # cross >= 0
        np.equal(self._agree, self._upper_from, out=self._agree)  # the sense matches the side left
        np.subtract(self._leaves, self._enters, out=self._turns)
        self._turns *= self._agree_int
        theta = np.arctan2(self._s_end, self._a_end, out=self._theta)
        theta -= np.arctan2(self._s_now, self._a_now, out=self._theta_now)
        np.add.reduce(self._turns, axis=1, dtype=self._turn_sum.dtype, out=self._turn_sum)
        np.multiply(2.0 * np.pi, self._turn_sum, out=out)
        return np.add(theta, out, out=out)

    def density(self, weights: np.ndarray) -> np.ndarray:
        """sum over steps 1..H and neighbours (weights (k, 1, M)) of the Gaussians, (k, 1, C).

        exp(-min(max(a r_ahead, a r_behind)^2 + s^2, 60)): pairs of like operations run as one
        call over both planes; the along plane is overwritten.
        """
        np.multiply(self._along_path_pair, _ALONG_RATIOS, out=self._work)
        np.maximum(self._work0, self._work1, out=self._along_path)
        np.square(self._path, out=self._work)
        gauss = np.add(self._work0, self._work1, out=self._work0)
        np.minimum(gauss, self._cap, out=gauss)
        np.negative(gauss, out=gauss)
        np.exp(gauss, out=gauss)
        return np.matmul(weights, np.add.reduce(gauss, axis=1, out=self._gauss_sum))
