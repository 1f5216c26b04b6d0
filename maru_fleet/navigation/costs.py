"""The MPC cost terms, each a pure function of rolled-out trajectories.

Positions are complex numbers x + iy. Shapes: ``traj`` (B, H, C) ego positions at steps 1..H
per candidate; ``nb_traj`` (B, H, M) predicted neighbour positions; ``valid`` (B, M) bool.
Time-major layouts keep candidates innermost, so reductions over steps add whole rows. Every term returns (B, C). Terms averaged
over neighbours divide by the number of valid ones, so padding never changes a decision.
Normalisations and weights are applied by the Controller, not here. The ``*_points`` wrappers
take (..., 2) float arrays in the layout of ``robots.rollout`` and the predictor.

The (B, C, H, M) interaction terms dominate the run time: they are computed in single
precision, in chunks of egos small enough to stay in cache, with the Gaussian's constants
folded into the neighbour frames (see ``interactions``).
"""

from __future__ import annotations

import numpy as np

SIGMA_AHEAD = 0.5
SIGMA_BEHIND = 0.3
SIGMA_SIDE = 0.35
GOAL_SCALE = 4.0  # the published code's factor on the summed goal distance
WALL_DIVISOR = 4.0  # see boundary_density
_MAX_WALL_EXPONENT = 50.0  # keeps the wall term finite far outside the table
# Offsets are scaled by 1 / (sqrt(2) sigma_side) in the neighbour frame; the along-track part is
# then rescaled by sigma_side / sigma_along, chosen by its sign (see interactions).
_SIDE_SCALE = np.sqrt(0.5) / SIGMA_SIDE
_AHEAD_RATIO = np.float32(SIGMA_SIDE / SIGMA_AHEAD)
_BEHIND_RATIO = np.float32(-SIGMA_SIDE / SIGMA_BEHIND)
# exp(-60) ~ 1e-26 counts as nothing next to any nearer neighbour, and clamping there keeps exp
# off its (tenfold slower) underflow path
_MAX_GAUSS_EXPONENT = np.float32(60.0)
CHUNK_ELEMENTS = 1 << 16  # (egos x C x (H + 1) x M) per chunk: ~0.5 MB of complex64, cache-sized


def _points(z: np.ndarray) -> np.ndarray:
    """(...) complex as (..., 2) float (x, y)."""
    return np.ascontiguousarray(z).view(np.float64).reshape(z.shape + (2,))


def as_complex(points: np.ndarray) -> np.ndarray:
    """(..., 2) float points as (...) complex x + iy, a zero-copy view when contiguous."""
    return np.ascontiguousarray(points, dtype=np.float64).view(np.complex128)[..., 0]


def shift_to_best(cost: np.ndarray) -> np.ndarray:
    """Cost shifted so that each ego's best candidate scores 0 (argmin-neutral)."""
    return cost - cost.min(axis=-1, keepdims=True)


def neighbour_weights(valid: np.ndarray) -> np.ndarray:
    """(B, M) weights 1 / n_valid for valid neighbours, 0 for padding."""
    return valid / np.maximum(valid.sum(axis=-1, keepdims=True), 1)


def neighbour_frames(nb_vel: np.ndarray) -> np.ndarray:
    """(B, M) complex conj(unit velocity): multiplying an offset by it turns it into the frame
    of the neighbour (real part ahead, imaginary part to its left). A neighbour standing still
    faces +x, as atan2(0, 0) = 0 makes the published code do.
    """
    speed = np.abs(nb_vel)
    moving = speed > 0.0
    return np.where(moving, np.conj(nb_vel) / np.where(moving, speed, 1.0), 1.0 + 0.0j)


def goal_cost(traj: np.ndarray, goal: np.ndarray, start: np.ndarray, freeze: bool = True) -> np.ndarray:
    """4 * sum_k |p_k - g|, with ``freeze`` frozen at its minimum after the closest approach.

    As the published holonomic code: a rollout whose distance (from the current one, at
    ``start``) only grows is summed as is; otherwise every distance after the closest approach
    counts as the closest one, so a candidate that passes the goal is not blamed for the
    overshoot of its rollout. (A distance that only shrinks is unaffected either way.) The
    published differential-drive code sums the distances as they are (``freeze=False``).
    """
    dist = np.abs(traj - goal[:, None, None])  # (B, H, C)
    total = dist.sum(axis=1)
    if not freeze:
        return GOAL_SCALE * total
    d0 = np.abs(start - goal)[:, None]
    growing = (dist[:, 0] > d0) & (np.diff(dist, axis=1) > 0.0).all(axis=1)
    closest = dist.min(axis=1)
    # step k comes after the (first) closest approach iff the minimum is reached before k
    after = _prefix_min(dist[:, :-1]) == closest[:, None]
    excess = dist[:, 1:] - closest[:, None]
    excess *= after
    return GOAL_SCALE * np.where(growing, total, total - excess.sum(axis=1))


