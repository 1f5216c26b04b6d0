"""The fleet clock attacked or confused: strangers' clocks, forged jumps, a second driver, a stall.

The fleet has one clock authority, the simulated driver, known by its liveliness token; every
other Clock is refused with one log line per process, and deadlines that guard a real robot run
on the local monotonic clock. Each test injects into real processes on a private router.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml
import zenoh

from bus_helpers import Feeder, free_port, wait_until
from deploy.launcher import command_argv
from deploy.sim_fleet import FleetHandle, moving, sim_fleet_lab
from deploy.sim_fleet_faults import position
from faults.fault_figures import FAULT_LAB, LOAD_MARGIN_S, PERIOD_S, record
from firmware_protocol.fake_cradle import FakeCradle
from maru_fleet.bus import Bus, BusConfig, BusError
from maru_fleet.clock import STALL_S
from maru_fleet.keys import Keys
from maru_fleet.messages import Clock, FleetSnapshot, Goal, WheelCommand

pytestmark = pytest.mark.timeout(150)

LANES = np.array([[-1.0, -1.0], [0.0, -1.0], [1.0, -1.0]])
UP = LANES * [1, -1]
FOLLOWERS = ("pose", "agent-1", "agent-2", "agent-3")  # every child that follows the fleet clock
# Snapshots come every 0.05 s: a longer gap says the fleet stalled (that a clock was refused, the
# log lines and the episode say). Under the suite's load the test's own subscriber has paused 0.68 s.
SNAPSHOT_GAP_S = STALL_S + 3 * LOAD_MARGIN_S


def stranger(stack: FleetHandle) -> zenoh.Session:
    """A session of someone else on the fleet's router, outside the fleet's Bus, once the fleet's
    subscriptions have reached it (a put from a session just opened can miss some of them)."""
    session = zenoh.open(BusConfig(prefix=stack.lab.prefix, connect=(stack.fleet.endpoint,)).to_zenoh())
    time.sleep(1.0)
    return session


def put_clock(session: zenoh.Session, stack: FleetHandle, clock: Clock) -> None:
    session.put(stack.fleet.bus.keys.clock, clock.model_dump_json().encode(), congestion_control=zenoh.CongestionControl.BLOCK)


def refusal_lines(stack: FleetHandle, child: str, source: str, why: str = "") -> list[str]:
    marker = f"refused a fleet clock from {source} "
    return [line for line in (stack.log_dir / f"{child}.log").read_text().splitlines() if marker in line and why in line]


class SnapshotTimes:
    """Arrival times (monotonic) of the fleet snapshots, to see whether they keep coming."""

    def __init__(self, bus: Bus) -> None:
        self._times: list[float] = []
        self._lock = threading.Lock()
        self.subscription = bus.subscribe(bus.keys.fleet_states, FleetSnapshot, self._on)

    def _on(self, _snapshot: FleetSnapshot, _key: str) -> None:
        with self._lock:
            self._times.append(time.monotonic())

    def rate(self, window: float = 1.0) -> float:
        now = time.monotonic()
        with self._lock:
            return sum(1 for t in self._times if t > now - window) / window

    def longest_gap(self, since: float) -> float:
        with self._lock:
            times = [t for t in self._times if t >= since] + [time.monotonic()]
        return max(b - a for a, b in zip(times, times[1:]))


def test_a_strangers_clock_1000_s_back_moves_no_deadline_on_the_hardware_path(hw_stack: FleetHandle) -> None:
    """Promise: behind the fake cradle (the real serial driver in the loop), one Clock 1000 s in
    the past from a stranger is refused by every process with one log line; the robot it caught
    driving stops at its goal instead of driving on with its last wheel command."""
    stack = hw_stack
    stack.ready()
    places = np.array([[-1.0, 1.0], [0.5, -1.0], [1.5, -1.0]])
    goals = places + [[-2.0, 0.0], [0.0, 0.0], [0.0, 0.0]]  # robot 1 towards x = -3; the others stay
    stack.place(places, facing=places + [[-1.0, 0.0], [0.0, 1.0], [0.0, 1.0]])
    goal = goals[0]
    before = stack.restart_counts()
    session = stranger(stack)
    try:
        bus = stack.fleet.bus
        for rid, (x, y) in zip(stack.lab.robot_ids, goals):
            bus.publish(bus.keys.goal(rid), Goal(robot_id=rid, episode_id=16001, x=x, y=y, t=stack.now()))
        wait_until(lambda: 1 in moving(stack.truth()), 20.0, "robot 1 driving towards its goal")
        time.sleep(0.8)
        put_clock(session, stack, Clock(t=time.time() - 1000.0, speed=1.0))
        t_forged = stack.now()

        def stood_still() -> bool:
            truth = stack.truth()
            recent = stack.truth_since(truth.t - 1.0)
            return truth.t > t_forged + 1.0 and not any(1 in moving(s) for s in recent)

        def off_course() -> bool:
            return position(stack.truth(), 1)[0] < goal[0] - 1.0

        wait_until(lambda: stood_still() or off_course(), 20.0, "robot 1 standing still or driving past its goal")
    finally:
        session.close()
    xs = [next(r.x for r in s.robots if r.robot_id == 1) for s in stack.truth_since(t_forged)]
    overshoot = max(0.0, goal[0] - min(xs))
    assert overshoot < 0.35, f"robot 1 drove on to x = {min(xs):.2f}, past its goal at {goal[0]:.2f}"
    end = position(stack.truth(), 1)
    assert np.hypot(*(end - goal)) < 0.35, f"robot 1 stopped at {end}, not at its goal {goal}"
    for child in (*FOLLOWERS, "driver"):
        lines = refusal_lines(stack, child, "an unnamed sender", "holds no clock-authority token")
        assert len(lines) == 1, f"{child}: {lines}"
    assert stack.restart_counts() == before
    record("one Clock 1000 s back (hw path)", "robot 1 past its goal / at its goal", f"{overshoot:.2f} / {np.hypot(*(end - goal)):.2f} units")
    record("one Clock 1000 s back (hw path)", "refusal lines per process", "1")


def test_a_second_driver_refuses_to_start_naming_the_first(hw_stack: FleetHandle) -> None:
    """Promise: `maru driver sim --speed 2` started by mistake on a lab's router, for robots that
    the serial driver serves, refuses to start and names that driver; for a robot nobody serves
    it refuses too, naming the fleet's clock authority; the fleet runs on untouched."""
    stack = hw_stack
    stack.ready()
    before = stack.restart_counts()
    pids = stack.pids()
    serial_pid, sim_pid = pids["driver"], pids["sim-cradle"]
    snapshots = SnapshotTimes(stack.fleet.bus)
    started = time.monotonic()
    outcomes = []
    for extra in ([], ["--robots", "9"]):
        argv = command_argv("deploy.commands.driver_cmd", "driver", "sim", "--speed", "2", "--config", str(stack.fleet.lab_file),
                            "--connect", stack.fleet.endpoint, *extra)
        began = time.monotonic()
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            out, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
            raise AssertionError(f"a second driver {extra} ran for 30 s instead of refusing to start") from None
        outcomes.append((proc.returncode, err, time.monotonic() - began))
    (served_code, served_err, served_s), (clock_code, clock_err, _clock_s) = outcomes
    errors = [line for line in served_err.splitlines() if line.startswith("error: ")]
    assert served_code == 2 and len(errors) == 1 and "Traceback" not in served_err, served_err
    assert "serial-" in errors[0] and f"-{serial_pid}" in errors[0] and "already served" in errors[0], errors
    errors = [line for line in clock_err.splitlines() if line.startswith("error: ")]
    assert clock_code == 2 and len(errors) == 1, clock_err
    assert "already kept by sim-" in errors[0] and f"-{sim_pid}" in errors[0], errors
    assert snapshots.longest_gap(started) < SNAPSHOT_GAP_S, "the fleet's snapshots stopped while the second driver tried"
    assert stack.restart_counts() == before
    stack.ready()
    record("second maru driver sim on the lab", "refused, naming the serial driver, after", f"{served_s:.1f} s")


