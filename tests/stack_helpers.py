"""Shared by the stack tests: a lab on a private port, a seeded session chain, ground truth."""

from __future__ import annotations

import threading

import numpy as np

from bus_helpers import free_port
from maru_fleet.config import LabConfig, RobotConfig, SimConfig
from sim.instances import generate
from sim.sim_topics import SimTruth


def sim_lab(robots: int, speed: float = 1.0, fake_cradle: bool = False, prefix: str = "stacktest") -> LabConfig:
    """A simulated lab of `robots` robots on its own router port (tests never share 7447)."""
    return LabConfig(
        name=f"test-{robots}",
        robots=[RobotConfig(id=i) for i in range(1, robots + 1)],
        prefix=prefix,
        router=f"tcp/127.0.0.1:{free_port()}",
        sim=SimConfig(speed=speed, seed=3, fake_cradle=fake_cradle),
    )


def chain(robots: int, episodes: int, seed: int = 1) -> np.ndarray:
    """(episodes + 1, N, 2) continuous alternating positions, maru recipe."""
    inst = generate("alternating", episodes, robots, "diff-drive", seed=seed)
    return np.concatenate([inst.starts[:1], inst.goals])


class TruthLog:
    """Every ground-truth message of the simulated driver, kept for assertions."""

    def __init__(self, bus: object) -> None:
        self._lock = threading.Lock()
        self.messages: list[SimTruth] = []
        bus.subscribe(bus.keys.sim_truth, SimTruth, self._on_truth)

    def _on_truth(self, truth: SimTruth, _key: str) -> None:
        with self._lock:
            self.messages.append(truth)

    def since(self, t: float) -> list[SimTruth]:
        with self._lock:
            return [m for m in self.messages if m.t >= t]

    def moving(self, truth: SimTruth) -> set[int]:
        """Robots whose wheels drive them in this truth sample."""
        return {r.robot_id for r in truth.robots if abs(r.v) > 1e-6 or abs(r.psi) > 1e-6}
