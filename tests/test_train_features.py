"""Critic features: the joint state in each agent's goal-aligned frame, nearest others first."""

from __future__ import annotations

import numpy as np

from sim.train.critic_features import OTHER_FEATURES, SELF_FEATURES, critic_features, critic_size


def world(seed: int, e: int = 4, n: int = 5):
    r = np.random.default_rng(seed)
    return (
        r.normal(size=(e, n, 2)) * 2,
        r.normal(size=(e, n, 2)) * 0.5,
        r.uniform(-np.pi, np.pi, size=(e, n)),
        np.full((e, n), 0.15),
        r.normal(size=(e, n, 2)) * 2,
        r.random((e, n)) < 0.3,
    )


def test_shape_matches_declared_size():
    f = critic_features(*world(0))
    assert f.shape == (4, 5, critic_size(5)) and f.dtype == np.float32


def test_invariant_to_rotation_translation_and_agent_ids():
    pos, vel, heading, radius, goal, reached = world(1)
    f = critic_features(pos, vel, heading, radius, goal, reached)
    a = 0.7
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    shift = np.array([3.0, -1.0])
    perm = np.array([3, 0, 4, 1, 2])
    g = critic_features(
        (pos @ rot.T + shift)[:, perm],
        (vel @ rot.T)[:, perm],
        (heading + a)[:, perm],
        radius[:, perm],
        (goal @ rot.T + shift)[:, perm],
        reached[:, perm],
    )
    np.testing.assert_allclose(g, f[:, perm], atol=1e-5)


def test_sees_the_others_goals():
    """Moving another agent's goal changes the critic's view (the actor's observation would not)."""
    pos, vel, heading, radius, goal, reached = world(2)
    f = critic_features(pos, vel, heading, radius, goal, reached)
    goal2 = goal.copy()
    goal2[:, 1] += 1.0
    g = critic_features(pos, vel, heading, radius, goal2, reached)
    own = slice(0, SELF_FEATURES)
    np.testing.assert_allclose(g[:, 0, own], f[:, 0, own])  # agent 0's own part unchanged
    assert not np.allclose(g[:, 0, SELF_FEATURES:], f[:, 0, SELF_FEATURES:])
    assert OTHER_FEATURES * 4 + SELF_FEATURES == f.shape[-1]


def test_others_are_nearest_first():
    pos = np.array([[[0.0, 0.0], [3.0, 0.0], [1.0, 0.0]]])
    z = np.zeros((1, 3, 2))
    f = critic_features(pos, z, np.zeros((1, 3)), np.full((1, 3), 0.15), pos + 1.0, np.zeros((1, 3), bool))
    others = f[0, 0, SELF_FEATURES:].reshape(2, OTHER_FEATURES)
    distances = others[:, 5]
    np.testing.assert_allclose(distances, [1.0, 3.0])
