"""The sampling MPC Controller: evaluate every candidate for every ego at once, take the argmin.

Weights in ``CostWeights`` are the raw (Optuna-tuned) values of the published code; the
Controller applies its normalisations:
goal / (2 / T)^2 (T the horizon in seconds, 1 s), obstacle / 0.5^2 (on the squared density, walls included),
winding / (0.1 * deg2rad(350))^2. Each term is shifted so its best candidate scores 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from maru_fleet.navigation import costs
from maru_fleet.navigation.prediction import ConstantVelocityPredictor, Predictor
from maru_fleet.navigation.state import EgoBatch, NeighbourBatch, as_complex

if TYPE_CHECKING:
    from maru_fleet.robot_types import RobotType

OBSTACLE_NORM = 1.0 / 0.5**2
WINDING_NORM = 1.0 / (0.1 * np.deg2rad(350.0)) ** 2


class WindingTerm(Protocol):
    """A method's cost on the predicted winding numbers: T-MPC's, or WNumMPC's towards a plan."""

    def cost(
        self,
        windings: np.ndarray,
        nb_weights: np.ndarray,
        valid: np.ndarray,
        targets: np.ndarray | None,
        alphas: np.ndarray | None,
        weight: float,
    ) -> np.ndarray:
        """(B, C) ``weight`` x the term, shifted so each ego's best candidate scores 0, for the
        windings (B, C, M) of every candidate around every neighbour slot."""
        ...


def reversal_mask(ego: EgoBatch, cosines: np.ndarray, moving_speed: float, turn_back: float) -> np.ndarray:
    """(B, C) True where a candidate, of the model's ``travel_cosines`` (C,), turns back on the ego's travel.

    The travel is the observed velocity along the heading (a holonomic heading is its velocity's);
    an ego slower than ``moving_speed`` has none, and a standing candidate (cosine 0) never turns
    back, since ``turn_back`` <= 0.
    """
    along = ego.vel[:, 0] * np.cos(ego.heading) + ego.vel[:, 1] * np.sin(ego.heading)
    travel = np.where(np.abs(along) > moving_speed, np.sign(along), 0.0)
    return travel[:, None] * cosines[None, :] < turn_back


def hold_at_goal(
    traj: np.ndarray, start: np.ndarray, goal: np.ndarray, tolerance: float, reach: np.ndarray | float
) -> np.ndarray:
    """Rolled-out positions (B, H, C) held where each first comes within ``tolerance`` of ``goal`` (B,).

    An ego stops once it is that close to its goal, so its rollout should too: otherwise a
    candidate that reaches the goal is charged for the neighbours beyond it that it would pass
    on the way to its far aim point, and an ego can dither short of its goal, held off by a
    robot parked a metre past it. Egos farther from the goal than ``reach`` (B,) (a bound on how
    far their rollouts travel) plus the tolerance are left as they are without looking at them.
    """
    near = np.flatnonzero(np.abs(start - goal) < reach + tolerance)
    if near.size == 0:
        return traj
    every = near.size == traj.shape[0]  # one ego, as an agent decides: no gather and scatter
    sub = traj if every else traj[near]
    within = np.abs(sub - (goal if every else goal[near])[:, None, None]) < tolerance
    reached = np.logical_or.accumulate(within, axis=1)
    if not reached[:, -1].any():
        return traj
    c = traj.shape[2]
    first = sub[np.arange(near.size)[:, None], within.argmax(axis=1), np.arange(c)]  # (b, C)
    held_near = np.where(reached, first[:, None, :], sub)
    if every:
        return held_near
    held = traj.copy()
    held[near] = held_near
    return held


def goal_norm(horizon_s: float) -> float:
    """1 / (2 / T)^2 with T the horizon in seconds (the published code's normalisation)."""
    return 1.0 / (2.0 / horizon_s) ** 2


