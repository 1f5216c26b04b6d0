"""Each cost term alone, then the Controller's choice."""

from __future__ import annotations

import numpy as np
import pytest

from maru_fleet.navigation import costs
from maru_fleet.navigation.controller import Controller, CostWeights, hold_at_goal, reversal_mask
from maru_fleet.navigation.factory import build_navigator
from maru_fleet.navigation.interaction_kernel import SIGMA_AHEAD, SIGMA_BEHIND, SIGMA_SIDE
from maru_fleet.navigation.methods import wnum
from maru_fleet.navigation.robots import DIFF_DRIVE, HOLONOMIC
from maru_fleet.navigation.state import EgoBatch, NeighbourBatch, as_complex
from maru_fleet.navigation.winding import winding_number
from maru_fleet.results.outcomes import SUCCESS, TIMEOUT
from maru_fleet.robot_types import robot_type
from nav_helpers import (
    boundary_density_points,
    goal_cost_points,
    obstacle_density_points,
    predicted_windings_points,
    rollout,
    tmpc_winding_cost,
)
from sim.batch import BatchSimulator
from sim.instances import Instances, generate


def _ego(pos=(0.0, 0.0), vel=(0.0, 0.0), heading=0.0, goal=(3.0, 0.0)) -> EgoBatch:
    return EgoBatch(np.array([pos], float), np.array([vel], float), np.array([heading]),
                    np.array([0.15]), np.array([goal], float))


def _nb(pos, vel) -> NeighbourBatch:
    pos = np.asarray(pos, float)[None]
    m = pos.shape[1]
    return NeighbourBatch(pos, np.asarray(vel, float)[None], np.full((1, m), 0.15),
                          np.ones((1, m), bool), np.arange(m)[None])


def test_goal_cost_prefers_the_candidate_heading_at_the_goal() -> None:
    for goal_angle in (0.3, 2.0, -2.5):
        goal = 3.0 * np.array([np.cos(goal_angle), np.sin(goal_angle)])
        ego = _ego(goal=goal)
        cands = HOLONOMIC.candidates()
        traj = rollout(HOLONOMIC, ego, cands, 10, 0.1)
        cost = goal_cost_points(traj, ego.goal, ego.pos)
        best = HOLONOMIC.controls(ego, cands)[0, cost[0].argmin()]
        assert np.linalg.norm(best) == pytest.approx(0.8)
        err = np.angle(np.exp(1j * (np.arctan2(best[1], best[0]) - goal_angle)))
        assert abs(err) <= np.deg2rad(11.25) + 1e-9


def test_goal_cost_freezes_after_the_closest_approach() -> None:
    goal = np.array([[1.0, 0.0]])
    start = np.zeros((1, 2))
    xs = np.array([0.5, 1.0, 1.5, 2.0])  # passes the goal at step 2, then moves away
    traj = np.stack((xs, np.zeros(4)), -1)[None, None]
    assert goal_cost_points(traj, goal, start)[0, 0] == pytest.approx(4 * (0.5 + 0 + 0 + 0))
    away = np.stack((-xs, np.zeros(4)), -1)[None, None]  # monotone: summed as is
    assert goal_cost_points(away, goal, start)[0, 0] == pytest.approx(4 * np.sum(1 + xs))


def test_goal_cost_matches_its_definition_on_random_rollouts() -> None:
    rng = np.random.default_rng(5)
    traj = np.cumsum(rng.uniform(-0.3, 0.3, (3, 40, 10, 2)), axis=2)  # wandering rollouts
    traj[0, 0] = np.linspace(0.1, 1.0, 10)[:, None]  # growing: summed as is
    goal, start = rng.uniform(-0.5, 0.5, (3, 2)), np.zeros((3, 2))
    cost = goal_cost_points(traj, goal, start)
    for b in range(3):
        for c in range(40):
            d = np.linalg.norm(traj[b, c] - goal[b], axis=-1)
            steps = np.diff(np.concatenate(([np.linalg.norm(start[b] - goal[b])], d)))
            if not np.all(steps > 0):
                i = int(np.argmin(d))
                d[i:] = d[i]
            assert cost[b, c] == pytest.approx(4.0 * d.sum(), rel=1e-12)