def test_a_clock_1000_s_ahead_leaves_the_simulated_fleet_running(sim_stack: FleetHandle) -> None:
    """Promise: on the plain simulated stack, a Clock 1000 s ahead from a stranger, and one under
    the simulated driver's own name, are refused with one log line per process; snapshots keep
    coming and the next episode succeeds, with nothing restarted."""
    stack = sim_stack
    stack.ready()
    before = stack.restart_counts()
    snapshots = SnapshotTimes(stack.fleet.bus)
    session = stranger(stack)
    sent = time.monotonic()
    try:
        put_clock(session, stack, Clock(t=time.time() + 1000.0, speed=1.0))
        time.sleep(1.5)
        rate = snapshots.rate(1.0)
        assert rate >= 10, f"{rate:.0f} snapshots a second after a stranger's clock"
        (authority_key,) = stack.fleet.bus.alive_now(stack.fleet.bus.keys.clock_authority("*"))
        authority = authority_key.rsplit("/", 1)[-1]  # the token is public: anyone can forge the name
        put_clock(session, stack, Clock(t=time.time() + 1000.0, speed=1.0, source=authority))
        time.sleep(1.5)
        assert snapshots.rate(1.0) >= 10, "snapshots stopped after a clock forged under the authority's name"
    finally:
        session.close()
    stack.place(LANES, facing=UP)
    result = stack.run_episode(None, UP)
    assert result.outcome == "success", (result.outcome, result.time)
    assert snapshots.longest_gap(sent) < SNAPSHOT_GAP_S
    for child in FOLLOWERS:
        assert len(refusal_lines(stack, child, "an unnamed sender")) == 1, child
        assert len(refusal_lines(stack, child, authority, "no later clock of the authority")) == 1, child
    assert stack.restart_counts() == before
    record("one Clock 1000 s ahead (sim stack)", "snapshots a second after it", f"{rate:.0f}")


