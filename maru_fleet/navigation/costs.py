"""The MPC cost terms, each a pure function of rolled-out trajectories.

Shapes: ``traj`` (B, C, H, 2) ego positions at steps 1..H per candidate; ``nb_traj`` (B, M, H, 2)
predicted neighbour positions; ``valid`` (B, M) bool. Every term returns (B, C). Terms averaged
over neighbours divide by the number of valid ones, so padding never changes a decision.
Normalisations and weights are applied by the Controller, not here.
"""

from __future__ import annotations

import numpy as np

SIGMA_AHEAD = 0.5
SIGMA_BEHIND = 0.3
SIGMA_SIDE = 0.35
GOAL_SCALE = 4.0  # the published code's factor on the summed goal distance
WALL_DIVISOR = 4.0  # see boundary_density
_MAX_WALL_EXPONENT = 50.0  # keeps the wall term finite far outside the table


def as_complex(points: np.ndarray) -> np.ndarray:
    """(..., 2) float points as (...) complex x + iy, a zero-copy view when contiguous."""
    return np.ascontiguousarray(points, dtype=np.float64).view(np.complex128)[..., 0]


def shift_to_best(cost: np.ndarray) -> np.ndarray:
    """Cost shifted so that each ego's best candidate scores 0 (argmin-neutral)."""
    return cost - cost.min(axis=-1, keepdims=True)


def _valid_count(valid: np.ndarray) -> np.ndarray:
    return np.maximum(valid.sum(axis=-1), 1)


def goal_cost(traj: np.ndarray, goal: np.ndarray, start: np.ndarray) -> np.ndarray:
    """4 * sum_k |p_k - g|, frozen at its minimum after the closest approach.

    As the published code: a rollout whose distance (from the current one, at ``start``) only
    grows is summed as is; otherwise every distance after the closest approach counts as the
    closest one, so a candidate that passes the goal is not blamed for the overshoot of its
    constant-control rollout. (A distance that only shrinks is unaffected either way.)
    """
    g = as_complex(goal)[:, None, None]
    dist = np.abs(as_complex(traj) - g)  # (B, C, H)
    d0 = np.abs(as_complex(start)[:, None] - g[..., 0])
    growing = (dist[..., 0] > d0) & (np.diff(dist, axis=-1) > 0.0).all(axis=-1)
    closest = dist.argmin(axis=-1)[..., None]
    after = np.arange(dist.shape[-1]) > closest
    frozen = np.where(after, dist.min(axis=-1, keepdims=True), dist).sum(axis=-1)
    return GOAL_SCALE * np.where(growing, dist.sum(axis=-1), frozen)


def _gaussian_exponent(
    along: np.ndarray, side: np.ndarray, sigma_ahead: float, sigma_behind: float, sigma_side: float
) -> np.ndarray:
    """-(along^2 / 2 sigma_along^2 + side^2 / 2 sigma_side^2), sigma_along by the sign of along."""
    coef = np.where(along > 0.0, -0.5 / sigma_ahead**2, -0.5 / sigma_behind**2)
    along *= along
    along *= coef
    side *= side
    side *= -0.5 / sigma_side**2
    along += side
    return along


def _unit_complex(v: np.ndarray) -> np.ndarray:
    """Unit velocity directions; +x (atan2(0, 0) = 0) for a neighbour standing still."""
    speed = np.abs(v)
    return np.where(speed > 0.0, v / np.where(speed > 0.0, speed, 1.0), 1.0 + 0.0j)


def _neighbour_weights(valid: np.ndarray) -> np.ndarray:
    """(B, M, 1) weights 1 / n_valid for valid neighbours, 0 for padding."""
    return (valid / _valid_count(valid)[:, None])[:, :, None]


def obstacle_density(
    traj: np.ndarray, nb_traj: np.ndarray, nb_vel: np.ndarray, valid: np.ndarray
) -> np.ndarray:
    """sum_k mean_j A_d(p_k - p_j,k): the (unsquared) obstacle term per candidate.

    Offsets are complex numbers rotated into each neighbour's frame by one product (real part
    ahead, imaginary part to its left), laid out (B, C, H, M) so the neighbour mean is a product.
    """
    nb_c = as_complex(nb_traj).transpose(0, 2, 1)[:, None]  # (B, 1, H, M)
    rel = as_complex(traj)[..., None] - nb_c  # (B, C, H, M)
    rel *= np.conj(_unit_complex(as_complex(nb_vel)))[:, None, None, :]
    exponent = _gaussian_exponent(rel.real.copy(), rel.imag.copy(), SIGMA_AHEAD, SIGMA_BEHIND,
                                  SIGMA_SIDE)
    return (np.exp(exponent).sum(axis=2) @ _neighbour_weights(valid))[..., 0]


def boundary_density(
    traj: np.ndarray, table: tuple[float, float, float, float], sigma: float = SIGMA_SIDE
) -> np.ndarray:
    """sum_k sum_walls exp(-2 m |m| / sigma^2) / 4, m = the centre's margin to a wall.

    Negligible inside the table, exploding once outside (m < 0). The published code divides
    each step's term by 4 (its prediction feature count, where a horizon length was meant);
    kept so the published weights mean the same.
    """
    xmin, xmax, ymin, ymax = table
    x, y = traj[..., 0], traj[..., 1]
    margins = np.stack((x - xmin, xmax - x, y - ymin, ymax - y), axis=-1)
    exponent = np.minimum(-2.0 * margins * np.abs(margins) / sigma**2, _MAX_WALL_EXPONENT)
    return np.exp(exponent).sum(axis=(-1, -2)) / WALL_DIVISOR


def predicted_windings(
    ego_pos: np.ndarray, traj: np.ndarray, nb_pos: np.ndarray, nb_traj: np.ndarray
) -> np.ndarray:
    """Winding number (B, C, M) of each neighbour around the ego from now to the horizon end.

    Each increment is the angle of z_{k+1} conj(z_k) for the relative positions z_k as complex
    numbers (= atan2(cross, dot)); adding +0j turns a -0.0 imaginary part into +0.0 so an exact
    reversal counts as +pi, keeping (-pi, pi]. The angles are taken in single precision (4x
    faster; about 1e-7 rad per increment).
    """
    b, c, h = traj.shape[:3]
    m = nb_pos.shape[1]
    rel = np.empty((b, c, h + 1, m), dtype=np.complex128)
    rel[:, :, 0, :] = (as_complex(nb_pos) - as_complex(ego_pos)[:, None])[:, None, :]
    np.subtract(as_complex(nb_traj).transpose(0, 2, 1)[:, None], as_complex(traj)[..., None],
                out=rel[:, :, 1:, :])
    turn = (rel[:, :, 1:] * np.conj(rel[:, :, :-1])).astype(np.complex64)
    turn += 0j
    return np.angle(turn).sum(axis=2, dtype=np.float64) / (2.0 * np.pi)


def winding_cost(
    windings: np.ndarray, targets: np.ndarray, alphas: np.ndarray, valid: np.ndarray
) -> np.ndarray:
    """mean_j alpha_j (w_j - w*_j)^2 over valid neighbours (WNumMPC)."""
    err = windings - targets[:, None, :]
    err *= err
    weight = np.where(valid, alphas, 0.0) / _valid_count(valid)[:, None]
    return (err @ weight[:, :, None])[..., 0]


def tmpc_winding_cost(windings: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """-mean_j w_j^2 over valid neighbours: T-MPC rewards passing decisively, on either side.

    This is the WNumMPC term with every target 0 and a constant negative weight, as the paper
    defines T-MPC.
    """
    return -((windings * windings) @ _neighbour_weights(valid))[..., 0]