def test_goal_cost_without_freezing_sums_every_distance() -> None:
    goal = np.array([[1.0, 0.0]])
    xs = np.array([0.5, 1.0, 1.5, 2.0])
    traj = np.stack((xs, np.zeros(4)), -1)[None, None]
    cost = goal_cost_points(traj, goal, np.zeros((1, 2)), freeze=False)[0, 0]
    assert cost == pytest.approx(4 * (0.5 + 0 + 0.5 + 1.0))


def _loop_interactions(traj, nb_traj, nb_vel, valid, ego_pos, nb_pos):
    """Density and windings one candidate, step and neighbour at a time (the definitions)."""
    b, c, h = traj.shape[:3]
    m = nb_traj.shape[1]
    density = np.zeros((b, c))
    wind = np.zeros((b, c, m))
    for i in range(b):
        n_valid = max(valid[i].sum(), 1)
        for j in range(m):
            vx, vy = nb_vel[i, j]
            theta = np.arctan2(vy, vx)
            for k in range(c):
                prev = nb_pos[i, j] - ego_pos[i]
                for t in range(h):
                    dx, dy = traj[i, k, t] - nb_traj[i, j, t]
                    along = dx * np.cos(theta) + dy * np.sin(theta)
                    side = -dx * np.sin(theta) + dy * np.cos(theta)
                    sig = SIGMA_AHEAD if along > 0 else SIGMA_BEHIND
                    g = np.exp(-(along**2 / (2 * sig**2) + side**2 / (2 * SIGMA_SIDE**2)))
                    density[i, k] += valid[i, j] * g / n_valid
                    cur = nb_traj[i, j, t] - traj[i, k, t]
                    inc = np.arctan2(prev[0] * cur[1] - prev[1] * cur[0], prev @ cur)
                    wind[i, k, j] += inc / (2 * np.pi)
                    prev = cur
    return density, wind


