"""A real-time simulation whose host stalls: the world goes on, as a table of real robots would.

At 1x fleet time is wall time. A simulated driver process frozen for half a second (SIGSTOP, as a
busy or suspended host freezes it) must come back with its robots where half a second of driving
took them, and with reports and truth whose stamps agree with the positions: an estimator fed
frozen positions under moving stamps measures a robot that stopped when it did not.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np

from bus_helpers import endpoint, free_port, wait_until
from calibration.wheels import DEFAULT_WHEELS
from deploy.launcher import command_argv
from driver_helpers import drive
from maru_fleet.bus import Bus, BusConfig
from maru_fleet.clock import FleetClock
from sim.sim_topics import SimTruth

STALL_S = 0.5
SPEED = 0.3  # units/s, straight ahead


def test_a_stalled_real_time_simulation_catches_up_with_wall_time(tmp_path: Path) -> None:
    port = free_port()
    prefix = "stall"
    truths: list[SimTruth] = []
    lock = threading.Lock()

    def on_truth(msg: SimTruth, _key: str) -> None:
        with lock:
            truths.append(msg)

    with Bus(BusConfig.router(listen=(endpoint(port),), prefix=prefix)) as bus:
        bus.subscribe(bus.keys.sim_truth, SimTruth, on_truth)
        argv = command_argv("deploy.commands.driver_cmd", "driver", "sim", "--robots", "1", "--ideal",
                            "--watchdog-ms", "1000", "--prefix", prefix, "--connect", endpoint(port))
        log_path = tmp_path / "sim.log"
        with log_path.open("w") as log_file:
            proc = subprocess.Popen(argv, stdout=log_file, stderr=subprocess.STDOUT)
        try:
            wait_until(lambda: truths, what="the simulated driver's first truth")
            right, left = DEFAULT_WHEELS.to_bytes(np.array([SPEED]), np.array([0.0]))
            stop = threading.Event()
            agent = drive(bus, FleetClock(), 1, int(right[0]), int(left[0]), stop)  # fleet time is wall time at 1x
            time.sleep(1.0)
            os.kill(proc.pid, signal.SIGSTOP)
            stalled_at = time.time()
            time.sleep(STALL_S)
            os.kill(proc.pid, signal.SIGCONT)
            time.sleep(1.0)
            stop.set()
            agent.join(2.0)
        finally:
            proc.terminate()
            proc.wait(10)
    with lock:
        rows = np.array([(m.t, m.robots[0].x, m.robots[0].y, m.robots[0].v) for m in truths])
    rows = rows[np.argsort(rows[:, 0])]
    moving = rows[rows[:, 3] > 0.5 * SPEED]
    assert moving.shape[0] > 20, f"the robot never drove at its command: {rows[-5:]}\n{log_path.read_text()}"
    t, xy, v = moving[:, 0], moving[:, 1:3], moving[:, 3]
    dt = np.diff(t)
    travelled = np.hypot(*np.diff(xy, axis=0).T)
    expected = 0.5 * (v[1:] + v[:-1]) * dt
    assert t[0] < stalled_at < t[-1] - STALL_S, "the robot did not drive through the stall"
    assert np.abs(travelled - expected).max() < 0.01, (
        f"positions and stamps disagree by up to {np.abs(travelled - expected).max():.3f} units "
        f"(longest stamp gap {dt.max():.3f} s)"
    )
    elapsed, distance = t[-1] - t[0], float(np.hypot(*(xy[-1] - xy[0])))
    assert abs(distance - SPEED * elapsed) < 0.1 * SPEED * elapsed, (distance, elapsed)