class Authority(Feeder):
    """The test as the fleet's clock authority: its token, and Clocks at 50 Hz until stopped."""

    period = 0.02

    def __init__(self, bus: Bus, name: str) -> None:
        super().__init__()
        self.bus, self.name = bus, name
        self.token = bus.token_at(bus.keys.clock_authority(name))
        self.publisher = bus.publisher(bus.keys.clock, Clock, express=True)

    def tick(self) -> None:
        self.publisher.put(Clock(t=time.time(), speed=1.0, source=self.name))


def test_the_serial_drivers_watchdog_runs_on_its_own_clock_when_the_fleet_clock_stalls(tmp_path: Path) -> None:
    """Promise: the serial driver's watchdog stops a robot 0.3 s after its last command even when
    the fleet clock it stamps reports on has stalled (its authority fell silent mid-drive)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    lab = sim_fleet_lab(**{**FAULT_LAB, "robots": 1}, fake_cradle=True).model_copy(update={"router": endpoint})
    lab_file = tmp_path / "lab.yaml"
    lab_file.write_text(yaml.safe_dump(lab.model_dump(mode="json")))
    wheels: list[tuple[float, int, int]] = []
    with Bus(BusConfig.router(listen=(endpoint,), prefix=lab.prefix)) as bus, FakeCradle((1,), status_hz=None) as cradle:
        cradle.on_wheels(lambda _rid, right, left, _flag=None: wheels.append((time.monotonic(), right, left)))
        authority = Authority(bus, "test-sim")
        argv = command_argv("deploy.commands.driver_cmd", "driver", "serial", "--port", cradle.port, "--config",
                            str(lab_file), "--connect", endpoint)
        driver = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            with authority:
                wait_until(lambda: any(r == 0 for _t, r, _l in wheels), 60.0, "the driver's first stop of robot 1")
                publisher = bus.publisher(bus.keys.wheels(1), WheelCommand, express=True)
                for seq in range(10):
                    publisher.put(WheelCommand(robot_id=1, right=40, left=40, seq=seq, t=time.time(), sender="test"))
                    time.sleep(PERIOD_S)
                wait_until(lambda: wheels and wheels[-1][1:] == (40, 40), 5.0, "robot 1 driving")
            silent = time.monotonic()  # no clock and no command from here on
            stopped = wait_until(lambda: next((t for t, r, lf in wheels if t > silent and (r, lf) == (0, 0)), None),
                                 5.0, "the watchdog's stop of robot 1")
        finally:
            driver.send_signal(signal.SIGTERM)
            out, _ = driver.communicate(timeout=20)
    took = stopped - silent
    assert took <= 0.3 + LOAD_MARGIN_S, f"robot 1 kept its wheel command {took:.2f} s after its last one"
    assert "serial driver on" in out, out[-2000:]
    record("fleet clock stalls mid-drive (serial)", "watchdog stop after the last command", f"{took:.2f} s")


@pytest.fixture(scope="module")
def fast_stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FleetHandle]:
    """A simulated fleet at twice real time: its driver publishes the fleet clock."""
    with FleetHandle(sim_fleet_lab(**{**FAULT_LAB, "speed": 2.0}), tmp_path_factory.mktemp("fast-stack")) as stack:
        yield stack


def test_jumps_under_the_authoritys_name_are_refused(fast_stack: FleetHandle) -> None:
    """Promise: with the simulated driver keeping a 2x clock, Clocks forged under its name 1000 s
    back and 1000 s ahead are refused with one log line each per process; the episode succeeds."""
    stack = fast_stack
    stack.ready()
    before = stack.restart_counts()
    authority = wait_until(lambda: stack.fleet.clock.authority, 20.0, "the test's clock following the simulated driver")
    assert authority.startswith("sim-")
    stack.place(LANES, facing=UP)
    snapshots = SnapshotTimes(stack.fleet.bus)
    session = stranger(stack)
    sent: list[float] = []

    def forge(judge, _snapshot) -> None:
        if not sent and judge.elapsed > 1.0:
            now = stack.now()
            put_clock(session, stack, Clock(t=now - 1000.0, speed=2.0, source=authority))
            put_clock(session, stack, Clock(t=now + 1000.0, speed=2.0, source=authority))
            sent.append(time.monotonic())

    try:
        result = stack.run_episode(None, UP, on_progress=forge)
    finally:
        session.close()
    assert sent and result.outcome == "success", (result.outcome, result.time)
    gap = snapshots.longest_gap(sent[0])
    assert gap < SNAPSHOT_GAP_S, f"snapshots stopped for {gap:.2f} s after the forged clocks"
    for child in FOLLOWERS:
        assert len(refusal_lines(stack, child, authority, "goes back")) == 1, child
        assert len(refusal_lines(stack, child, authority, "ahead of the authority's pace")) == 1, child
    assert stack.restart_counts() == before
    record("Clocks +-1000 s under the sim's name", "longest snapshot gap after them", f"{gap:.2f} s")


@pytest.mark.parametrize("hang_s", [0.7, 2.5], ids=["stall", "authority-lost"])
def test_a_stalled_clock_stops_every_robot_and_the_fleet_comes_back(fast_stack: FleetHandle, hang_s: float) -> None:
    """Promise: when the clock authority falls silent mid-episode (its process hangs: 0.7 s, past
    the stall limit; 2.5 s, past the bus lease, so its token goes too), every agent holds its
    robot at zero within the stall limit (0.3 s) and a control period; once the authority runs
    again the fleet drives on by itself: the episode succeeds (after 2.5 s without reports its
    robots count as lost, so then the next one must succeed)."""
    stack = fast_stack
    stack.ready()
    before = stack.restart_counts()
    stack.place(UP, facing=LANES)
    commands: list[tuple[float, WheelCommand]] = []
    bus = stack.fleet.bus
    subscription = bus.subscribe(bus.keys.wheels("*"), WheelCommand, lambda c, _k: commands.append((time.monotonic(), c)))
    marks: dict[str, float] = {}
    pid = stack.pids()["driver"]

    def resume() -> None:
        os.kill(pid, signal.SIGCONT)
        marks["resumed"] = time.monotonic()

    def driving_since(start: float) -> set[int]:
        return {c.robot_id for t, c in list(commands) if t > start and (c.right, c.left) != (0, 0)}

    def hang(judge, _snapshot) -> None:  # once every robot drives (a loaded host can hold one back a moment)
        if "hung" not in marks and judge.elapsed > 1.0 and driving_since(time.monotonic() - 0.3) == {1, 2, 3}:
            os.kill(pid, signal.SIGSTOP)
            marks["hung"] = time.monotonic()
            threading.Timer(hang_s, resume).start()

    try:
        result = stack.run_episode(None, LANES, on_progress=hang)
    finally:
        subscription.undeclare()
    assert result.outcome == "success" or (hang_s > 1.0 and result.outcome == "lost"), (result.outcome, result.time)
    assert "hung" in marks, f"robots 1-3 were never all driving at once in the episode ({result.outcome})"
    hung, resumed = marks["hung"], marks["resumed"]
    held = {}
    for rid in (1, 2, 3):
        zero = next((t for t, c in commands if c.robot_id == rid and hung < t < resumed and (c.right, c.left) == (0, 0)), None)
        assert zero is not None, f"agent {rid} did not stop its robot while the fleet clock stood still"
        held[rid] = zero - hung
        assert not any(c.robot_id == rid and (c.right, c.left) != (0, 0) for t, c in commands if zero < t < resumed)
    assert max(held.values()) <= STALL_S + PERIOD_S + LOAD_MARGIN_S, held
    if result.outcome != "success":
        stack.ready()
        again = stack.run_episode(None, UP)
        assert again.outcome == "success", (again.outcome, again.time)
    assert stack.restart_counts() == before
    record(f"clock authority hangs {hang_s} s (2x sim)", "every agent holds zero after", f"{max(held.values()):.2f} s")


def secure_router(out, stop, lab, port: int) -> None:
    """A secure router whose roles name `driver` the clock host (the security config's `clock`)."""
    from deploy.commands import router_cmd
    from maru_fleet.bus.security import secured
    from test_security import router_endpoint

    security = lab.router().model_copy(update={"clock": "driver"})
    config = secured(BusConfig.router(listen=(router_endpoint(lab, port),)), security)
    out.put("ready")
    router_cmd.serve(config, stop)


def opened(config: BusConfig) -> Bus | None:
    """The bus, or None while the router it joins is not listening yet."""
    try:
        return Bus(config)
    except BusError:
        return None


def test_in_a_secure_lab_only_the_clock_host_keeps_the_fleet_clock(tmp_path: Path) -> None:
    """Promise: through a secure router only the identity named `clock` may publish the fleet clock
    and hold a clock-authority token; another fleet host's are dropped at the router."""
    from bus_helpers import BusProcess
    from test_security import client, make_lab

    lab, port = make_lab(tmp_path / "secrets", tls=False), free_port()
    with BusProcess(secure_router, lab, port) as router:
        assert router.get() == "ready"
        buses = {name: wait_until(lambda name=name: opened(client(lab, port, name)), 20.0, f"{name} joining")
                 for name in ("operator", "agents", "driver")}
        try:
            watcher = buses["operator"]
            heard: list[str] = []
            tokens: list[str] = []
            watcher.subscribe(watcher.keys.clock, Clock, lambda clock, _key: heard.append(clock.source))
            watcher.watch_liveliness(watcher.keys.clock_authority("*"), lambda key, alive: alive and tokens.append(key))
            time.sleep(0.5)
            for name in ("agents", "driver"):
                bus = buses[name]
                bus.token_at(bus.keys.clock_authority(name))
                for _ in range(5):
                    bus.publish(bus.keys.clock, Clock(t=time.time(), speed=2.0, source=name))
                    time.sleep(0.02)
            wait_until(lambda: "driver" in heard and tokens, 10.0, "the clock host's clocks and token")
            time.sleep(0.5)  # what else would arrive has had its time
        finally:
            for bus in buses.values():
                bus.close()
    assert set(heard) == {"driver"} and tokens == [Keys().clock_authority("driver")], (heard, tokens)
