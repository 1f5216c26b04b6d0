"""The live path's effects one at a time: the live stack's timing, replayed in one process.

    python3 benchmarks/live_effects.py --episodes 41 --seeds 0 1 2 --effects batch live -j 1

The live stack's parts run here without the bus or process boundaries, on a millisecond
clock: the simulated robots (`sim.physics.MaruPhysics`, stepped every 10 ms), their reports (20 Hz,
each robot at its own phase, through `sim.imperfections` when the driver is imperfect), the
pose server's estimator (`maru_fleet.pose.estimator.PoseEstimator`, one snapshot every 50 ms
at its own phase), one agent core per robot (`maru_fleet.agent_core.AgentCore`, as `maru agent`
builds it, every 100 ms at its own phase) and the session's live judge
(`maru_fleet.session.judge.EpisodeJudge`). Transport on the bus is a fixed delay per hop. With a
camera (`camera_ms`) the pose server's fusion (`maru_fleet.pose.fusion`) takes a robot whose pattern
drops out from camera frames: every robot's true pose with the tracker's measured error
(`benchmarks/bench_tracker.py`), stamped when the frame is taken; the frames are not rendered.

Every effect is a switch (`Effects`), so a run with all of them off is the batch simulator's
episode and a run with all of them on is the live stack's, and in between each effect's share of
the loss is measured on many episodes, without the noise of a loaded machine. The same
episodes go through `maru eval`'s batch simulator for reference.
"""

from __future__ import annotations

import argparse
import heapq
import json
import sys
import time
from dataclasses import asdict, dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from calibration.projector import ProjectorCalibration  # noqa: E402
from calibration.wheels import DEFAULT_WHEELS, WheelModel, wheel_speeds  # noqa: E402
from maru_fleet.agent import AgentSettings, build_core  # noqa: E402
from maru_fleet.messages import FleetSnapshot, Goal, RobotState, RobotStatus  # noqa: E402
from maru_fleet.pose.estimator import PoseEstimator, PoseSettings  # noqa: E402
from maru_fleet.pose.fusion import pattern_and_camera  # noqa: E402
from maru_fleet.results import JudgeRules  # noqa: E402
from maru_fleet.session.judge import EpisodeJudge  # noqa: E402
from sim.batch import episode_offsets  # noqa: E402
from sim.imperfections import (  # noqa: E402
    ImperfectionConfig,
    advance_dropouts,
    draw_wheel_coefficients,
    draw_wheel_imbalance,
    ideal,
    latency_steps,
    observe_pose,
    packets_lost,
    status_intervals,
)
from sim.physics import MaruPhysics  # noqa: E402

PHYSICS_MS = 10
ROBOTS = 7
RULES = JudgeRules(goal_threshold=0.30, collision_distance=0.30, time_limit=30.0, v_max=0.6)
CAMERA_DELAY_MS = 5  # a frame's detection (4.2 ms) and its way to the pose server
CAMERA_SIGMA = (0.0008, float(np.radians(0.5)))  # the tracker's error: 0.09 mm median in position, 0.5 deg


@dataclass(frozen=True)
class Effects:
    """Which parts of the live path are on. The defaults are the live stack's."""

    starts: str = "carry"          # carry: where the last episode stopped; planned: teleported there, facing the goal
    state: str = "snapshot"        # snapshot: the pose server's latest; now: true pose at the decision (age 0)
    velocity: str = "estimator"    # estimator: the pose server's; truth: the true velocity with the pose
    report_ms: int = 50            # robots report every this many ms, each at its own phase
    pose_ms: int = 50              # the pose server's snapshot period (its own phase)
    agent_phase: str = "random"    # random; after-pose: right after a snapshot arrives; same: every agent at 0
    transport_ms: tuple[int, int, int] = (1, 1, 1)  # status, snapshot, wheels
    bytes: str = "int8"            # int8: wheel bytes; exact: the continuous wheel speeds
    imperfect: bool = False        # the simulated driver's imperfections (ImperfectionConfig())
    imp: tuple[tuple[str, object], ...] = ()  # ImperfectionConfig fields overridden
    judge: str = "snapshot"        # snapshot: the live judge on snapshots; truth: on true positions every 100 ms
    offsets: str = "agent"         # agent: each agent's own draw; batch: the batch simulator's per episode
    face: bool = False             # robots turn in place to face their goals before each episode (untimed)
    calibrated: bool = False       # agents know each robot's true wheels (a perfect `maru calibrate wheels`)
    agent: tuple[tuple[str, object], ...] = ()  # AgentSettings fields overridden
    pose: tuple[tuple[str, object], ...] = ()  # PoseSettings fields overridden
    camera_ms: int | None = None   # an overhead camera's frame period (the simulated camera's: 125); None: none


