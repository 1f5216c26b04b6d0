"""The MPC cost terms, each a pure function of rolled-out trajectories.

Positions are complex numbers x + iy. Shapes: ``traj`` (B, H, C) ego positions at steps 1..H
per candidate; ``nb_traj`` (B, H, M) predicted neighbour positions; ``valid`` (B, M) bool.
Time-major layouts keep candidates innermost, so reductions over steps add whole rows. Every term returns (B, C). Terms averaged
over neighbours divide by the number of valid ones, so padding never changes a decision.
Normalisations and weights are applied by the Controller, not here.

The (B, C, H, M) interaction terms dominate the run time: they are computed in single
precision, in chunks of egos small enough to stay in cache, with the Gaussian's constants
folded into the neighbour frames (see ``interactions``).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from maru_fleet.navigation import interaction_kernel as kernel
from maru_fleet.navigation.interaction_kernel import SIGMA_SIDE
from maru_fleet.navigation.scratch import SMALL_BATCH, cached

GOAL_SCALE = 4.0  # the published code's factor on the summed goal distance
WALL_DIVISOR = 4.0  # see boundary_density
_MAX_WALL_EXPONENT = 50.0  # keeps the wall term finite far outside the table
CHUNK_ELEMENTS = 1 << 16  # (egos x C x (H + 1) x M) per chunk: ~0.5 MB of complex64, cache-sized


def shift_to_best(cost: np.ndarray, weight: float = 1.0) -> np.ndarray:
    """``weight`` x the cost shifted so that each ego's best candidate scores 0 (argmin-neutral).

    In place: ``cost`` (B, C) is overwritten and returned, one allocation fewer per term.
    """
    cost -= np.minimum.reduce(cost, axis=-1, keepdims=True)
    cost *= weight
    return cost


def neighbour_weights(valid: np.ndarray) -> np.ndarray:
    """(B, M) weights 1 / n_valid for valid neighbours, 0 for padding."""
    return valid / np.maximum(np.add.reduce(valid, axis=-1, dtype=np.intp, keepdims=True), 1)


def neighbour_frames(nb_vel: np.ndarray) -> np.ndarray:
    """(B, M) complex conj(unit velocity): multiplying an offset by it turns it into the frame
    of the neighbour (real part ahead, imaginary part to its left). A neighbour standing still
    faces +x, as atan2(0, 0) = 0 makes the published code do.
    """
    speed = np.abs(nb_vel)
    moving = speed > 0.0
    frames = np.conjugate(nb_vel)
    np.divide(frames, speed, out=frames, where=moving)
    frames[~moving] = 1.0
    return frames


def goal_cost(traj: np.ndarray, goal: np.ndarray, start: np.ndarray, freeze: bool = True) -> np.ndarray:
    """4 * sum_k |p_k - g|, with ``freeze`` frozen at its minimum after the closest approach.

    As the published holonomic code: a rollout whose distance (from the current one, at
    ``start``) only grows is summed as is; otherwise every distance after the closest approach
    counts as the closest one, so a candidate that passes the goal is not blamed for the
    overshoot of its rollout. (A distance that only shrinks is unaffected either way.) The
    published differential-drive code sums the distances as they are (``freeze=False``).
    """
    b, h, c = traj.shape
    work = cached(_GoalWork, b, h, c) if b <= SMALL_BATCH else _GoalWork(b, h, c)
    np.subtract(traj, goal[:, None, None], out=work.offsets)
    rollout = np.abs(work.offsets, out=work.rollout)
    if not freeze:
        return GOAL_SCALE * np.add.reduce(rollout, axis=1)
    work.now[...] = np.abs(start - goal)[:, None]
    # frozen unless the distance only grows, i.e. unless it never fails to grow
    frozen = np.logical_or.reduce(np.less_equal(rollout, work.before, out=work.not_rising), axis=1)
    closest = np.minimum.reduce(rollout, axis=1)
    # step k comes after the (first) closest approach iff that approach is at an earlier step
    after = np.greater(work.later_steps, rollout.argmin(axis=1)[:, None], out=work.after)
    excess = np.subtract(work.later, closest[:, None], out=work.excess)
    excess *= after
    # both sums in one reduction: the excess plane starts with a zero row, 0 + e = e
    total, excess_sum = np.add.reduce(work.summed, axis=2)
    np.subtract(total, excess_sum, out=total, where=frozen)
    total *= GOAL_SCALE
    return total


class _GoalWork:
    """Scratch of ``goal_cost``: distances (B, H + 1, C) with the current one in row 0, and the
    excess over the closest approach (B, H, C) after a zero row, side by side."""

    def __init__(self, b: int, h: int, c: int) -> None:
        self.offsets = np.empty((b, h, c), dtype=np.complex128)
        planes = np.zeros((2, b, h + 1, c))
        dist = planes[0]
        self.now, self.before, self.rollout = dist[:, 0], dist[:, :-1], dist[:, 1:]
        self.later = self.rollout[:, 1:]
        self.excess = planes[1, :, 2:]
        self.summed = planes[:, :, 1:]  # (2, B, H, C): distances; zero, then the excess
        self.later_steps = np.arange(1, h)[:, None]
        self.not_rising = np.empty((b, h, c), dtype=bool)
        self.after = np.empty((b, h - 1, c), dtype=bool)


def interactions(
    traj: np.ndarray,
    nb_traj: np.ndarray,
    frames: np.ndarray,
    weights: np.ndarray,
    start: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """The obstacle density (B, C) and, given ``start``, the predicted windings (B, C, M).

    density = sum_k sum_j weights_j A_d(p_k - p_j,k), the asymmetric Gaussian
    exp(-(along^2 / 2 sigma_along^2 + side^2 / 2 sigma_side^2)), sigma_along by the sign of
    along. Offsets are rotated into each neighbour's frame with the side constant
    1 / (sqrt(2) sigma_side) folded into the rotation; the along constant is then
    max(a r_ahead, -a r_behind)^2, which picks the branch by the sign without a select.

    windings: for ``start`` = (ego position (B,), neighbour positions (B, M)), the winding
    number of each neighbour around the ego from now to the horizon end (see
    ``interaction_kernel.Chunk.windings``). Rotating and scaling all offsets by the same
    neighbour frame leaves it unchanged, so the rotated offsets serve both terms.

    Layout: the offsets of a chunk of egos come from one stacked matrix product per step into
    contiguous (H, M, C) float32 planes of along and side, so the elementwise work runs over long
    contiguous rows, and the weighted sum over steps and neighbours is one more product.
    """
    b, h, c = traj.shape
    m = nb_traj.shape[-1]
    if b == 0 or m == 0:
        return np.zeros((b, c)), None if start is None else np.zeros((b, c, m))
    now = start is not None
    chunk = max(1, CHUNK_ELEMENTS // (c * (h + now) * m))
    windings = np.empty((b, m, c)) if now else None
    if b <= chunk:  # one ego (an agent) or a small batch: one chunk, every array cached
        offsets = cached(kernel.Offsets, b, h, m, c, now).load(traj, nb_traj, frames, weights, start)
        work = cached(kernel.Chunk, b, h, m, c, now)
        np.matmul(offsets.rows, offsets.ego, out=work.planes)
        if windings is not None:
            work.windings(windings)
        density = work.density(offsets.weights)[:, 0].astype(np.float64)
    else:
        offsets = kernel.Offsets(b, h, m, c, now).load(traj, nb_traj, frames, weights, start)
        density = np.empty((b, c))
        for lo in range(0, b, chunk):
            hi = min(b, lo + chunk)
            work = cached(kernel.Chunk, hi - lo, h, m, c, now)
            np.matmul(offsets.rows[lo:hi], offsets.ego[lo:hi], out=work.planes)
            if windings is not None:
                work.windings(windings[lo:hi])
            density[lo:hi] = work.density(offsets.weights[lo:hi])[:, 0]
    if windings is None:
        return density, None
    windings /= 2.0 * np.pi
    return density, windings.transpose(0, 2, 1)


def boundary_density(
    traj: np.ndarray, table: tuple[float, float, float, float], sigma: float = SIGMA_SIDE
) -> np.ndarray:
    """sum_k sum_walls exp(-2 m |m| / sigma^2) / 4, m = the centre's margin to a wall.

    Negligible inside the table, exploding once outside (m < 0). The published code divides
    each step's term by 4 (its prediction feature count, where a horizon length was meant);
    kept so the published weights mean the same.

    Computed as (|o| o) / (sigma^2 / 2) with o = -m, which rounds exactly as the formula does
    (negation and halving are exact): o comes from two complex subtractions, the lower-left
    corner minus the positions and the positions minus the upper-right one, and the terms are
    laid out per wall in table order (xmin, xmax, ymin, ymax), the order the sum runs in.
    """
    b, h, c = traj.shape
    work = cached(_WallWork, b, h, c) if b <= SMALL_BATCH else _WallWork(b, h, c)
    low, high = _corners(table)
    np.subtract(low, traj, out=work.corners[0])
    np.subtract(traj, high, out=work.corners[1])
    exponent = np.abs(work.offsets, out=work.exponent)
    exponent *= work.offsets
    exponent /= sigma**2 / 2.0
    np.minimum(exponent, work.cap, out=exponent)
    np.exp(work.exponent_by_wall, out=work.terms_by_wall)
    return work.terms.sum(axis=(0, 2)) / WALL_DIVISOR


class _WallWork:
    """Scratch of ``boundary_density``: per wall offsets as x, y pairs, terms (4, B, H, C)."""

    def __init__(self, b: int, h: int, c: int) -> None:
        self.corners = np.empty((2, b, h, c), dtype=np.complex128)  # -m: lower walls, upper walls
        self.offsets = self.corners.view(np.float64).reshape(2, b, h, c, 2)
        self.exponent = np.empty((2, b, h, c, 2))
        self.cap = np.full((2, b, h, c, 2), _MAX_WALL_EXPONENT)
        # (axis, side, B, H, C): wall 2 axis + side, i.e. xmin, xmax, ymin, ymax
        self.exponent_by_wall = self.exponent.transpose(4, 0, 1, 2, 3)
        self.terms = np.empty((4, b, h, c))
        self.terms_by_wall = self.terms.reshape(2, 2, b, h, c)


@lru_cache(maxsize=8)
def _corners(table: tuple[float, float, float, float]) -> tuple[complex, complex]:
    """The table's lower-left and upper-right corners as complex numbers."""
    xmin, xmax, ymin, ymax = table
    return complex(xmin, ymin), complex(xmax, ymax)


def winding_cost(
    windings: np.ndarray,
    targets: np.ndarray,
    alphas: np.ndarray,
    valid: np.ndarray,
    nb_weights: np.ndarray | None = None,
) -> np.ndarray:
    """mean_j alpha_j (w_j - w*_j)^2 over valid neighbours (WNumMPC).

    ``nb_weights`` is ``neighbour_weights(valid)`` when the caller already has it.
    """
    err = windings - targets[:, None, :]
    err *= err
    if nb_weights is None:
        nb_weights = neighbour_weights(valid)
    weight = np.where(valid, alphas, 0.0) * nb_weights
    return (err @ weight[:, :, None])[..., 0]


def mean_square_windings(windings: np.ndarray, nb_weights: np.ndarray) -> np.ndarray:
    """mean_j w_j^2 (B, C) with ``nb_weights = neighbour_weights(valid)``: minus the T-MPC term."""
    return ((windings * windings) @ nb_weights[:, :, None])[..., 0]
