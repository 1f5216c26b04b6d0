"""Offline replay: feed a recording's fleet snapshots through an agent's decision step again.

For every decision an agent recorded (its Plan messages), the replayed agent gets the same goals
in the same order and the latest snapshot recorded before that plan, decides at the plan's fleet
time, and the two controls are compared. Where they differ is where to look when a run surprised
you: a changed navigator or other weights. A decision that matches only on an older snapshot (the
live agent had not yet received the newest one when it decided) is counted as late, not as a
divergence.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from maru_fleet.agent_core import AgentCore
from maru_fleet.messages import FleetSnapshot, Goal, Plan
from maru_fleet.recording.reader import RecordingReader
from maru_fleet.recording.schemas import schema_name

LAG_SNAPSHOTS = 2  # how many snapshots an agent may lag behind the newest one stamped before its plan
CoreFactory = Callable[[int, str], AgentCore]  # (robot id, recorded method label) -> a fresh core


@dataclass(frozen=True)
class Divergence:
    """One decision where the replayed control differs from the recorded one."""

    robot_id: int
    t: float
    step: int
    episode_id: int | None
    recorded: tuple[float, float]
    replayed: tuple[float, float] | None  # None: the replayed agent would not drive (its reason given)
    reason: str
    snapshot_seq: int | None


@dataclass
class RobotReplay:
    """Per robot: decisions compared, how many differ, the largest difference, the first few."""

    robot_id: int
    method: str = ""
    compared: int = 0
    late_snapshot: int = 0  # matched on an older snapshot than the newest stamped before the plan
    differing: int = 0
    max_difference: float = 0.0
    divergences: list[Divergence] = field(default_factory=list)


@dataclass
class ReplayReport:
    robots: list[RobotReplay]
    tolerance: float
    truncated: bool = False

    @property
    def compared(self) -> int:
        return sum(r.compared for r in self.robots)

    @property
    def differing(self) -> int:
        return sum(r.differing for r in self.robots)


def replay_recording(
    path: str | os.PathLike[str],
    make_core: CoreFactory,
    tolerance: float = 1e-6,
    robots: Iterable[int] | None = None,
    keep: int = 20,
    lag: int = LAG_SNAPSHOTS,
) -> ReplayReport:
    """Replay every recorded decision of `robots` (default: all that planned); keep the first `keep` divergences each.

    Candidates for the snapshot an agent decided on are the newest `lag` + 1 snapshots stamped
    at or before its plan (the recorder may log a snapshot after a plan that used it).
    """
    wanted = set(robots) if robots is not None else None
    snapshots = [m.value for m in RecordingReader(path).messages(schemas={schema_name(FleetSnapshot)})
                 if isinstance(m.value, FleetSnapshot)]
    snapshots.sort(key=lambda s: (s.t, s.seq))
    stamps = np.array([s.t for s in snapshots])
    reader = RecordingReader(path)
    goals: dict[int, list[Goal]] = {}
    cores: dict[int, AgentCore] = {}
    rows: dict[int, RobotReplay] = {}
    for message in reader.messages(schemas={schema_name(Goal), schema_name(Plan)}):
        value = message.value
        if isinstance(value, Goal):
            if wanted is None or value.robot_id in wanted:
                goals.setdefault(value.robot_id, []).append(value)
                if value.robot_id in cores:
                    cores[value.robot_id].set_goal(value)
        elif isinstance(value, Plan) and (wanted is None or value.robot_id in wanted):
            rid = value.robot_id
            if rid not in cores:
                cores[rid] = make_core(rid, value.method)
                rows[rid] = RobotReplay(rid, value.method)
                for goal in goals.get(rid, []):
                    cores[rid].set_goal(goal)
            newest = int(np.searchsorted(stamps, value.t, side="right")) - 1
            candidates = [snapshots[i] for i in range(newest, max(newest - lag, 0) - 1, -1)]
            cores[rid] = _compare(cores[rid], rows[rid], value, candidates or [None], tolerance, keep)
    return ReplayReport([rows[r] for r in sorted(rows)], tolerance, reader.truncated)


def _control(outcome: object) -> tuple[float, float] | None:
    plan = outcome.plan
    return None if plan is None else (float(plan.control[0]), float(plan.control[1]))


def _difference(recorded: tuple[float, float], replayed: tuple[float, float] | None) -> float:
    return np.inf if replayed is None else float(np.max(np.abs(np.subtract(recorded, replayed))))


def _compare(core: AgentCore, row: RobotReplay, plan: Plan, candidates: list[FleetSnapshot | None],
             tolerance: float, keep: int) -> AgentCore:
    """Decide on the newest candidate snapshot, else an older one; returns the core to go on with."""
    recorded = (float(plan.control[0]), float(plan.control[1]))
    row.compared += 1
    first: tuple[AgentCore, object] | None = None
    for age, snapshot in enumerate(candidates):
        trial = copy.deepcopy(core)
        outcome = trial.decide(snapshot, plan.t, estopped=False)
        first = first or (trial, outcome)
        if _difference(recorded, _control(outcome)) <= tolerance:
            row.late_snapshot += age > 0
            return trial
    core, outcome = first
    replayed = _control(outcome)
    difference = _difference(recorded, replayed)
    snapshot = candidates[0]
    row.differing += 1
    if np.isfinite(difference):
        row.max_difference = max(row.max_difference, difference)
    if len(row.divergences) < keep:
        row.divergences.append(Divergence(
            robot_id=plan.robot_id, t=plan.t, step=plan.step,
            episode_id=core.goal.episode_id if core.goal is not None else None,
            recorded=recorded, replayed=replayed, reason=outcome.reason,
            snapshot_seq=None if snapshot is None else snapshot.seq,
        ))
    return core