def _prefix_min(x: np.ndarray) -> np.ndarray:
    """Running minimum along axis 1 by doubling (log2 H whole-plane steps, no scan)."""
    out = x.copy()
    shift = 1
    while shift < out.shape[1]:
        np.minimum(out[:, shift:], out[:, :-shift], out=out[:, shift:])
        shift *= 2
    return out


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
    number of each neighbour around the ego from now to the horizon end (see ``_windings``).
    Rotating and scaling all offsets by the same neighbour frame leaves it unchanged, so the
    rotated offsets serve both terms.

    Layout: the offsets of a chunk of egos come from one stacked matrix product per step into
    contiguous (H, M, C) float32 planes of along and side, so the elementwise work runs over long
    contiguous rows, and the weighted sum over steps and neighbours is one more product.
    """
    b, h, c = traj.shape
    m = nb_traj.shape[-1]
    density = np.zeros((b, c))
    windings = None if start is None else np.zeros((b, m, c))
    if b == 0 or m == 0:
        return density, None if windings is None else windings.transpose(0, 2, 1)
    first = 0 if start is None else 1
    steps = h + first
    # Offsets as one product per step: [along; side] (2, M) = rows (M, 3) @ [x; y; 1] (3, C)
    ego = np.empty((b, 1, steps, 3, c), dtype=np.float32)
    ego[:, 0, first:, :2] = _points(traj).transpose(0, 1, 3, 2)
    ego[:, 0, :, 2] = 1.0
    nb = nb_traj
    if start is not None:
        ego[:, 0, 0, :2] = _points(start[0])[:, :, None]
        nb = np.concatenate((start[1][:, None, :], nb_traj), axis=1)
    frames = frames * _SIDE_SCALE  # (B, M) scaled cos - i sin: along + i side = offset * frame
    heading = np.conj(frames)  # (cos, sin): the along row; i heading = (-sin, cos): the side row
    rows = np.empty((b, 2, steps, m, 3), dtype=np.float32)
    rows[..., :2] = _points(np.stack((heading, 1j * heading), axis=1))[:, :, None]
    rows[..., 2] = -_points(nb * frames[:, None, :]).transpose(0, 3, 1, 2)
    w32 = weights.astype(np.float32)[:, None, :]  # (B, 1, M)

    chunk = max(1, CHUNK_ELEMENTS // (c * steps * m))
    n = min(chunk, b)
    planes = np.empty((n, 2, steps, m, c), dtype=np.float32)
    f1_buf = np.empty((n, h, m, c), dtype=np.float32)
    f2_buf = np.empty_like(f1_buf)
    if start is not None:
        masks = np.empty((3, n, steps, m, c), dtype=bool)
        turns = np.empty((n, h, m, c), dtype=np.int8)
    for lo in range(0, b, chunk):
        hi = min(b, lo + chunk)
        k = hi - lo
        f1, f2, out = f1_buf[:k], f2_buf[:k], planes[:k]
        np.matmul(rows[lo:hi], ego[lo:hi], out=out)
        a_all, s_all = out[:, 0], out[:, 1]
        a, s = a_all[:, first:], s_all[:, first:]

        np.multiply(a, _AHEAD_RATIO, out=f1)
        np.multiply(a, _BEHIND_RATIO, out=f2)
        np.maximum(f1, f2, out=f1)
        np.square(f1, out=f1)
        np.square(s, out=f2)
        f1 += f2
        np.minimum(f1, _MAX_GAUSS_EXPONENT, out=f1)
        np.negative(f1, out=f1)
        np.exp(f1, out=f1)
        density[lo:hi] = np.matmul(w32[lo:hi], f1.sum(axis=1))[:, 0]

        if start is not None:
            windings[lo:hi] = _windings(a_all, s_all, f1, f2, masks[:, :k], turns[:k])
    if windings is None:
        return density, None
    windings /= 2.0 * np.pi
    return density, windings.transpose(0, 2, 1)


def _windings(
    a: np.ndarray,
    s: np.ndarray,
    cross: np.ndarray,
    scratch: np.ndarray,
    masks: np.ndarray,
    turns: np.ndarray,
) -> np.ndarray:
    """(k, M, C) winding numbers x 2 pi of offsets (a + i s) (k, H + 1, M, C); step 0 is now.

    The sum of the signed increments delta_k in (-pi, pi] (an exact reversal counts as +pi)
    equals theta_H - theta_0 + 2 pi n, theta = atan2 in (-pi, pi] and n the net number of
    times the increments cross the cut at pi: from theta in (0, pi] ("upper") to (-pi, 0]
    counter-clockwise (cross >= 0) counts +1, from (-pi, 0] to (0, pi] clockwise (cross < 0)
    counts -1. Two arctangents per neighbour and candidate instead of H (step 0 is the same for
    every candidate); the cut test needs only signs. ``cross``, ``scratch`` (k, H, M, C)
    float32, ``masks`` (3, k, H + 1, M, C) bool and ``turns`` (k, H, M, C) int8 are work space.
    """
    a += np.float32(0.0)  # -0.0 -> +0.0, so the sign tests agree with atan2
    s += np.float32(0.0)
    np.multiply(a[:, :-1], s[:, 1:], out=cross)
    np.multiply(s[:, :-1], a[:, 1:], out=scratch)
    cross -= scratch
    upper, on_axis, left = masks
    np.greater(s, 0.0, out=upper)
    np.equal(s, 0.0, out=on_axis)
    np.less(a, 0.0, out=left)
    on_axis &= left
    upper |= on_axis  # theta in (0, pi]
    agree = left[:, :-1]
    np.greater_equal(cross, 0.0, out=agree)
    np.equal(agree, upper[:, :-1], out=agree)  # the turn's sense matches the side it leaves
    np.subtract(upper[:, :-1].view(np.int8), upper[:, 1:].view(np.int8), out=turns)
    turns *= agree
    theta = np.arctan2(s[:, -1], a[:, -1])
    theta -= np.arctan2(s[:, 0, :, :1], a[:, 0, :, :1])
    return theta + (2.0 * np.pi) * turns.sum(axis=1, dtype=np.int16)


def boundary_density(
    traj: np.ndarray, table: tuple[float, float, float, float], sigma: float = SIGMA_SIDE
) -> np.ndarray:
    """sum_k sum_walls exp(-2 m |m| / sigma^2) / 4, m = the centre's margin to a wall.

    Negligible inside the table, exploding once outside (m < 0). The published code divides
    each step's term by 4 (its prediction feature count, where a horizon length was meant);
    kept so the published weights mean the same.
    """
    xmin, xmax, ymin, ymax = table
    x, y = traj.real, traj.imag
    margins = np.stack((x - xmin, xmax - x, y - ymin, ymax - y))  # (4, B, H, C)
    exponent = np.minimum(-2.0 * margins * np.abs(margins) / sigma**2, _MAX_WALL_EXPONENT)
    return np.exp(exponent).sum(axis=(0, 2)) / WALL_DIVISOR


def winding_cost(
    windings: np.ndarray, targets: np.ndarray, alphas: np.ndarray, valid: np.ndarray
) -> np.ndarray:
    """mean_j alpha_j (w_j - w*_j)^2 over valid neighbours (WNumMPC)."""
    err = windings - targets[:, None, :]
    err *= err
    weight = np.where(valid, alphas, 0.0) * neighbour_weights(valid)
    return (err @ weight[:, :, None])[..., 0]


def tmpc_winding_cost(windings: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """-mean_j w_j^2 over valid neighbours: T-MPC rewards passing decisively, on either side.

    This is the WNumMPC term with every target 0 and a constant negative weight, as the paper
    defines T-MPC.
    """
    return -((windings * windings) @ neighbour_weights(valid)[:, :, None])[..., 0]


def _time_major(points: np.ndarray) -> np.ndarray:
    """(B, X, H, 2) float rollouts or predictions as (B, H, X) complex."""
    return as_complex(points).transpose(0, 2, 1)


def goal_cost_points(
    traj: np.ndarray, goal: np.ndarray, start: np.ndarray, freeze: bool = True
) -> np.ndarray:
    """``goal_cost`` for (B, C, H, 2) rollouts and (B, 2) goal and start."""
    return goal_cost(_time_major(traj), as_complex(goal), as_complex(start), freeze)


def obstacle_density_points(
    traj: np.ndarray, nb_traj: np.ndarray, nb_vel: np.ndarray, valid: np.ndarray
) -> np.ndarray:
    """The obstacle density for (B, C, H, 2) rollouts, (B, M, H, 2) predictions, (B, M, 2)
    velocities."""
    frames = neighbour_frames(as_complex(nb_vel))
    return interactions(_time_major(traj), _time_major(nb_traj), frames, neighbour_weights(valid))[0]


def boundary_density_points(traj: np.ndarray, table: tuple[float, float, float, float]) -> np.ndarray:
    """``boundary_density`` for (B, C, H, 2) rollouts."""
    return boundary_density(_time_major(traj), table)


def predicted_windings_points(
    ego_pos: np.ndarray, traj: np.ndarray, nb_pos: np.ndarray, nb_traj: np.ndarray
) -> np.ndarray:
    """The predicted windings (B, C, M) for (B, 2), (B, C, H, 2), (B, M, 2), (B, M, H, 2)."""
    b, m = nb_pos.shape[:2]
    _, windings = interactions(
        _time_major(traj), _time_major(nb_traj), np.ones((b, m), complex), np.zeros((b, m)),
        (as_complex(ego_pos), as_complex(nb_pos)),
    )
    assert windings is not None
    return windings
