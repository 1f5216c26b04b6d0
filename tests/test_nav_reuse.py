"""The decision step's kept work arrays: reusing them never changes a result, in any thread."""

from __future__ import annotations

import sys
import threading

import numpy as np

from maru_fleet.config import LAB_TABLE as REAL_TABLE
from maru_fleet.navigation import costs, methods, scratch
from maru_fleet.navigation.controller import Controller, CostWeights
from maru_fleet.navigation.robots import DIFF_DRIVE, HOLONOMIC
from maru_fleet.navigation.state import EgoBatch, NeighbourBatch, as_complex, world_to_batches
from maru_fleet.robot_types import robot_type
from nav_helpers import rollout_complex


def _scene(seed: int, worlds: int = 1, n: int = 5) -> tuple[EgoBatch, NeighbourBatch]:
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-1.5, 1.5, (worlds, n, 2))
    vel = rng.uniform(-0.5, 0.5, (worlds, n, 2))
    vel[:, 1] = 0.0  # one neighbour stands still
    heading = rng.uniform(-np.pi, np.pi, (worlds, n))
    active = np.ones((worlds, n), bool)
    active[:, -1] = seed % 2 == 0  # padding in every other scene
    return world_to_batches(pos, vel, heading, np.full((worlds, n), 0.15), -pos, active)


def _interaction_args(ego: EgoBatch, nb: NeighbourBatch, model=HOLONOMIC):
    traj = rollout_complex(model, ego, model.candidates(), 10, 0.1)
    nb_traj = as_complex(nb.pos[:, None] + 0.1 * np.arange(1, 11)[:, None, None] * nb.vel[:, None])
    frames = costs.neighbour_frames(as_complex(nb.vel))
    start = (as_complex(ego.pos), as_complex(nb.pos))
    return traj, nb_traj, frames, costs.neighbour_weights(nb.valid), start


def _evaluations(ctl: Controller, scenes, targets: np.ndarray) -> list[np.ndarray]:
    out = []
    for ego, nb in scenes:
        alphas = np.full(targets.shape, 0.7)
        ev = ctl.evaluate(ego, nb, targets, alphas) if ctl.winding is methods.method("wnum").winding else ctl.evaluate(ego, nb)
        out.append(np.concatenate([ev.total, ev.goal, ev.obstacle, ev.winding, ev.controls], axis=-1))
    return out


def test_a_decision_after_other_decisions_is_the_same_bit_for_bit() -> None:
    scenes = [_scene(seed) for seed in range(4)]
    for model, table in ((HOLONOMIC, None), (DIFF_DRIVE, REAL_TABLE)):
        for mode in ("vanilla", "tmpc", "wnum"):
            ctl = Controller(robot_type(model.name), CostWeights(goal=2.0, obstacle=15.0, winding=100.0),
                             methods.method(mode).winding, table=table)
            targets = np.linspace(-1.0, 1.0, scenes[0][1].max_neighbours)[None]
            first = _evaluations(ctl, scenes, targets)
            again = _evaluations(ctl, scenes[::-1], targets)[::-1]
            for a, b in zip(first, again):
                np.testing.assert_array_equal(a, b)


def test_one_ego_alone_equals_its_row_in_any_batch_bit_for_bit(monkeypatch) -> None:
    ego, nb = _scene(7, worlds=6)
    args = _interaction_args(ego, nb)
    density, windings = costs.interactions(*args)
    for b in range(ego.size):
        traj, nb_traj, frames, weights, (pos, nb_pos) = args
        d1, w1 = costs.interactions(traj[b:b + 1], nb_traj[b:b + 1], frames[b:b + 1], weights[b:b + 1],
                                    (pos[b:b + 1], nb_pos[b:b + 1]))
        np.testing.assert_array_equal(d1, density[b:b + 1])
        np.testing.assert_array_equal(w1, windings[b:b + 1])
    monkeypatch.setattr(costs, "CHUNK_ELEMENTS", 1)  # one ego per chunk, past the kept arrays
    d_chunked, w_chunked = costs.interactions(*args)
    np.testing.assert_array_equal(d_chunked, density)
    np.testing.assert_array_equal(w_chunked, windings)


def test_offsets_on_the_axis_then_off_it_leave_nothing_behind() -> None:
    # every offset on the x axis (exact zeros take the on-axis branch), then a generic scene
    pos = np.array([[[0.0, 0.0], [1.0, 0.0], [-1.5, 0.0]]])
    vel = np.array([[[0.5, 0.0], [-0.8, 0.0], [0.0, 0.0]]])
    on_axis = world_to_batches(pos, vel, np.zeros((1, 3)), np.full((1, 3), 0.15), -pos)
    generic = _scene(3, n=3)
    axis_args, generic_args = _interaction_args(*on_axis), _interaction_args(*generic)
    want_axis = costs.interactions(*axis_args)
    want_generic = costs.interactions(*generic_args)
    for _ in range(2):
        for args, want in ((generic_args, want_generic), (axis_args, want_axis)):
            got = costs.interactions(*args)
            np.testing.assert_array_equal(got[0], want[0])
            np.testing.assert_array_equal(got[1], want[1])


def test_threads_keep_their_own_work_arrays() -> None:
    scenes = [_interaction_args(*_scene(seed)) for seed in range(6)]
    want = [costs.interactions(*args) for args in scenes]
    got: dict[int, list] = {}

    def run(i: int) -> None:
        got[i] = [costs.interactions(*scenes[(i + k) % 6]) for k in range(60)]

    threads = [threading.Thread(target=run, args=(i,)) for i in range(3)]
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads between almost every two numpy calls
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        sys.setswitchinterval(interval)
    for i, results in got.items():
        for k, (density, windings) in enumerate(results):
            np.testing.assert_array_equal(density, want[(i + k) % 6][0])
            np.testing.assert_array_equal(windings, want[(i + k) % 6][1])


def test_scratch_keeps_one_instance_per_shape_and_drops_the_oldest() -> None:
    class Box:
        def __init__(self, n: int) -> None:
            self.data = np.zeros(n)

    first = scratch.cached(Box, 3)
    assert scratch.cached(Box, 3) is first
    assert scratch.cached(Box, 4) is not first
    for n in range(100, 100 + 2 * scratch._PER_THREAD):
        scratch.cached(Box, n)
    assert scratch.cached(Box, 3) is not first  # dropped, made again
    seen: list[Box] = []
    t = threading.Thread(target=lambda: seen.append(scratch.cached(Box, 3)))
    t.start()
    t.join()
    assert seen[0] is not scratch.cached(Box, 3)


def test_boundary_density_matches_its_formula() -> None:
    rng = np.random.default_rng(4)
    traj = as_complex(rng.uniform(-5.0, 5.0, (3, 10, 7, 2)))  # inside, near and far outside
    xmin, xmax, ymin, ymax = REAL_TABLE
    x, y = traj.real, traj.imag
    want = 0.0
    for margin in (x - xmin, xmax - x, y - ymin, ymax - y):
        want = want + np.exp(np.minimum(-2.0 * margin * np.abs(margin) / costs.SIGMA_SIDE**2, 50.0)).sum(axis=1)
    np.testing.assert_allclose(costs.boundary_density(traj, REAL_TABLE), want / 4.0, rtol=1e-12)
