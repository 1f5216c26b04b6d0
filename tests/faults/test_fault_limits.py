"""Limits at the edge: wheel bytes never past the limit, impossible jumps, configurations at start."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import typer
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from maru_fleet.drivers.gate import CommandGate, DriverLimits
from maru_fleet.messages import EStop, RobotStatus, WheelCommand
from maru_fleet.pose.estimator import PoseEstimator

ROBOTS = (1, 2, 3)

command = st.builds(
    WheelCommand,
    robot_id=st.sampled_from((1, 2, 3, 4, 16)),
    right=st.integers(-128, 127),
    left=st.integers(-128, 127),
    seq=st.integers(0, 2**40),
    t=st.floats(-5.0, 5.0, allow_nan=False),
)
event = st.one_of(
    st.tuples(st.just("command"), st.sampled_from((1, 2, 3, 4, 16)), command),
    st.tuples(st.just("estop"), st.booleans(), st.none()),
    st.tuples(st.just("due"), st.none(), st.none()),
)


@settings(max_examples=300, deadline=None)
@given(
    max_byte=st.integers(0, 127),
    events=st.lists(st.tuples(event, st.floats(0.0, 0.5, allow_nan=False)), max_size=40),
)
def test_the_gate_never_emits_a_wheel_byte_past_the_configured_limit(max_byte: int, events: list) -> None:
    """Promise: whatever arrives (any bytes, robot, key, seq, time, e-stops, in any order), no
    wheel byte leaves a driver with |byte| > max_byte, and only served robots are ever driven."""
    gate = CommandGate(DriverLimits(max_byte=max_byte), ROBOTS, now=0.0)
    now = 0.0
    out = []
    for (kind, arg, cmd), dt in events:
        now += dt
        if kind == "command":
            wheels = gate.command(arg, cmd.model_copy(update={"t": now + cmd.t * 0.3}), now)
            out.extend([wheels] if wheels is not None else [])
        elif kind == "estop":
            out.extend(gate.estop(EStop(active=arg, source="test", t=now), now))
        else:
            out.extend(gate.due(now))
    out.extend(gate.shutdown())
    assert all(abs(w.right) <= max_byte and abs(w.left) <= max_byte for w in out)
    assert {w.robot_id for w in out} <= set(ROBOTS)


def report(t: float, x_px: int, y_px: int = 0) -> RobotStatus:
    return RobotStatus(robot_id=1, x_px=x_px, y_px=y_px, heading_deg=0, battery_mv=3900,
                       yaw_deg=0.0, pitch_deg=0.0, roll_deg=0.0, t=t)


def test_the_pose_server_rejects_a_physically_impossible_jump() -> None:
    """Promise: one report that would need a robot to travel 30 m in 50 ms is not believed; the
    robot stays where its reports put it and its velocity stays near zero."""
    estimator = PoseEstimator()
    for k in range(10):
        estimator.update(report(0.05 * k, 100))
    estimator.update(report(0.5, 30000))  # 1 px = 1 mm: 30 m away
    state = estimator.state(1, 0.52)
    assert state is not None and math.hypot(state.x - 1.0, state.y) < 0.05, state
    assert math.hypot(state.vx, state.vy) < 0.1, state
    assert estimator.rejected_jumps == 1


def test_the_pose_server_accepts_a_relocation_that_several_reports_confirm() -> None:
    """Promise: a robot really moved (carried by hand, a simulator teleport) is followed once
    three reports agree on its new place, without a velocity spike from the jump."""
    estimator = PoseEstimator()
    for k in range(10):
        estimator.update(report(0.05 * k, 100))
    for k in range(3):
        estimator.update(report(0.5 + 0.05 * k, -150))
    state = estimator.state(1, 0.62)
    assert state is not None and math.hypot(state.x + 1.5, state.y) < 0.05, state
    assert math.hypot(state.vx, state.vy) < 0.1, state


def _app(*modules: str) -> typer.Typer:
    import importlib

    app = typer.Typer()
    app.callback()(lambda: None)
    for name in modules:
        importlib.import_module(name).register(app)
    return app


BAD_LABS = {
    "robots.0.id": "robots: [{id: 0}]\n",
    "rates.control_period": "robots: [{id: 1}]\nrates: {control_period: -1}\n",
    "router": "robots: [{id: 1}]\nrouter: 7447\n",
}
COMMANDS = {
    "driver sim": ("deploy.commands.driver_cmd", ["driver", "sim"]),
    "driver serial": ("deploy.commands.driver_cmd", ["driver", "serial"]),
    "pose": ("deploy.commands.pose_cmd", ["pose"]),
    "agent": ("deploy.commands.agent_cmd", ["agent", "--robot", "1"]),
    "up": ("deploy.commands.up_cmd", ["up"]),
}


@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_process_refuses_a_bad_configuration_at_start_naming_the_field(tmp_path: Path, command: str) -> None:
    """Promise: each process of the fleet checks the lab configuration before it does anything
    and stops with one line naming the field and a non-zero exit, never a traceback."""
    module, argv = COMMANDS[command]
    app = _app(module)
    for field, text in BAD_LABS.items():
        config = tmp_path / "lab.yaml"
        config.write_text(text)
        result = CliRunner().invoke(app, [*argv, "--config", str(config)])
        lines = result.output.strip().splitlines()
        assert result.exit_code == 2, (command, field, result.output)
        assert len(lines) == 1 and field in lines[0] and "lab.yaml" in lines[0], (command, field, result.output)
        assert result.exception is None or isinstance(result.exception, SystemExit)


@pytest.mark.parametrize(
    ("argv", "field"),
    [
        (["driver", "sim", "--max-byte", "300"], "max_byte"),
        (["driver", "sim", "--watchdog-ms", "0"], "watchdog_s"),
        (["driver", "serial", "--port", "/dev/null", "--robots", "0"], "robots"),
    ],
)
def test_driver_limits_are_checked_at_start_naming_the_field(argv: list[str], field: str) -> None:
    result = CliRunner().invoke(_app("deploy.commands.driver_cmd"), argv)
    lines = result.output.strip().splitlines()
    assert result.exit_code == 2 and len(lines) == 1 and field in lines[0], result.output
