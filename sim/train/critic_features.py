"""Joint-state features for the centralised critic, in each agent's goal-aligned frame.

The critic may see what the actor may not (the others' goals and headings, who has arrived);
the frame is the actor's rotation-invariant one (x towards the agent's own goal), and the
others come nearest first, so the same geometry gives the same features whatever the ids.
"""

from __future__ import annotations

import numpy as np

SELF_FEATURES = 7
OTHER_FEATURES = 12


def critic_size(robots: int) -> int:
    return SELF_FEATURES + OTHER_FEATURES * (robots - 1)


def _rotate(vec: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
    """Rotate (..., 2) vectors by -angle, broadcasting cos/sin over the leading axes."""
    x, y = vec[..., 0], vec[..., 1]
    return np.stack([cos * x + sin * y, -sin * x + cos * y], axis=-1)


def critic_features(
    pos: np.ndarray,
    vel: np.ndarray,
    heading: np.ndarray,
    radius: np.ndarray,
    goal: np.ndarray,
    reached: np.ndarray,
) -> np.ndarray:
    """(E, N, 7 + 12 (N-1)) float32 features from the true joint state of E episodes of N agents.

    pos, vel, goal (E, N, 2); heading, radius (E, N); reached (E, N) bool.
    """
    e, n = pos.shape[:2]
    to_goal = goal - pos
    dist_goal = np.linalg.norm(to_goal, axis=-1)
    angle = np.arctan2(to_goal[..., 1], to_goal[..., 0])
    cos, sin = np.cos(angle), np.sin(angle)
    rel_heading = heading - angle
    own = np.concatenate(
        [
            _rotate(vel, cos, sin),
            np.stack([np.cos(rel_heading), np.sin(rel_heading), radius, dist_goal, reached.astype(float)], -1),
        ],
        axis=-1,
    )
    if n == 1:
        return own.astype(np.float32)
    rel = pos[:, None, :, :] - pos[:, :, None, :]  # (E, i, j, 2): j seen from i
    dist = np.linalg.norm(rel, axis=-1)
    dist[:, np.arange(n), np.arange(n)] = np.inf
    order = np.argsort(dist, axis=-1, kind="stable")[:, :, : n - 1]  # (E, N, N-1) nearest first
    ei = np.arange(e)[:, None, None]
    ii = np.arange(n)[None, :, None]
    c, s = cos[:, :, None], sin[:, :, None]
    other_goal = goal[ei, order] - pos[:, :, None, :]
    other_heading = heading[ei, order] - angle[:, :, None]
    others = np.concatenate(
        [
            _rotate(rel[ei, ii, order], c, s),
            _rotate(vel[ei, order] - vel[:, :, None, :], c, s),
            np.stack([radius[ei, order], dist[ei, ii, order]], -1),
            _rotate(other_goal, c, s),
            np.stack(
                [
                    dist_goal[ei, order],
                    np.cos(other_heading),
                    np.sin(other_heading),
                    reached[ei, order].astype(float),
                ],
                -1,
            ),
        ],
        axis=-1,
    )
    return np.concatenate([own, others.reshape(e, n, -1)], axis=-1).astype(np.float32)
