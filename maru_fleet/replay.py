"""Offline replay: decide every recorded agent decision again, on exactly what it was made on.

Each Plan names its fleet snapshot (by seq), its goal and the goal's episode, and an agent's
navigator state depends only on the decisions of the current episode (its planning offsets are
seeded by the episode id). So a fresh core given that goal decides on that snapshot at the
plan's fleet time, and with the run's lab file the replayed decision is the recorded one, to
the bit: control, neighbour order, winding targets and weights are all compared. Where they
differ is where to look when a run surprised you: a changed navigator or other weights.

What a replay cannot reproduce, it counts and names instead of comparing:

- a decision whose snapshot is not in the recording (the recorder started late, was killed,
  or dropped it): nothing to decide on;
- with a Planner (wnum), the decisions after one missing from the recording (a plan dropped on
  a congested link, a snapshot missing), up to the next at which the navigator refreshes its
  winding plan: they followed a plan the replay never saw;
- a recording whose plans do not name their snapshots (made before plans did): refused.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from maru_fleet.agent import AgentError, AgentSettings, build_core
from maru_fleet.agent_core import AgentCore, GoalRefused, Outcome
from maru_fleet.config import LabConfig
from maru_fleet.messages import FleetSnapshot, Goal, Plan
from maru_fleet.recording.reader import RecordingReader
from maru_fleet.recording.schemas import schema_name


@dataclass(frozen=True)
class RecordedMethod:
    """The method a robot's recorded decisions were made with."""

    name: str  # registered name
    label: str  # as the recording shows it
    planner_trained: bool | None  # None: the method has no Planner

    @classmethod
    def of(cls, plan: Plan) -> RecordedMethod:
        """A plan's method; one that gives no name is taken by its label."""
        return cls(plan.method_name or plan.method, plan.method, plan.planner_trained)


CoreFactory = Callable[[int, RecordedMethod], AgentCore]  # (robot id, recorded method) -> a fresh core


def lab_cores(lab: LabConfig | None, method: str | None = None, command_latency: float | None = None) -> CoreFactory:
    """Fresh cores as the run's agents built theirs from its lab file (defaults without one) and
    its command latency, deciding with the recorded method or `method`; an untrained Planner only
    where it recorded one."""

    def make(robot_id: int, recorded: RecordedMethod) -> AgentCore:
        settings = AgentSettings.for_lab(lab, robot_id, command_latency, method=method or recorded.name,
                                         allow_untrained=recorded.planner_trained is False or None)
        try:
            return build_core(settings)
        except AgentError as error:
            raise AgentError(f"robot {robot_id}: {error}") from None

    return make


class ReplayError(ValueError):
    """A recording that cannot be replayed; the message says why."""


@dataclass(frozen=True)
class Divergence:
    """One decision where the replayed plan differs from the recorded one."""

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
    """Per robot: decisions compared and how many differ; those that could not be, and why."""

    robot_id: int
    method: str = ""
    compared: int = 0
    differing: int = 0
    max_difference: float = 0.0
    late_snapshot: int = 0  # decided on an older snapshot than the newest recorded before it
    snapshot_missing: int = 0  # its snapshot is not in the recording: not compared
    after_gap: int = 0  # an earlier decision of its episode is not in the recording: not compared
    divergences: list[Divergence] = field(default_factory=list)

    @property
    def not_replayed(self) -> int:
        return self.snapshot_missing + self.after_gap


@dataclass
class ReplayReport:
    robots: list[RobotReplay]
    tolerance: float
    problem: str | None = None  # the recording ends early or is damaged: replayed up to there

    @property
    def compared(self) -> int:
        return sum(r.compared for r in self.robots)

    @property
    def differing(self) -> int:
        return sum(r.differing for r in self.robots)

    @property
    def not_replayed(self) -> int:
        return sum(r.not_replayed for r in self.robots)


class _Snapshots:
    """The recording's fleet snapshots, found by seq (a restarted pose server counts from 0 again)."""

    def __init__(self, snapshots: list[FleetSnapshot]) -> None:
        self.by_seq: dict[int, list[FleetSnapshot]] = {}
        for snapshot in sorted(snapshots, key=lambda s: s.t):
            self.by_seq.setdefault(snapshot.seq, []).append(snapshot)
        self.stamps = np.array(sorted(s.t for s in snapshots))

    def find(self, seq: int, t: float) -> FleetSnapshot | None:
        """The snapshot `seq` nearest before fleet time `t` (else the nearest after it)."""
        same = self.by_seq.get(seq, [])
        before = [s for s in same if s.t <= t]
        return before[-1] if before else (same[0] if same else None)

    def newer_than(self, snapshot: FleetSnapshot, t: float) -> bool:
        """Whether the recording holds a snapshot stamped after `snapshot` and at or before `t`."""
        return bool(np.count_nonzero((self.stamps > snapshot.t) & (self.stamps <= t)))


