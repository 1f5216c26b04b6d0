"""FleetClock: wall time by default, follows a simulation clock, sleeps in fleet seconds."""

from __future__ import annotations

import threading
import time

import pytest

from maru_fleet.clock import FleetClock
from maru_fleet.messages import Clock


class FakeWall:
    def __init__(self, t: float = 1000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def test_wall_time_by_default() -> None:
    clock = FleetClock()
    before = time.time()
    assert before <= clock.now() <= time.time()
    assert not clock.following and clock.speed == 1.0


def test_follows_published_time_at_its_speed() -> None:
    wall = FakeWall()
    clock = FleetClock(wall)
    clock.update(Clock(t=5.0, speed=4.0))
    assert clock.following
    assert clock.now() == pytest.approx(5.0)
    wall.t += 0.05
    assert clock.now() == pytest.approx(5.2)


def test_never_runs_backwards_but_follows_a_restart() -> None:
    wall = FakeWall()
    clock = FleetClock(wall)
    clock.update(Clock(t=10.0, speed=2.0))
    wall.t += 0.1
    assert clock.now() == pytest.approx(10.2)
    clock.update(Clock(t=10.15, speed=2.0))  # the extrapolation overshot a little
    assert clock.now() == pytest.approx(10.2)
    wall.t += 0.1
    assert clock.now() == pytest.approx(10.35)
    clock.update(Clock(t=0.0, speed=1.0))  # a new simulation run
    assert clock.now() == pytest.approx(0.0)


def test_a_restarted_simulation_wakes_sleepers_of_the_old_timeline() -> None:
    """A driver restart sends the clock back; a loop sleeping towards an old-timeline tick must wake."""
    clock = FleetClock()
    clock.update(Clock(t=300.0, speed=1.0))
    woke = threading.Event()
    sleeper = threading.Thread(target=lambda: clock.sleep_until(300.5) and woke.set())
    sleeper.start()
    time.sleep(0.2)  # the sleeper is waiting on the old timeline
    clock.update(Clock(t=2.0, speed=1.0))  # before 300.5 comes; the new run starts near 0
    assert woke.wait(1.0), "still asleep: it would wait ~300 s for the new simulation to reach 300.5"
    sleeper.join(1.0)
    assert clock.now() < 10.0


def test_sleep_until_respects_the_speed_factor() -> None:
    clock = FleetClock()
    clock.update(Clock(t=100.0, speed=20.0))
    start = time.monotonic()
    assert clock.sleep_until(101.0)
    assert clock.now() >= 101.0
    assert time.monotonic() - start < 1.0  # one fleet second at 20x is far less than a wall second


def test_sleep_is_interrupted_by_stop() -> None:
    clock = FleetClock()
    stop = threading.Event()
    threading.Timer(0.05, stop.set).start()
    assert clock.sleep(30.0, stop) is False


def test_wait_following() -> None:
    clock = FleetClock()
    assert clock.wait_following(0.01) is False
    threading.Timer(0.02, clock.update, args=(Clock(t=1.0, speed=3.0),)).start()
    assert clock.wait_following(2.0) is True


def test_a_stalled_simulation_stalls_its_followers() -> None:
    wall = FakeWall()
    clock = FleetClock(wall)
    clock.update(Clock(t=50.0, speed=10.0))
    wall.t += 5.0  # no Clock for five wall seconds: the simulation is not advancing
    assert clock.now() == pytest.approx(51.0)  # 0.1 wall s of extrapolation at 10x, no more
