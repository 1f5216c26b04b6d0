"""The simulated driver over real Zenoh: topics, physics through the gate, clock, teleports."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from calibration.wheels import DEFAULT_WHEELS
from deploy.loopback_bus import LoopbackNetwork
from driver_helpers import drive, wait_for
from maru_fleet.clock import FleetClock, fleet_clock
from maru_fleet.messages import Clock, EStop, RobotStatus
from sim.imperfections import ImperfectionConfig, ideal
from sim.sim_driver import SimDriver, SimDriverConfig, circle_poses
from sim.sim_topics import SimPose, SimTeleport, SimTruth, teleport_key, truth_key


class Recorder:
    def __init__(self) -> None:
        self.items: list = []
        self.lock = threading.Lock()

    def __call__(self, model, key) -> None:
        with self.lock:
            self.items.append(model)

    def snapshot(self) -> list:
        with self.lock:
            return list(self.items)


def test_config_defaults_and_checks() -> None:
    assert SimDriverConfig().imperfections == ImperfectionConfig()
    with pytest.raises(ValueError, match="not simulated"):
        SimDriverConfig(robots=(1, 2), poses={3: (0.0, 0.0, 0.0)})
    with pytest.raises(ValueError, match="unique"):
        SimDriverConfig(robots=(1, 1))
    poses = circle_poses([1, 2, 3, 4])
    assert np.allclose([np.hypot(x, y) for x, y, _ in poses.values()], 1.5)
    x, y, heading = poses[1]
    assert (np.cos(heading), np.sin(heading)) == pytest.approx((-1.0, 0.0), abs=1e-9)  # faces the centre


def test_wheel_commands_move_the_robot_at_speed_and_the_clock_follows() -> None:
    config = SimDriverConfig(robots=(1, 2), poses={1: (0.0, 0.0, 0.0), 2: (1.0, 0.0, 0.0)}, speed=4.0,
                             imperfections=ideal(), seed=1)
    right, left = DEFAULT_WHEELS.to_bytes(0.3, 0.0)
    with LoopbackNetwork() as peer:
        sim_bus, test_bus = peer(), peer()
        truth, statuses, clocks = Recorder(), Recorder(), Recorder()
        test_bus.subscribe(truth_key(test_bus.keys), SimTruth, truth)
        test_bus.subscribe(test_bus.keys.status("*"), RobotStatus, statuses)
        test_bus.subscribe(test_bus.keys.clock, Clock, clocks)
        agent_clock = FleetClock()
        agent_clock.follow(test_bus)
        with SimDriver(config, sim_bus):
            assert agent_clock.wait_following(5.0), "no Clock from the simulated driver"
            stop = threading.Event()
            start_t = agent_clock.now()
            drive(test_bus, agent_clock, 1, int(right), int(left), stop)
            wait_for(lambda: agent_clock.now() > start_t + 2.0, 10, "two simulated seconds")
            stop.set()
            moving = [s for s in truth.snapshot() if s.robots[0].v > 0]
    assert clocks.snapshot() and all(c.speed == 4.0 for c in clocks.snapshot())
    assert moving, "robot 1 never moved"
    v_expected, _ = DEFAULT_WHEELS.to_motion(right, left)
    last = moving[-1]
    r1, r2 = last.robots
    assert r1.v == pytest.approx(float(v_expected))
    assert r1.y == pytest.approx(0.0, abs=1e-9) and r1.x > 0.4  # straight along +x
    assert r2.x == pytest.approx(1.0) and r2.v == 0.0  # never commanded
    # Reports: integer pixels at 100 px per unit, degrees, stamped on the simulation clock.
    reports = [s for s in statuses.snapshot() if s.robot_id == 1]
    assert len(reports) > 20
    near = min(reports, key=lambda s: abs(s.t - last.t))
    assert near.x_px == pytest.approx(100 * r1.x, abs=10) and near.heading_deg == 0
    assert all(s.t > start_t - 1.0 for s in reports[-5:])


def test_quantised_reports_with_default_imperfections() -> None:
    config = SimDriverConfig(robots=(4,), poses={4: (0.123, -0.456, np.deg2rad(30.4))}, speed=5.0, seed=3)
    with LoopbackNetwork() as peer:
        sim_bus, test_bus = peer(), peer()
        statuses = Recorder()
        test_bus.subscribe(test_bus.keys.status(4), RobotStatus, statuses)
        with SimDriver(config, sim_bus) as sim:
            wait_for(lambda: len(statuses.snapshot()) >= 40, 15, "40 status reports")
            steps = sim.physics.steps
    reports = statuses.snapshot()
    xs = np.array([s.x_px for s in reports])
    headings = np.array([s.heading_deg for s in reports])
    assert np.all(np.abs(xs - 12.3) <= 4) and np.all(np.abs(headings - 30) <= 5)
    assert len(set(xs.tolist())) > 1  # noise, then rounding to whole pixels
    expected = steps * 0.01 * 20.0  # nominal 20 Hz over the simulated time
    assert len(reports) < expected  # some lost or dropped, never more than the rate


def test_watchdog_estop_and_teleport_through_the_bus() -> None:
    config = SimDriverConfig(robots=(1,), poses={1: (0.0, 0.0, 0.0)}, speed=4.0, imperfections=ideal())
    with LoopbackNetwork() as peer:
        sim_bus, test_bus = peer(), peer()
        latest = test_bus.latest(truth_key(test_bus.keys), SimTruth)
        clock = FleetClock()
        clock.follow(test_bus)
        with SimDriver(config, sim_bus):
            assert clock.wait_following(5.0)
            stop = threading.Event()
            drive(test_bus, clock, 1, 20, 20, stop)
            wait_for(lambda: latest.get() is not None and latest.get().robots[0].v > 0, 10, "robot moving")
            stop.set()  # the agent goes silent: the watchdog stops the robot
            wait_for(lambda: latest.get().robots[0].v == 0.0, 10, "watchdog stop")
            stopped_x = latest.get().robots[0].x
            # E-stop blocks fresh commands until released.
            test_bus.publish(test_bus.keys.estop, EStop(active=True, source="test", t=clock.now()))
            clock.sleep(0.2)
            stop = threading.Event()
            drive(test_bus, clock, 1, 20, 20, stop)
            clock.sleep(0.5)
            assert latest.get().robots[0].v == 0.0 and latest.get().robots[0].x == pytest.approx(stopped_x)
            test_bus.publish(test_bus.keys.estop_release, EStop(active=False, source="test", t=clock.now()))
            wait_for(lambda: latest.get().robots[0].v > 0, 10, "driving again after release")
            stop.set()
            test_bus.publish(teleport_key(test_bus.keys), SimTeleport(poses=[SimPose(robot_id=1, x=-2.0, y=1.0, heading=1.0)], t=clock.now()))
            wait_for(lambda: latest.get().robots[0].x == pytest.approx(-2.0), 10, "teleport")
            assert latest.get().robots[0].heading == pytest.approx(1.0)


def test_the_serial_driver_drives_simulated_robots_through_the_fake_cradle() -> None:
    from firmware_protocol.fake_cradle import FakeCradle
    from maru_fleet.drivers.serial_driver import SerialDriver, SerialDriverConfig

    config = SimDriverConfig(robots=(2, 3), poses={2: (0.0, 0.0, 0.0), 3: (0.0, 1.0, 0.0)}, speed=3.0,
                             imperfections=ideal())
    right, left = DEFAULT_WHEELS.to_bytes(0.0, 1.5)
    with LoopbackNetwork() as peer, FakeCradle((2, 3), status_hz=None) as cradle:
        sim_bus, serial_bus, test_bus = peer(), peer(), peer()
        statuses = Recorder()
        test_bus.subscribe(test_bus.keys.status("*"), RobotStatus, statuses)
        latest = test_bus.latest(truth_key(test_bus.keys), SimTruth)
        clock = FleetClock()
        clock.follow(test_bus)
        with SimDriver(config, sim_bus, cradle=cradle) as sim:
            assert clock.wait_following(5.0)
            serial_clock = fleet_clock(serial_bus, simulation=True)  # as `maru driver serial` in a sim lab
            with SerialDriver(SerialDriverConfig(ports=(cradle.port,), robots=(2, 3)), serial_bus, serial_clock) as serial:
                wait_for(lambda: serial.ports[0].served == (2, 3), what="discovery over the pty")
                stop = threading.Event()
                drive(test_bus, clock, 2, int(right), int(left), stop)
                wait_for(lambda: latest.get() is not None and latest.get().robots[0].psi > 1.0, 10, "robot 2 turning")
                clock.sleep(0.5)
                stop.set()
                wait_for(lambda: latest.get().robots[0].psi == 0.0, 10, "watchdog stop via the serial driver")
                assert serial.clock.following  # the serial driver stamps on the simulation clock
    truth = latest.get()
    assert truth.robots[0].heading > 0.3 and truth.robots[0].x == pytest.approx(0.0, abs=1e-9)
    assert truth.robots[1].heading == 0.0  # robot 3 was never commanded
    two = [s for s in statuses.snapshot() if s.robot_id == 2]
    assert len(two) > 10 and two[-1].heading_deg == pytest.approx(np.rad2deg(truth.robots[0].heading), abs=2)
    assert abs(two[-1].t - truth.t) < 0.5  # stamped on the simulation clock (3x ahead of wall time)
    assert sim.reports_sent >= len(two)


def test_the_bring_up_commands_move_simulated_robots_through_the_fake_cradle() -> None:
    """`maru robots` over the pty: boot makes the simulated robots report, go-to-target drives one by
    the simulated physics with the fake firmware's controller, shutdown stops one mid-way and silences it."""
    from typer.testing import CliRunner

    from deploy.cli import app
    from firmware_protocol.fake_cradle import FakeCradle

    config = SimDriverConfig(robots=(2, 3), poses={2: (0.0, 0.0, 0.0), 3: (0.0, -1.0, 0.0)}, imperfections=ideal(), speed=3.0)
    with LoopbackNetwork() as peer, FakeCradle((2, 3), status_hz=None, powered=False) as cradle:
        test_bus = peer()
        latest = test_bus.latest(truth_key(test_bus.keys), SimTruth)
        bus_of_the_lab = ["--prefix", peer.prefix, "--connect", peer.endpoint]  # where a fleet would be

        def robots(command: str, *args: str):
            checks = bus_of_the_lab if command != "list" else []
            return CliRunner().invoke(app, ["robots", command, *args, "--port", cradle.port, *checks])

        with SimDriver(config, peer(), cradle=cradle) as sim:
            off = robots("list", "--seconds", "0.3")
            assert off.exit_code == 1 and "no report" in off.output and sim.reports_sent > 0
            up = robots("boot")
            assert up.exit_code == 0 and "reporting 2 (3.90 V), 3 (3.90 V)" in up.output, up.output
            went = robots("goto", "--robot", "2", "--x", "100", "--y", "50")
            assert went.exit_code == 0, went.output
            two = latest.get().robots[0]
            assert np.hypot(two.x - 1.0, two.y - 0.5) < 0.35 and two.v == 0.0  # 100 px per unit: there, at rest
            assert latest.get().robots[1].x == 0.0  # robot 3 was not sent anywhere
            sent = robots("goto", "--robot", "3", "--x", "-300", "--y", "-100", "--timeout", "0")
            assert sent.exit_code == 0, sent.output
            wait_for(lambda: latest.get().robots[1].x < -0.3, 10, "robot 3 under way")
            down = robots("shutdown")
            assert down.exit_code == 0 and "every robot quiet" in down.output, down.output
            halted = latest.get().robots[1]
            assert halted.v == 0.0 and halted.x > -2.5  # stopped short of its target
            assert robots("list", "--seconds", "0.3").exit_code == 1