def replay_recording(
    path: str | os.PathLike[str],
    make_core: CoreFactory,
    tolerance: float = 0.0,
    robots: Iterable[int] | None = None,
    keep: int = 20,
) -> ReplayReport:
    """Replay every recorded decision of `robots` (default: all that planned); keep the first `keep` divergences each."""
    wanted = set(robots) if robots is not None else None
    reader = RecordingReader(path)
    snapshots: list[FleetSnapshot] = []
    plans: list[Plan] = []
    for message in reader.messages(schemas={schema_name(FleetSnapshot), schema_name(Plan)}):
        if isinstance(message.value, FleetSnapshot):
            snapshots.append(message.value)
        elif isinstance(message.value, Plan) and (wanted is None or message.value.robot_id in wanted):
            plans.append(message.value)
    unnamed = sum(p.snapshot_seq is None or p.episode_id is None or p.goal is None for p in plans)
    if unnamed:
        raise ReplayError(
            f"{unnamed} of its {len(plans)} plans do not name the snapshot and goal they were decided on "
            "(recorded by an older maru): replay a recording made by this version"
        )
    index = _Snapshots(snapshots)
    replayers: dict[int, _RobotReplayer] = {}
    for plan in plans:
        if plan.robot_id not in replayers:
            replayers[plan.robot_id] = _RobotReplayer(make_core, plan, keep)
        replayers[plan.robot_id].replay(plan, index, tolerance)
    return ReplayReport([replayers[r].row for r in sorted(replayers)], tolerance, reader.problem)


class _RobotReplayer:
    """One robot's decisions in recorded order, on a core kept in step with the live agent's."""

    def __init__(self, make_core: CoreFactory, first: Plan, keep: int) -> None:
        self.core = make_core(first.robot_id, RecordedMethod.of(first))
        self.lead = self.core.lead  # the lab's, for the plans that predicted
        self.row = RobotReplay(first.robot_id, first.method)
        self.keep = keep

    def replay(self, plan: Plan, index: _Snapshots, tolerance: float) -> None:
        assert plan.snapshot_seq is not None and plan.episode_id is not None and plan.goal is not None
        core, row = self.core, self.row
        goal = Goal(robot_id=plan.robot_id, episode_id=plan.episode_id, x=plan.goal[0], y=plan.goal[1], t=plan.t)
        try:
            core.set_goal(goal)
        except GoalRefused:
            self._differs(plan, None, "goal-refused")
            return
        if plan.step != core.step_count:
            # Decisions of this episode are not in the recording (or the agent restarted and began
            # it afresh): go on once the navigator's state owes nothing to them.
            if not core.navigator.fresh_at(plan.step):
                row.after_gap += 1
                return
            core.navigator.rejoin(plan.step)
            core.step_count = plan.step
        snapshot = index.find(plan.snapshot_seq, plan.t)
        if snapshot is None:
            row.snapshot_missing += 1
            return
        row.compared += 1
        row.late_snapshot += index.newer_than(snapshot, plan.t)
        # A plan that predicted names the commands it used; one that did not is decided without prediction.
        core.lead = self.lead if plan.sent is not None else None
        if core.lead is not None:
            core.own.replace(plan.sent)  # the commands between decisions (turns, stops) are not in the recording
        outcome = core.decide(snapshot, plan.t, estopped=False)
        difference = _plan_difference(plan, outcome)
        if difference > tolerance:
            self._differs(plan, outcome, outcome.reason, difference)

    def _differs(self, plan: Plan, outcome: Outcome | None, reason: str, difference: float = float("inf")) -> None:
        row = self.row
        row.compared += outcome is None
        row.differing += 1
        if np.isfinite(difference):
            row.max_difference = max(row.max_difference, difference)
        if len(row.divergences) < self.keep:
            replayed = None if outcome is None or outcome.plan is None else outcome.plan.control
            row.divergences.append(Divergence(
                robot_id=plan.robot_id, t=plan.t, step=plan.step, episode_id=plan.episode_id,
                recorded=(float(plan.control[0]), float(plan.control[1])),
                replayed=None if replayed is None else (float(replayed[0]), float(replayed[1])),
                reason=reason, snapshot_seq=plan.snapshot_seq,
            ))


def _plan_difference(recorded: Plan, outcome: Outcome) -> float:
    """Largest difference between two plans' controls, targets and weights; inf if they differ in kind."""
    replayed = outcome.plan
    if replayed is None or replayed.neighbours != recorded.neighbours:
        return float("inf")
    parts = [(recorded.control, replayed.control), (recorded.targets, replayed.targets),
             (recorded.weights, replayed.weights)]
    if any(len(a) != len(b) for a, b in parts):
        return float("inf")
    return max((float(np.max(np.abs(np.subtract(a, b)))) for a, b in parts if len(a)), default=0.0)