def test_fused_interactions_match_the_definitions_in_every_chunking(monkeypatch) -> None:
    rng = np.random.default_rng(3)
    b, c, h, m = 5, 6, 4, 3
    traj = rng.uniform(-1, 1, (b, c, h, 2))
    nb_traj = rng.uniform(-1, 1, (b, m, h, 2))
    nb_vel = rng.uniform(-0.5, 0.5, (b, m, 2))
    nb_vel[0, 0] = 0.0  # standing still: faces +x
    valid = rng.uniform(size=(b, m)) > 0.3
    ego_pos, nb_pos = rng.uniform(-1, 1, (b, 2)), rng.uniform(-1, 1, (b, m, 2))
    want_d, want_w = _loop_interactions(traj, nb_traj, nb_vel, valid, ego_pos, nb_pos)
    args = (as_complex(traj).transpose(0, 2, 1), as_complex(nb_traj).transpose(0, 2, 1),
            costs.neighbour_frames(as_complex(nb_vel)), costs.neighbour_weights(valid),
            (as_complex(ego_pos), as_complex(nb_pos)))
    for chunk_egos in (1, 2, b):
        monkeypatch.setattr(costs, "CHUNK_ELEMENTS", chunk_egos * c * (h + 1) * m)
        density, wind = costs.interactions(*args)
        np.testing.assert_allclose(density, want_d, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(wind, want_w, atol=1e-5)
        np.testing.assert_allclose(obstacle_density_points(traj, nb_traj, nb_vel, valid),
                                   want_d, rtol=1e-5, atol=1e-6)


def test_windings_count_cut_crossings_and_exact_reversals_like_the_definition() -> None:
    # offsets on the cut (theta = pi), exact reversals through the neighbour (+pi), full turns
    t = np.linspace(0.0, 2.2 * np.pi, 9)
    paths = [
        np.stack((np.linspace(-2.0, 2.5, 9), np.zeros(9)), -1),  # straight through, on the axis
        np.stack((np.linspace(2.0, -2.5, 9), np.zeros(9)), -1),
        np.stack((-np.ones(9), np.linspace(1.0, -1.0, 9)), -1),  # across the cut, via theta = pi
        np.stack((np.cos(t), np.sin(t)), -1),  # more than one turn counter-clockwise
        np.stack((np.cos(-t), np.sin(-t)), -1),
        np.stack((np.linspace(-1.0, 1.0, 9), np.linspace(-1.0, 1.0, 9)), -1),  # diagonal reversal
    ]
    for vel in (0.0, 0.7j, -0.3):  # the neighbour's frame turns the offsets, not the windings
        for rel in paths:  # rel = neighbour - ego; the neighbour stands at 0, the ego moves
            ego = as_complex(-rel)
            _, w = costs.interactions(ego[None, 1:, None], np.zeros((1, 8, 1), complex),
                                      costs.neighbour_frames(np.array([[vel]])), np.ones((1, 1)),
                                      (ego[:1], np.zeros((1, 1), complex)))
            assert w[0, 0, 0] == pytest.approx(winding_number(rel), abs=1e-6)


def test_obstacle_cost_is_larger_ahead_of_a_moving_neighbour_than_behind() -> None:
    nb_traj = np.zeros((1, 1, 1, 2))
    vel = np.array([[[0.5, 0.0]]])
    valid = np.ones((1, 1), bool)
    d = 0.4
    ahead = np.array([[[[d, 0.0]]]])
    behind = np.array([[[[-d, 0.0]]]])
    side = np.array([[[[0.0, d]]]])
    a = obstacle_density_points(ahead, nb_traj, vel, valid)[0, 0]
    b = obstacle_density_points(behind, nb_traj, vel, valid)[0, 0]
    s = obstacle_density_points(side, nb_traj, vel, valid)[0, 0]
    assert a > s > b > 0.0
    assert a == pytest.approx(np.exp(-0.5 * (d / 0.5) ** 2))
    # orientation follows the neighbour's velocity
    turned = obstacle_density_points(side, nb_traj, np.array([[[0.0, 0.5]]]), valid)[0, 0]
    assert turned == pytest.approx(a)


def test_obstacle_cost_ignores_padding() -> None:
    traj = np.array([[[[0.3, 0.0]]]])
    nb_traj = np.array([[[[0.0, 0.0]], [[0.3, 0.0]]]])
    vel = np.zeros((1, 2, 2))
    one = obstacle_density_points(traj, nb_traj[:, :1], vel[:, :1], np.ones((1, 1), bool))
    padded = obstacle_density_points(traj, nb_traj, vel, np.array([[True, False]]))
    np.testing.assert_allclose(one, padded)


def test_boundary_cost_grows_towards_a_wall() -> None:
    table = (-4.0, 3.6, -2.6, 2.6)
    xs = np.array([0.0, 2.5, 3.0, 3.4, 3.6, 3.8])
    traj = np.stack((xs, np.zeros_like(xs)), -1)[None, :, None, :]  # (1, C, 1, 2)
    cost = boundary_density_points(traj, table)[0]
    assert np.all(np.diff(cost) > 0)
    assert cost[0] < 1e-10
    assert cost[-1] > 0.25  # past the wall the term exceeds its value on the wall


def test_winding_cost_prefers_the_side_matching_the_target_sign() -> None:
    # a neighbour coming head-on; passing it on the left gives w > 0 and on the right w < 0
    ego = _ego(vel=(0.0, 0.0))
    nb = _nb([[1.5, 0.0]], [[-0.8, 0.0]])
    cands = HOLONOMIC.candidates()
    traj = rollout(HOLONOMIC, ego, cands, 10, 0.1)
    nb_traj = nb.pos[:, :, None, :] + 0.1 * np.arange(1, 11)[None, None, :, None] * nb.vel[:, :, None, :]
    w = predicted_windings_points(ego.pos, traj, nb.pos, nb_traj)[0, :, 0]
    side = HOLONOMIC.controls(ego, cands)[0, :, 1]  # >0: the ego moves left (+y)
    for target in (0.5, -0.5):
        cost = costs.winding_cost(w[None, :, None], np.array([[target]]), np.ones((1, 1)),
                                  np.ones((1, 1), bool))[0]
        best = cost.argmin()
        assert np.sign(w[best]) == np.sign(target)
    # dodging to its right (-y) lets the neighbour pass on the ego's left: the bearing grows
    assert w[np.argmax(side)] < 0 < w[np.argmin(side)]
    weightless = costs.winding_cost(w[None, :, None], np.array([[0.5]]), np.zeros((1, 1)),
                                    np.ones((1, 1), bool))
    assert np.all(weightless == 0.0)


def test_tmpc_cost_rewards_large_winding_either_side() -> None:
    w = np.array([[[0.0], [0.3], [-0.4]]])
    cost = tmpc_winding_cost(w, np.ones((1, 1), bool))[0]
    assert cost.argmin() == 2 and cost[0] == 0.0 and cost[1] < 0.0


def test_controller_avoids_a_head_on_neighbour_and_matches_targets() -> None:
    ego = _ego(vel=(0.8, 0.0), heading=0.0, goal=(4.0, 0.0))
    nb = _nb([[1.0, 0.0]], [[-0.8, 0.0]])
    weights = CostWeights(goal=2.67, obstacle=19.9, winding=100.0)
    vanilla = Controller(robot_type("holonomic"), weights).evaluate(ego, nb)
    assert vanilla.obstacle.min() == 0.0 and vanilla.goal.min() == 0.0
    chosen_w = []
    for target in (1.0, -1.0):
        ctl = Controller(robot_type("holonomic"), weights, wnum.METHOD.winding)
        ev = ctl.evaluate(ego, nb, np.array([[target]]), np.array([[1.0]]))
        traj = rollout(HOLONOMIC, ego, ctl.candidates, 10, 0.1)[0, ev.best[0]]
        chosen_w.append(traj[-1, 1])
    assert chosen_w[0] < 0.0 < chosen_w[1]  # +1: dodge right, -1: dodge left


def test_controller_diff_drive_returns_a_candidate() -> None:
    ego = _ego(goal=(0.0, 2.0))
    nb = _nb([[2.0, 2.0]], [[0.0, 0.0]])
    u = Controller(robot_type("diff-drive"), CostWeights(goal=5.52, obstacle=15.09)).solve(ego, nb)
    assert any(np.allclose(u[0], c) for c in DIFF_DRIVE.candidates())
    ctl = Controller(robot_type("diff-drive"), CostWeights(goal=5.52, obstacle=15.09))
    ev = ctl.evaluate(ego, nb)
    end = rollout(DIFF_DRIVE, ego, ctl.candidates, 10, 0.1)[0, :, -1]
    gain = np.linalg.norm(ego.goal - ego.pos) - np.linalg.norm(end - ego.goal, axis=-1)
    assert gain[ev.best[0]] > 0.5 * gain.max()  # makes real progress towards the goal


def test_argmin_ties_take_the_first_candidate() -> None:
    ego = _ego(goal=(0.0, 0.0))  # at the goal: every zero-speed candidate ties at cost 0
    nb = NeighbourBatch.empty(1, 2)
    ev = Controller(robot_type("holonomic"), CostWeights(goal=1.0, obstacle=1.0)).evaluate(ego, nb)
    assert ev.best[0] == np.flatnonzero(ev.total[0] == ev.total[0].min())[0]


def test_rollouts_hold_still_from_where_they_first_come_within_the_goal_tolerance() -> None:
    steps = np.arange(1, 6)[None, :, None] * np.array([0.1, 0.2, 0.0])[None, None, :] + 0j  # 3 candidates along x
    held = hold_at_goal(steps, np.zeros(1, complex), np.array([0.3 + 0j]), tolerance=0.15, reach=1.0)
    np.testing.assert_allclose(held[0, :, 0], [0.1, 0.2, 0.2, 0.2, 0.2])  # within at step 2 (0.1 away), then held
    np.testing.assert_allclose(held[0, :, 1], [0.2, 0.2, 0.2, 0.2, 0.2])  # within from step 1
    np.testing.assert_allclose(held[0, :, 2], 0.0)  # standing still, never within: unchanged
    far = hold_at_goal(steps, np.zeros(1, complex), np.array([5.0 + 0j]), tolerance=0.15, reach=1.0)
    np.testing.assert_array_equal(far, steps)


@pytest.mark.parametrize("model", [HOLONOMIC, DIFF_DRIVE], ids=["holonomic", "diff-drive"])
def test_no_rollout_travels_beyond_the_controllers_bound(model) -> None:
    """hold_at_goal skips egos farther from their goal than this bound, so it must hold."""
    rng = np.random.default_rng(5)
    b = 64
    speed = rng.uniform(0.0, model.max_speed, b) * np.exp(1j * rng.uniform(-np.pi, np.pi, b))
    ego = EgoBatch(
        pos=rng.uniform(-2, 2, (b, 2)), vel=np.stack([speed.real, speed.imag], 1),
        heading=rng.uniform(-np.pi, np.pi, b), radius=np.full(b, 0.15), goal=rng.uniform(-2, 2, (b, 2)),
    )
    ctl = Controller(robot_type(model.name), CostWeights(goal=1.0, obstacle=1.0))
    traj = ctl._rollout.positions(ego)
    travel = np.abs(traj - as_complex(ego.pos)[:, None, None]).max(axis=(1, 2))
    bound = ctl.travel_bound(ego)
    assert np.all(travel <= bound) and (bound - travel).min() < 0.5 * bound.min()  # holds, and is not loose


def test_a_robot_parked_past_the_goal_no_longer_holds_the_ego_off_it() -> None:
    """The published rollout runs on past the goal to the candidate's far aim point, so the
    parked robot's density beyond the goal is charged to every candidate that reaches it."""
    goal, parked = np.zeros(2), np.array([[0.7, 0.4], [1.0, 0.0]])
    starts = np.array([[[-1.0, 0.0], p] for p in parked])
    goals = np.array([[goal, p] for p in parked])
    judge = robot_type("holonomic").rules()
    runs = {}
    for stops in (False, True):
        nav = build_navigator("vanilla", "holonomic", 2, weights=CostWeights(goal=2.67, obstacle=19.9),
                             rollout_stops_at_goal=stops)
        state = BatchSimulator(nav, "holonomic", judge).run(Instances(starts, goals, "random", "test")).state
        runs[stops] = (state.outcome.tolist(), state.end_step.tolist())
    assert runs[False][0] == [TIMEOUT, SUCCESS] and runs[True][0] == [SUCCESS, SUCCESS], runs
    assert runs[True][1][0] < 20 and runs[True][1][1] < runs[False][1][1], runs  # 1 m in under 2 s; sooner


def test_a_candidate_reverses_only_a_robot_that_is_moving() -> None:
    speeds = DIFF_DRIVE.candidates()[:, 0]
    heading = np.array([0.5, 0.5, 0.5, -2.0])
    along = np.array([0.3, -0.3, 0.02, 0.4])  # forward, backward, standing (noise), forward facing -2 rad
    ego = EgoBatch(pos=np.zeros((4, 2)), vel=along[:, None] * np.stack([np.cos(heading), np.sin(heading)], 1),
                   heading=heading, radius=np.full(4, 0.2), goal=np.ones((4, 2)))
    mask = reversal_mask(ego, DIFF_DRIVE.travel_cosines(DIFF_DRIVE.candidates()), robot_type("maru").mpc.moving_speed,
                         robot_type("maru").mpc.turn_back)
    np.testing.assert_array_equal(mask[0], speeds < 0.0)
    np.testing.assert_array_equal(mask[1], speeds > 0.0)
    assert not mask[2].any()
    np.testing.assert_array_equal(mask[3], speeds < 0.0)


def test_a_holonomic_candidate_turns_back_beyond_143_degrees_of_a_moving_agents_velocity() -> None:
    cands = HOLONOMIC.candidates()
    heading = np.array([0.7, 0.7, -2.5])
    speed = np.array([0.5, 0.1, 0.3])  # moving, too slow to have a direction, moving another way
    ego = EgoBatch(pos=np.zeros((3, 2)), vel=speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], 1),
                   heading=heading, radius=np.full(3, 0.15), goal=np.ones((3, 2)))
    mask = reversal_mask(ego, HOLONOMIC.travel_cosines(cands), robot_type("holonomic").mpc.moving_speed,
                         robot_type("holonomic").mpc.turn_back)
    angle = np.degrees(np.abs(np.arctan2(cands[:, 1], cands[:, 0])))  # from the heading = the velocity
    back = (np.hypot(cands[:, 0], cands[:, 1]) > 0) & (angle > 143.2)
    assert back.sum() == 16  # the headings at 146.25 and 168.75 degrees either side, 4 moving speeds each
    np.testing.assert_array_equal(mask[0], back)
    assert not mask[1].any()
    np.testing.assert_array_equal(mask[2], back)


