"""`maru replay` on a recording made by a real agent core, with no fleet: exact where it can be.

An AgentCore drives robot 1 through scripted fleet snapshots; its goals, snapshots and plans go
into an MCAP file the way the recorder writes them. Replayed with the same method every decision
matches; where the agent decided on the snapshot before the newest, that is counted as late, not
as a divergence; another method's decisions differ and are listed. (The live check, on a
recorded simulated session, is in test_session_live.py.)
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import typer
from typer.testing import CliRunner

from maru_fleet.agent import AgentSettings, build_core
from maru_fleet.keys import Keys
from maru_fleet.messages import FleetSnapshot, Goal, RobotState
from maru_fleet.recording.writer import McapRecording
from maru_fleet.replay import replay_recording

KEYS = Keys("maru")


def _snapshot(seq: int, t: float, me: tuple[float, float], other: tuple[float, float]) -> FleetSnapshot:
    robots = [
        RobotState(robot_id=1, x=me[0], y=me[1], vx=0.3, vy=0.0, heading=0.0, radius=0.2, age=0.0),
        RobotState(robot_id=2, x=other[0], y=other[1], vx=-0.3, vy=0.0, heading=np.pi, radius=0.2, age=0.0),
    ]
    return FleetSnapshot(t=t, seq=seq, robots=robots)


def record_drive(path: Path, lagged_steps: set[int]) -> int:
    """Robot 1 heads for a robot coming the other way; at `lagged_steps` it decides on the previous snapshot."""
    core = build_core(AgentSettings(robot_id=1, method="vanilla", fleet_size=2))
    goal = Goal(robot_id=1, episode_id=0, x=2.0, y=0.1, t=0.0)
    core.set_goal(goal)
    plans = 0
    with McapRecording(path, KEYS) as recording:
        recording.record(KEYS.goal(1), goal.model_dump_json().encode(), log_ns=1)
        previous = None
        for step in range(40):
            t = 0.1 * step
            snapshot = _snapshot(step, t, (-2.0 + 0.03 * step, 0.0), (2.0 - 0.03 * step, 0.05 * np.sin(step)))
            recording.record(KEYS.fleet_states, snapshot.model_dump_json().encode(), log_ns=10 + 10 * step)
            used = previous if step in lagged_steps and previous is not None else snapshot
            outcome = core.decide(used, t + 0.01, estopped=False)
            if outcome.plan is not None:
                recording.record(KEYS.plan(1), outcome.plan.model_dump_json().encode(), log_ns=15 + 10 * step)
                plans += 1
            previous = snapshot
    return plans


def _cli() -> typer.Typer:
    from deploy.commands import replay_cmd

    app = typer.Typer()
    replay_cmd.register(app)
    app.command("noop")(lambda: None)
    return app


def test_replay_reproduces_every_decision_and_names_the_late_ones(tmp_path: Path) -> None:
    path = tmp_path / "drive.mcap"
    plans = record_drive(path, lagged_steps={7, 19})

    def vanilla(robot_id: int, recorded: str):
        assert recorded == "vanilla"
        return build_core(AgentSettings(robot_id=robot_id, method="vanilla", fleet_size=2))

    report = replay_recording(path, vanilla)
    [row] = report.robots
    assert (row.robot_id, row.compared, row.differing) == (1, plans, 0)
    assert row.late_snapshot <= 2 and plans > 30


def test_replay_command_lists_where_another_method_decides_otherwise(tmp_path: Path) -> None:
    path = tmp_path / "drive.mcap"
    plans = record_drive(path, lagged_steps=set())
    runner = CliRunner()
    same = runner.invoke(_cli(), ["replay", str(path)])
    assert same.exit_code == 0, same.output
    assert f"{plans} decisions replayed, 0 differ" in same.output
    other = runner.invoke(_cli(), ["replay", str(path), "--method", "tmpc", "--show", "3"])
    assert other.exit_code == 1, other.output
    differ = int(re.search(r"(\d+) decisions replayed, (\d+) differ", other.output).group(2))
    listed = re.findall(r"recorded \(([-+.\d]+), ([-+.\d]+)\) replayed \(([-+.\d]+), ([-+.\d]+)\)", other.output)
    assert differ >= 1 and 1 <= len(listed) <= 3
    assert all((a, b) != (c, d) for a, b, c, d in listed)
    missing = runner.invoke(_cli(), ["replay", str(tmp_path / "nothing.mcap")])
    assert missing.exit_code == 2 and "no such recording" in missing.output


def test_a_late_decision_is_not_a_divergence(tmp_path: Path) -> None:
    path = tmp_path / "late.mcap"
    record_drive(path, lagged_steps={31, 33, 35, 37, 39})  # close to the other robot: decisions change fast

    def vanilla(robot_id: int, _recorded: str):
        return build_core(AgentSettings(robot_id=robot_id, method="vanilla", fleet_size=2))

    strict = replay_recording(path, vanilla, lag=0)
    lenient = replay_recording(path, vanilla)
    assert strict.differing >= 1  # on the newest snapshot alone these look like divergences
    assert lenient.differing == 0 and lenient.robots[0].late_snapshot == strict.differing