class CostWeights(BaseModel):
    """Raw cost weights (before the Controller's normalisations)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    goal: float = Field(ge=0.0)
    obstacle: float = Field(ge=0.0)
    winding: float = Field(default=0.0, ge=0.0)
    boundary: float = Field(default=1.0, ge=0.0)  # multiplies the wall density inside the square


@dataclass(frozen=True)
class Evaluation:
    """Everything one solve computed, for tests, plots and debugging."""

    total: np.ndarray  # (B, C) the three terms, plus the reversal cost where it applies
    goal: np.ndarray  # (B, C) weighted and shifted
    obstacle: np.ndarray  # (B, C)
    winding: np.ndarray  # (B, C)
    best: np.ndarray  # (B,) candidate index (first on ties)
    controls: np.ndarray  # (B, 2)


class Controller:
    """MPC over the robot model's fixed candidate set, with the method's winding term (None: the
    goal and obstacle terms only, Vanilla MPC)."""

    def __init__(
        self,
        robot: RobotType,
        weights: CostWeights,
        winding: WindingTerm | None = None,
        horizon: int = 10,
        dt: float = 0.1,
        table: tuple[float, float, float, float] | None = None,
        predictor: Predictor | None = None,
        stop_within: float | None = None,
        reversal_cost: float = 0.0,
    ) -> None:
        """``stop_within``: rollouts hold still once this close to the goal (None: the published rollout).

        ``reversal_cost`` (0 in the published controller) is added to every candidate that turns
        back on the robot's direction of travel (``reversal_mask``). Without it robots that block
        each other can fall into a limit cycle, each step's best move undoing the last: two marus
        forward-left, then back-right, until the episode times out; holonomic agents in a jam
        reversing at full speed every step while barely moving.
        """
        model = robot.model
        self.model = model
        self.weights = weights
        self.winding = winding
        self.horizon = horizon
        self.dt = dt
        self.table = table
        self.predictor = predictor or ConstantVelocityPredictor()
        self.stop_within = stop_within
        self._horizon_s = horizon * dt
        self.candidates = model.candidates()
        self._rollout = model.prepare(self.candidates, horizon, dt)
        self._goal_w = weights.goal * goal_norm(horizon * dt)
        self._obs_w = weights.obstacle * OBSTACLE_NORM
        self._wind_w = weights.winding * WINDING_NORM
        self._freeze_goal = robot.mpc.freeze_goal
        self.reversal_cost = reversal_cost
        self._travel_cosines = model.travel_cosines(self.candidates) if reversal_cost > 0.0 else None
        self._moving_speed, self._turn_back = robot.mpc.moving_speed, robot.mpc.turn_back

    def travel_bound(self, ego: EgoBatch) -> np.ndarray:
        """(B,) a distance no candidate's rollout goes beyond: the holonomic rollout keeps the
        current velocity and ramps the command in (T |v| + 0.55 T u_max at H = 10), the
        diff-drive one drives at most at its top speed."""
        return self._horizon_s * (np.abs(as_complex(ego.vel)) + self.model.max_speed)

    def evaluate(
        self,
        ego: EgoBatch,
        nb: NeighbourBatch,
        targets: np.ndarray | None = None,
        alphas: np.ndarray | None = None,
    ) -> Evaluation:
        """All cost terms (B, C) and the chosen controls; targets/alphas are (B, M) per nb slot."""
        traj = self._rollout.positions(ego)
        if self.stop_within is not None:
            traj = hold_at_goal(
                traj, as_complex(ego.pos), as_complex(ego.goal), self.stop_within, self.travel_bound(ego)
            )
        predicted = self.predictor.predict(nb, self.horizon, self.dt)  # (B, M, H, 2)
        # (B, H, M): a view when the predictor works step-major, as the constant-velocity one does
        nb_traj = as_complex(predicted.transpose(0, 2, 1, 3))
        ego_pos = as_complex(ego.pos)

        goal = costs.goal_cost(traj, as_complex(ego.goal), ego_pos, self._freeze_goal)
        goal = costs.shift_to_best(goal, self._goal_w)
        nb_weights = costs.neighbour_weights(nb.valid)
        winds = self.winding is not None and self._wind_w > 0.0 and np.count_nonzero(nb.valid) > 0
        density, w = costs.interactions(
            traj,
            nb_traj,
            costs.neighbour_frames(as_complex(nb.vel)),
            nb_weights,
            (ego_pos, as_complex(nb.pos)) if winds else None,
        )
        if self.table is not None and self.weights.boundary > 0.0:
            density += self.weights.boundary * costs.boundary_density(traj, self.table)
        density *= density
        obstacle = costs.shift_to_best(density, self._obs_w)

        total = goal + obstacle
        if w is None:
            winding = np.zeros_like(goal)
        else:
            assert self.winding is not None
            winding = self.winding.cost(w, nb_weights, nb.valid, targets, alphas, self._wind_w)
            total += winding
        if self._travel_cosines is not None:
            turns_back = reversal_mask(ego, self._travel_cosines, self._moving_speed, self._turn_back)
            np.add(total, self.reversal_cost, out=total, where=turns_back)
        best = total.argmin(axis=-1)
        return Evaluation(total, goal, obstacle, winding, best, self._rollout.chosen(ego, best))

    def solve(
        self,
        ego: EgoBatch,
        nb: NeighbourBatch,
        targets: np.ndarray | None = None,
        alphas: np.ndarray | None = None,
    ) -> np.ndarray:
        """Best control (B, 2) per ego: world-frame (ux, uy) holonomic, (v, psi) diff-drive."""
        return self.evaluate(ego, nb, targets, alphas).controls