@pytest.mark.parametrize("model", [HOLONOMIC, DIFF_DRIVE], ids=["holonomic", "diff-drive"])
def test_the_controller_charges_the_reversal_cost_on_exactly_the_candidates_that_turn_back(model) -> None:
    ego = _ego(vel=(0.4 * np.cos(0.3), 0.4 * np.sin(0.3)), heading=0.3)
    nb = _nb([(0.8, 0.3), (-0.5, 0.6)], [(-0.3, 0.0), (0.1, -0.2)])
    weights = CostWeights(goal=2.67, obstacle=19.9)
    free = Controller(robot_type(model.name), weights).evaluate(ego, nb)
    charged = Controller(robot_type(model.name), weights, reversal_cost=1.5).evaluate(ego, nb)
    mask = reversal_mask(ego, model.travel_cosines(model.candidates()), robot_type(model.name).mpc.moving_speed,
                         robot_type(model.name).mpc.turn_back)
    assert mask.any() and not mask.all()
    np.testing.assert_allclose(charged.total - free.total, 1.5 * mask)
    assert charged.best[0] == np.argmin(free.total[0] + 1.5 * mask[0])


def test_the_reversal_cost_breaks_the_forward_back_limit_cycle_of_robots_that_block_each_other() -> None:
    """Without it, some diff-drive episodes end in a period-2 cycle: every step undoes the last."""
    judge = robot_type("diff-drive").rules()
    inst = generate("alternating", 30, 7, "diff-drive", 515158)
    runs = {}
    for cost in (0.0, None):
        nav = build_navigator("vanilla", "diff-drive", 7, goal_tolerance=judge.goal_threshold,
                             **({} if cost is None else {"reversal_cost": cost}))
        runs[cost] = BatchSimulator(nav, "diff-drive", judge).run(inst, seed=0)
    free, default = runs[0.0], runs[None]
    cycling = []
    for e in np.flatnonzero(free.state.outcome == TIMEOUT):
        end = int(free.state.end_step[e])
        last = free.trajectories[e, end - 20:end + 1]
        moving = np.abs(last[1:] - last[:-1]).max() > 0.01
        if moving and np.abs(last[2:] - last[:-2]).max() < 1e-9:
            cycling.append(int(e))
    assert cycling, "no episode fell into the cycle without the cost: this test no longer shows it"
    assert all(default.state.outcome[e] == SUCCESS for e in cycling), (cycling, default.state.outcome[cycling])
    assert np.count_nonzero(default.state.outcome == SUCCESS) >= np.count_nonzero(free.state.outcome == SUCCESS) + 3