EFFECTS: dict[str, Effects] = {
    "live": Effects(),
    "batch": Effects(starts="planned", state="now", velocity="truth", agent_phase="same", transport_ms=(0, 0, 0),
                     bytes="exact", judge="truth", offsets="batch"),
}


def one_off(base: str, **changes: object) -> Effects:
    return replace(EFFECTS[base], **changes)


@dataclass
class EpisodeOutcome:
    index: int
    outcome: str
    extra_time: float
    start_turn_deg: float  # mean |heading - facing goal| at the start
    decision_age_ms: float
    camera_switches: int = 0  # robots the pose server took from the pattern to the camera


class Emulator:
    """One continuous session of the live stack, emulated on a millisecond clock."""

    def __init__(self, effects: Effects, instances, seed: int, method: str = "wnum") -> None:
        self.fx = effects
        self.inst = instances
        self.seed = seed
        self.rng = np.random.default_rng([seed, 7])
        self.ids = list(range(1, instances.robots + 1))
        n = len(self.ids)
        self.imp = (ImperfectionConfig() if effects.imperfect else ideal()).model_copy(update=dict(effects.imp))
        sim_rng = np.random.default_rng(seed)
        self.physics = MaruPhysics(
            self.ids,
            draw_wheel_coefficients(self.imp, sim_rng, DEFAULT_WHEELS.coeffs, n),
            draw_wheel_imbalance(self.imp, sim_rng, n),
            latency_steps(self.imp, PHYSICS_MS / 1000),
            PHYSICS_MS / 1000,
        )
        self.projector = ProjectorCalibration()
        self.estimator = PoseEstimator(self.projector, PoseSettings(**dict(effects.pose)))
        self.fusion = pattern_and_camera(self.estimator)
        self.cores = {
            rid: build_core(AgentSettings(robot_id=rid, method=method, fleet_size=n, seed=seed, **dict(effects.agent)))
            for rid in self.ids
        }
        if effects.calibrated:
            for i, rid in enumerate(self.ids):
                a, b, c, d = self.physics.coeffs[i]
                self.cores[rid].wheels = WheelModel(robot_id=rid, a=a, b=b, c=c, d=d, imbalance=self.physics.imbalance[i])
        # robots report unsynchronised, each at its own phase (on physics steps, as the driver does)
        self.next_report = PHYSICS_MS * self.rng.integers(0, effects.report_ms // PHYSICS_MS, n)
        self.pose_phase = int(self.rng.integers(0, effects.pose_ms))
        if effects.agent_phase == "random":
            self.agent_phase = self.rng.integers(0, 100, n)
        elif effects.agent_phase == "after-pose":
            self.agent_phase = np.full(n, (self.pose_phase + effects.transport_ms[1] + 1) % 100)
        else:
            self.agent_phase = np.zeros(n, dtype=int)
        self.dropout = np.zeros(n)
        if effects.camera_ms:  # a generator of its own: the same dropouts and losses with and without a camera
            self.camera_rng = np.random.default_rng([seed, 11])
            self.camera_phase = int(self.camera_rng.integers(0, effects.camera_ms))
        self.sources = dict.fromkeys(self.ids, "none")
        self.switches = 0
        self.ms = 0
        self.seq = 0
        self.ages: list[float] = []
        self.vel_history: tuple[list, list] = ([], [])
        self.events: list = []  # (ms, order, seq, kind, payload) in flight on the bus
        self.latest: FleetSnapshot | None = None  # the newest snapshot the agents have received

    # --- the parts -----------------------------------------------------------------------
    def _seen(self, snapshot: FleetSnapshot | None, now: float) -> FleetSnapshot | None:
        """What an agent decides on: the pose server's snapshot, or the true state now (state=now),
        with the estimator's velocities or the true ones."""
        fx = self.fx
        if fx.state == "snapshot" and fx.velocity == "estimator":
            return snapshot
        if fx.state == "now":
            exact = self._exact_snapshot(now, on_grid=fx.judge == "snapshot")
            if fx.velocity == "truth" or snapshot is None:
                return exact
            estimated = {r.robot_id: r for r in snapshot.robots}
            robots = [r.model_copy(update={"vx": estimated[r.robot_id].vx, "vy": estimated[r.robot_id].vy})
                      if r.robot_id in estimated else r for r in exact.robots]
            return exact.model_copy(update={"robots": robots})
        if snapshot is None:
            return None
        # the pose server's poses with the true velocity at the time each pose was measured
        robots = []
        for r in snapshot.robots:
            t = snapshot.t - r.age
            vx, vy = self._velocity_at(r.robot_id, t)
            robots.append(r.model_copy(update={"vx": vx, "vy": vy}))
        return snapshot.model_copy(update={"robots": robots})

    def _velocity_at(self, rid: int, t: float) -> tuple[float, float]:
        times, vels = self.vel_history
        k = max(int(np.searchsorted(times, t, side="right")) - 1, 0)
        v = vels[k][self.physics.index[rid]]
        return float(v[0]), float(v[1])

    def _note_velocity(self, now: float) -> None:
        times, vels = self.vel_history
        _, vel, _, _ = self.physics.snapshot()
        times.append(now)
        vels.append(vel)
        if len(times) > 200:
            del times[:100], vels[:100]

    def _exact_snapshot(self, now: float, on_grid: bool = False) -> FleetSnapshot:
        """A snapshot of the true state at `now` (no reports, no estimator); `on_grid`: positions and
        headings rounded to whole pixels and degrees, as every report is (so that an agent's stop rule
        and the live judge see the same position of a robot at rest)."""
        pos, vel, heading, _ = self.physics.snapshot()
        if on_grid:
            pos = self.projector.px_to_world(np.rint(self.projector.world_to_px(pos)))
            heading = self.projector.heading_to_world(np.rint(self.projector.heading_to_px(heading)))
        robots = [
            RobotState(robot_id=rid, x=float(pos[i, 0]), y=float(pos[i, 1]), vx=float(vel[i, 0]), vy=float(vel[i, 1]),
                       heading=float(heading[i]), radius=0.20, age=0.0)
            for i, rid in enumerate(self.ids)
        ]
        self.seq += 1
        return FleetSnapshot(t=now, seq=self.seq, robots=robots)

    def _reports(self, now_ms: int, events: list) -> None:
        """The simulated driver's reports due at this physics step (as SimDriver._report)."""
        imp, n = self.imp, len(self.ids)
        self.dropout = advance_dropouts(imp, self.rng, self.dropout, PHYSICS_MS / 1000)
        if self.fx.report_ms is None:
            due = np.arange(n)
        else:
            due = np.flatnonzero(now_ms >= self.next_report)
            period = self.fx.report_ms / 1000
            intervals = status_intervals(imp.model_copy(update={"status_hz": 1 / period}), self.rng, due.size)
            self.next_report[due] = np.maximum(self.next_report[due], now_ms - PHYSICS_MS) + np.rint(intervals * 1000)
        if due.size == 0:
            return
        pos, _vel, heading, _ = self.physics.snapshot()
        lost = packets_lost(imp, self.rng, due.size)
        px, deg = observe_pose(imp, self.rng, self.projector.world_to_px(pos[due]), self.projector.heading_to_px(heading[due]))
        px = np.rint(px).astype(int)
        deg = np.rint(deg).astype(int)
        for j, i in enumerate(due):
            if lost[j] or self.dropout[i] > 0:
                continue
            status = RobotStatus(robot_id=self.ids[i], x_px=int(px[j, 0]), y_px=int(px[j, 1]), heading_deg=int(deg[j]),
                                 battery_mv=3900, yaw_deg=0.0, pitch_deg=0.0, roll_deg=0.0, t=now_ms / 1000)
            heapq.heappush(events, (now_ms + self.fx.transport_ms[0], 0, self._next(), "status", status))

    def _frame(self, now: float, ms: int, events: list) -> None:
        """A camera frame: every robot's true pose with the tracker's error, stamped when it is taken."""
        pos, _vel, heading, _ = self.physics.snapshot()
        pos = pos + self.camera_rng.normal(0.0, CAMERA_SIGMA[0], pos.shape)
        heading = heading + self.camera_rng.normal(0.0, CAMERA_SIGMA[1], heading.shape)
        heapq.heappush(events, (ms + CAMERA_DELAY_MS, 0, self._next(), "camera", (now, pos, heading)))

    def _snapshot(self, now: float) -> FleetSnapshot:
        """The pose server's tick; counts the robots it takes from the pattern to the camera."""
        snap = self.fusion.snapshot(now, self._next())
        for rid in self.ids:
            source = self.fusion.source(rid)
            self.switches += source == "camera" and self.sources[rid] == "pattern"
            self.sources[rid] = source
        return snap

    def _next(self) -> int:
        self.seq += 1
        return self.seq

    # --- one episode -------------------------------------------------------------------------
    def run(self) -> list[EpisodeOutcome]:
        inst, fx = self.inst, self.fx
        out = []
        self._place(inst.starts[0], inst.goals[0])
        for k in range(inst.episodes):
            if fx.starts == "planned" and k > 0:
                self._place(inst.starts[k], inst.goals[k])
            if fx.face:
                self._face(k)
            outcome = self._episode(k)
            out.append(outcome)
            if outcome.outcome != "success" and k + 1 < inst.episodes:
                self._place(inst.starts[k + 1], inst.goals[k + 1])  # the session repositions
        return out

    def _place(self, starts: np.ndarray, goals: np.ndarray) -> None:
        heading = np.arctan2(goals[:, 1] - starts[:, 1], goals[:, 0] - starts[:, 0])
        self.physics.set_poses({rid: (float(x), float(y), float(h)) for rid, (x, y), h in zip(self.ids, starts, heading)})
        self.fusion.forget()
        self.events.clear()
        self.latest = None
        for core in self.cores.values():
            core.goal = None
        # a second of standing still, as the session waits after placing (reports fill the history)
        self._advance(1000, None)

    def _face(self, k: int) -> None:
        """The session's face step (Repositioner.face): face goals to every agent, until all face them."""
        from maru_fleet.session.reposition import face_id, facing_errors

        goals = self.inst.goals[k]
        for i, rid in enumerate(self.ids):
            self.cores[rid].set_goal(Goal(robot_id=rid, episode_id=face_id(k), x=float(goals[i, 0]),
                                          y=float(goals[i, 1]), t=self.ms / 1000, face=True))
        for _ in range(60):
            self._advance(50, None)
            if np.all(facing_errors(self.fusion.snapshot(self.ms / 1000, 0), self.ids, goals) < 0.15):
                break

    def _episode(self, k: int) -> EpisodeOutcome:
        goals = self.inst.goals[k]
        now = self.ms / 1000
        offsets = episode_offsets(self.seed, np.array([k]), len(self.ids), self.cores[1].navigator)
        for i, rid in enumerate(self.ids):
            core = self.cores[rid]
            core.set_goal(Goal(robot_id=rid, episode_id=k, x=float(goals[i, 0]), y=float(goals[i, 1]), t=now))
            if self.fx.offsets == "batch" and offsets is not None:
                core.navigator.reset(1, np.random.default_rng([self.seed, rid, k]), offsets=offsets[i:i + 1])
        pos, _v, heading, _ = self.physics.snapshot()
        facing = np.arctan2(goals[:, 1] - pos[:, 1], goals[:, 0] - pos[:, 0])
        turn = float(np.degrees(np.abs((heading - facing + np.pi) % (2 * np.pi) - np.pi)).mean())
        judge = EpisodeJudge(k, self.ids, goals, RULES)
        self.ages = []
        self.switches = 0
        self._advance(int(RULES.time_limit * 1000) + 2000, judge)
        verdict = judge.verdict if judge.done else "timeout"
        return EpisodeOutcome(k, verdict, float(judge.extra_times().mean()), turn,
                              float(np.mean(self.ages) * 1e3) if self.ages else float("nan"), self.switches)

    def _advance(self, duration_ms: int, judge: EpisodeJudge | None) -> None:
        """Run the fleet for `duration_ms` (or until the judge decides)."""
        fx = self.fx
        end = self.ms + duration_ms
        events = self.events
        while self.ms < end:
            ms = self.ms
            now = ms / 1000
            while events and events[0][0] <= ms:
                _, _, _, kind, payload = heapq.heappop(events)
                if kind == "status":
                    self.fusion.report(payload)
                elif kind == "camera":
                    t, pos, heading = payload
                    for i, rid in enumerate(self.ids):
                        self.fusion.camera_seen(rid, t, float(pos[i, 0]), float(pos[i, 1]), float(heading[i]))
                elif kind == "snapshot":
                    self.latest = payload
                    if judge is not None and fx.judge == "snapshot":
                        judge.observe(payload)
                elif kind == "wheels":
                    rid, right, left, t = payload
                    self.physics.command(rid, right, left)
                    self.fusion.command(rid, t, _speed(right, left))
            if ms % PHYSICS_MS == 0:
                self._reports(ms, events)
                if fx.velocity == "truth" and fx.state == "snapshot":
                    self._note_velocity(now)
            if fx.camera_ms and (ms - self.camera_phase) % fx.camera_ms == 0:
                self._frame(now, ms, events)
            if (ms - self.pose_phase) % fx.pose_ms == 0:
                snap = self._snapshot(now)
                heapq.heappush(events, (ms + fx.transport_ms[1], 1, self._next(), "snapshot", snap))
            if fx.judge == "truth" and judge is not None and ms % 100 == 0 and ms % PHYSICS_MS == 0:
                judge.observe(self._exact_snapshot(now))
            if judge is not None and judge.done:
                break
            ticking = [i for i, rid in enumerate(self.ids) if (ms - self.agent_phase[i]) % 100 == 0]
            if ticking:
                seen = self._seen(self.latest, now)
                for i in ticking:
                    self._decide(self.ids[i], seen, now, ms, events)
            if ms % PHYSICS_MS == PHYSICS_MS - 1:
                self.physics.step()
            self.ms = self._next_busy(ms, end)

    def _next_busy(self, ms: int, end: int) -> int:
        """The next millisecond at which anything happens (a report, a physics step, a tick, a delivery)."""
        step = ms + 1
        later = [step + (-step) % PHYSICS_MS, step + (PHYSICS_MS - 1 - step) % PHYSICS_MS,
                 step + (self.pose_phase - step) % self.fx.pose_ms, end]
        later.extend(step + (int(p) - step) % 100 for p in self.agent_phase)
        if self.fx.camera_ms:
            later.append(step + (self.camera_phase - step) % self.fx.camera_ms)
        if self.events:
            later.append(max(self.events[0][0], step))
        return min(later)

    def _decide(self, rid: int, snap: FleetSnapshot | None, now: float, ms: int, events: list) -> None:
        outcome = self.cores[rid].decide(snap, now, False)
        if outcome.reason == "driving":
            self.ages.append(outcome.data_age)
        right, left = float(outcome.wheels.right), float(outcome.wheels.left)
        if self.fx.bytes == "exact" and outcome.plan is not None:
            v, psi = outcome.plan.control
            r, l = wheel_speeds(np.array([v]), np.array([psi]), DEFAULT_WHEELS.coeffs)
            right, left = float(r[0]), float(l[0])
        heapq.heappush(events, (ms + self.fx.transport_ms[2], 2, self._next(), "wheels", (rid, right, left, now)))


@lru_cache(maxsize=65536)
def _speed(right: float, left: float) -> float:
    """Linear speed of wheel bytes by the nominal model, as the pose server's lag correction takes it."""
    v, _ = DEFAULT_WHEELS.to_motion(np.array([right]), np.array([left]))
    return float(v[0])


def run_effects(name: str, fx: Effects, seeds: list[int], episodes: int, method: str) -> list[EpisodeOutcome]:
    from sim.instances import generate

    rows = []
    for seed in seeds:
        inst = generate("alternating", episodes, ROBOTS, "diff-drive", seed)
        for r in Emulator(fx, inst, seed, method).run():
            rows.append(replace(r, index=seed * 100_000 + r.index))
    return rows


def summary(name: str, rows: list[EpisodeOutcome], reference: list[EpisodeOutcome] | None, wall: float) -> str:
    from maru_fleet.report.stats import mcnemar_paired, paired_direction

    ok = sum(r.outcome == "success" for r in rows)
    extra = np.mean([r.extra_time for r in rows])
    text = f"{name:<28} {ok:3d}/{len(rows):<3d} {extra:6.2f} s  turn {np.mean([r.start_turn_deg for r in rows]):5.1f} deg  " \
           f"age {np.nanmean([r.decision_age_ms for r in rows]):5.1f} ms"
    if any(r.camera_switches for r in rows):
        text += f"  to the camera {sum(r.camera_switches for r in rows)} times"
    if reference is not None:
        by = {r.index: r for r in reference}
        pairs = [(r, by[r.index]) for r in rows if r.index in by]
        d = np.array([a.extra_time - b.extra_time for a, b in pairs])
        direction, p = paired_direction([a.extra_time for a, _ in pairs], [b.extra_time for _, b in pairs])
        pm = mcnemar_paired([a.outcome == "success" for a, _ in pairs], [b.outcome == "success" for _, b in pairs])
        both = np.array([a.outcome == "success" and b.outcome == "success" for a, b in pairs])
        text += f" | vs ref {d.mean():+.2f} s (median {np.median(d):+.2f}, both succeeded {d[both].mean():+.2f} in {both.sum()}), " \
                f"{direction} p {p if p is None else round(p, 4)}, McNemar p {pm:.2g}"
    return text + f"  [{wall:.0f} s]"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=41)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--method", default="wnum")
    parser.add_argument("--effects", nargs="+", default=["batch", "live"],
                        help="named effect sets; the first is the reference of the paired tests")
    parser.add_argument("--json", type=Path, default=None, help="write every episode of every effect set here")
    parser.add_argument("--reprint", type=Path, default=None,
                        help="print the summaries of a --json file again (its first effect set the reference); run nothing")
    args = parser.parse_args()
    if args.reprint:
        saved = {k: [EpisodeOutcome(**r) for r in v] for k, v in json.loads(args.reprint.read_text()).items()}
        reference = next(iter(saved))
        for name, rows in saved.items():
            print(summary(name, rows, saved[reference] if name != reference else None, 0.0))
        return 0
    runs: dict[str, list[EpisodeOutcome]] = {}
    for name in args.effects:
        fx = named_effects(name)
        started = time.monotonic()
        runs[name] = run_effects(name, fx, args.seeds, args.episodes, args.method)
        print(summary(name, runs[name], runs.get(args.effects[0]) if name != args.effects[0] else None,
                      time.monotonic() - started), flush=True)
        if args.json:
            args.json.write_text(json.dumps({k: [asdict(r) for r in v] for k, v in runs.items()}, indent=0))
    return 0


def _value(text: str) -> object:
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return {"true": True, "false": False, "none": None}.get(text, text)


def named_effects(name: str) -> Effects:
    """`live`, `batch`, or BASE+field=value,... (`batch+starts=carry`, `live+velocity=truth`,
    `live+transport_ms=1:1:1`, `live+imperfect=true,imp=latency_s:0/packet_loss:0`)."""
    base, _, rest = name.partition("+")
    fx = EFFECTS[base]
    for item in filter(None, rest.split(",")):
        key, _, value = item.partition("=")
        if key in ("imp", "agent", "pose"):
            parsed: object = tuple((k, _value(v)) for k, v in (pair.split(":") for pair in value.split("/")))
        elif key == "transport_ms":
            parsed = tuple(int(v) for v in value.split(":"))
        else:
            parsed = _value(value)
        fx = replace(fx, **{key: parsed})
    return fx


if __name__ == "__main__":
    raise SystemExit(main())
