"""Live progress and end-of-session summary of a continuous session, drawn with rich."""

from __future__ import annotations

import threading
import time

import numpy as np
from rich.console import Group
from rich.table import Table
from rich.text import Text

from maru_fleet.messages import FleetSnapshot, Plan
from maru_fleet.session.judge import EpisodeJudge, fleet_positions

KIND = ("crossing", "random")  # a chain P0, -P0, P1, ...: even episodes cross, odd ones are random


class MethodWatch:
    """Which method the agents say they run (from their Plan messages), for honest labels."""

    def __init__(self, bus: object) -> None:
        self._lock = threading.Lock()
        self.methods: dict[int, str] = {}
        bus.subscribe(bus.keys.plan("*"), Plan, self._on_plan)

    def _on_plan(self, plan: Plan, _key: str) -> None:
        with self._lock:
            self.methods[plan.robot_id] = plan.method

    def label(self) -> str:
        with self._lock:
            names = sorted(set(self.methods.values()))
        return ", ".join(names) if names else "waiting for plans"


def progress(judge: EpisodeJudge, snapshot: FleetSnapshot, index: int, total: int, method: str,
             done: list[EpisodeJudge]) -> Group:
    """The live view: one row per robot, the session so far underneath."""
    pos, ok = fleet_positions(snapshot, judge.robot_ids)
    by_id = {r.robot_id: r for r in snapshot.robots}
    title = (f"episode {index + 1}/{total} ({KIND[index % 2]})  t = {judge.elapsed:5.1f} / "
             f"{judge.rules.time_limit:.0f} s  method: {method}")
    table = Table(title=title, title_justify="left", expand=False)
    for column in ("robot", "to goal", "speed", "status"):
        table.add_column(column, justify="right")
    for i, rid in enumerate(judge.robot_ids):
        state = by_id.get(rid)
        speed = f"{np.hypot(state.vx, state.vy):.2f}" if state else "-"
        if judge.reached[i]:
            status = Text(f"reached {judge.reached_at[i]:.1f} s", style="green")
        elif not ok[i]:
            status = Text("lost" if state is None or state.lost else "tipped", style="red")
        else:
            status = Text("driving")
        dist = np.hypot(*(pos[i] - judge.goals[i])) if ok[i] else float("nan")
        table.add_row(str(rid), f"{dist:.2f}", speed, status)
    closest = "-" if not np.isfinite(judge.min_distance) else f"{judge.min_distance:.2f}"
    history = " ".join(_badge(j) for j in done) or "-"
    return Group(table, Text(f"closest approach {closest}   done: {history}"))


def _badge(judge: EpisodeJudge) -> str:
    return {"success": "ok", "collision": "COLLISION", "timeout": "TIMEOUT", "lost": "LOST"}.get(judge.verdict, judge.verdict)


def summary(results: list[EpisodeJudge], method: str, wall_s: float) -> Group:
    """End of session: per episode verdict and times, then the session's figures."""
    table = Table(title=f"session summary ({method})", title_justify="left")
    for column in ("episode", "kind", "verdict", "time s", "closest", "mean extra s"):
        table.add_column(column, justify="right")
    for k, judge in enumerate(results):
        style = "green" if judge.verdict == "success" else "red"
        table.add_row(
            str(k + 1), KIND[k % 2], Text(judge.verdict, style=style), f"{judge.elapsed:.1f}",
            f"{judge.min_distance:.2f}", f"{float(np.mean(judge.extra_times())):.2f}",
        )
    wins = sum(j.verdict == "success" for j in results)
    extra_all = float(np.mean([j.extra_times() for j in results])) if results else float("nan")
    good = [j.extra_times() for j in results if j.verdict == "success"]
    extra_good = f"{float(np.mean(good)):.2f}" if good else "-"
    rules = results[0].rules if results else None
    footer = (
        f"success {wins}/{len(results)}; mean extra time {extra_all:.2f} s over all agents "
        f"(successful episodes only: {extra_good} s); collision below {rules.collision_distance if rules else '-'}, "
        f"goal within {rules.goal_threshold if rules else '-'}; wall time {wall_s:.0f} s"
    )
    return Group(table, Text(footer))


class Throttle:
    """Redraw at most `hz` times a second."""

    def __init__(self, hz: float = 4.0) -> None:
        self.period = 1.0 / hz
        self._last = 0.0

    def ready(self) -> bool:
        now = time.monotonic()
        if now - self._last >= self.period:
            self._last = now
            return True
        return False
