"""The simulated driver: maru physics behind exactly the serial driver's topics.

It integrates the robots at a fixed physics step and reports each robot the way the real one
does (integer projector pixels and degrees, at a jittery rate, with lost packets and pattern
dropouts), through the same command gate as the serial driver. It is the fleet's clock authority
(`ClockAuthority`): at `speed != 1` simulation time is the fleet's time, it publishes `Clock` and
every component's FleetClock follows it. A second simulation on the same bus, or a driver for
robots another driver serves, refuses to start (`ClaimRefused`, naming the other).

With a fake cradle (`cradle=`), it publishes no robot topics itself: reports go into the cradle
(`set_status`) and what the cradle's robots do with their wheels comes back into the physics
(`on_drive`: the host's wheel packets through the firmware and motors, the firmware's own
go-to-target controller, stops on shutdown and flush), so the real serial driver and the
operator's `maru robots` commands run over the pseudo-terminal against simulated robots.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from calibration.projector import ProjectorCalibration
from calibration.wheels import DEFAULT_WHEELS, WheelModel
from firmware_protocol.packets import Status
from maru_fleet.bus.interface import FleetBus, PublisherHandle
from maru_fleet.claims import ClaimRefused
from maru_fleet.clock import ClockAuthority
from maru_fleet.config import Occlusion
from maru_fleet.drivers.core import DriverCore
from maru_fleet.drivers.gate import CommandGate, DriverLimits, Wheels
from maru_fleet.messages import ROBOT_ID_MAX, ROBOT_ID_MIN, RobotStatus
from sim.imperfections import (
    ImperfectionConfig,
    advance_dropouts,
    draw_wheel_coefficients,
    draw_wheel_imbalance,
    latency_steps,
    observe_pose,
    packets_lost,
    status_intervals,
)
from sim.physics import MaruPhysics
from sim.sim_topics import SimRobotTruth, SimTeleport, SimTruth, teleport_key, truth_key

log = logging.getLogger(__name__)

INT16 = (-32768, 32767)
# Wall seconds behind schedule before a faster-than-real simulation gives up catching up. At 1x
# fleet time is wall time and the world does not pause when the host stalls: the physics catches
# up as far as the gate still takes commands stamped by wall time (`DriverLimits.max_age_s`),
# then simulation time jumps to wall time.
_BEHIND_RESET_S = 0.25


class CradleLink(Protocol):
    """The fake cradle as the simulator drives it: poses in, wheel drive (calibrated-speed bytes) out."""

    def set_status(self, status: Status) -> None: ...

    def on_drive(self, callback: Callable[[int, float, float], None]) -> None: ...


def circle_poses(robot_ids: list[int] | tuple[int, ...], radius: float = 1.5) -> dict[int, tuple[float, float, float]]:
    """Robots evenly on a circle, facing its centre: a start that needs no table layout."""
    n = len(robot_ids)
    angles = 2 * np.pi * np.arange(n) / max(n, 1)
    return {
        robot_id: (float(radius * np.cos(a)), float(radius * np.sin(a)), float(np.arctan2(-np.sin(a), -np.cos(a))))
        for robot_id, a in zip(robot_ids, angles)
    }


class SimDriverConfig(BaseModel):
    """Everything the simulated driver needs; imperfections default to realistic levels."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    robots: tuple[int, ...] = Field(default=(1, 2, 3, 4, 5, 6, 7), min_length=1)
    poses: dict[int, tuple[float, float, float]] = Field(
        default_factory=dict, description="start (x, y, heading) per robot; the rest on a circle"
    )
    speed: float = Field(default=1.0, gt=0, le=50, description="simulation seconds per wall second")
    physics_dt: float = Field(default=0.01, gt=0, le=0.05)
    imperfections: ImperfectionConfig = ImperfectionConfig()
    seed: int = 0
    limits: DriverLimits = DriverLimits()
    projector: ProjectorCalibration = ProjectorCalibration()
    wheels: WheelModel = DEFAULT_WHEELS
    truth_hz: float = Field(default=50.0, gt=0)
    clock_hz: float = Field(default=50.0, gt=0, description="Clock messages per wall second")
    battery_mv: int = Field(default=3900, ge=0, le=32767)
    occlude: Occlusion | None = Field(
        default=None, description="robots, or a table region, whose pattern cannot be read: no status for them"
    )

    @model_validator(mode="after")
    def _valid_robots(self) -> SimDriverConfig:
        bad = [r for r in self.robots if not ROBOT_ID_MIN <= r <= ROBOT_ID_MAX]
        if bad:
            raise ValueError(f"robot ids must be {ROBOT_ID_MIN}..{ROBOT_ID_MAX}; got {bad}")
        if len(set(self.robots)) != len(self.robots):
            raise ValueError(f"robot ids must be unique; got {list(self.robots)}")
        unknown = sorted(set(self.poses) - set(self.robots))
        if unknown:
            raise ValueError(f"start poses given for robots {unknown} that are not simulated")
        hidden = sorted(set(self.occlude.robots) - set(self.robots)) if self.occlude else []
        if hidden:
            raise ValueError(f"cannot occlude robots {hidden}: not simulated")
        return self


def occluded(occlusion: Occlusion | None, robot_ids: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """(N,) bool: robots that cannot read the pattern, by id or by true position (N, 2) in the region."""
    if not occlusion:
        return np.zeros(len(robot_ids), dtype=bool)
    hidden = np.isin(robot_ids, occlusion.robots)
    if occlusion.region is not None:
        xmin, xmax, ymin, ymax = occlusion.region
        hidden |= (pos[:, 0] >= xmin) & (pos[:, 0] <= xmax) & (pos[:, 1] >= ymin) & (pos[:, 1] <= ymax)
    return hidden


class SimDriver:
    """Run with `with SimDriver(config, bus): ...` or `start()` / `stop()`."""

    def __init__(self, config: SimDriverConfig, bus: FleetBus, cradle: CradleLink | None = None) -> None:
        self.config = config
        self.bus = bus
        self.cradle = cradle
        self.authority = ClockAuthority(bus, config.speed, hz=config.clock_hz)
        imp = config.imperfections
        self._rng = np.random.default_rng(config.seed)
        n = len(config.robots)
        self.physics = MaruPhysics(
            list(config.robots),
            draw_wheel_coefficients(imp, self._rng, config.wheels.coeffs, n),
            draw_wheel_imbalance(imp, self._rng, n),
            latency_steps(imp, config.physics_dt),
            config.physics_dt,
        )
        self.physics.set_poses({**circle_poses(config.robots), **config.poses})
        self._t0 = time.time()
        # Robots report unsynchronised: each starts at its own phase of the report period.
        self._next_status = self._rng.uniform(0.0, 1.0 / config.imperfections.status_hz, n)
        self._dropout = np.zeros(n)
        self._next_truth = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._core: DriverCore | None = None
        self._status_pubs: dict[int, PublisherHandle[RobotStatus]] = {}
        self._truth_pub: PublisherHandle[SimTruth] | None = None
        self._subscriptions: list[object] = []
        self._ids = np.asarray(config.robots)
        self.reports_sent = 0

    @property
    def time(self) -> float:
        """Simulation time of the last physics step: fleet seconds (wall time, to a step, at speed 1).

        It is the physics' own clock at every speed, so reported positions and their stamps agree
        even while the simulation catches up after the host stalled.
        """
        return self._t0 + self.physics.steps * self.config.physics_dt

    def set_poses(self, poses: dict[int, tuple[float, float, float]]) -> None:
        """Place robots (x, y, heading in world units and radians); they stop where placed."""
        unknown = sorted(set(poses) - set(self.config.robots))
        if unknown:
            raise ValueError(f"cannot place robots {unknown}: not simulated (robots {list(self.config.robots)})")
        self.physics.set_poses(poses)

    def start(self) -> SimDriver:
        """Claim the robots (without a cradle) and the fleet clock, then simulate; ClaimRefused if taken."""
        keys = self.bus.keys
        self._t0 = time.time()
        if self.cradle is None:
            gate = CommandGate(self.config.limits, self.config.robots, now=self.time)
            self._core = DriverCore(self.bus, gate, self._apply, self.authority.name, lambda: self.time)
        try:
            if self._core is not None:
                self._core.claim(self.config.robots)
            self.authority.claim()
        except ClaimRefused:
            if self._core is not None:
                self._core.close(stop_robots=False)
            raise
        self._truth_pub = self.bus.publisher(truth_key(keys), SimTruth)
        self._subscriptions.append(self.bus.subscribe(teleport_key(keys), SimTeleport, self._on_teleport))
        if self._core is not None:
            self._status_pubs = {r: self.bus.publisher(keys.status(r), RobotStatus, express=True) for r in self.config.robots}
            self._core.subscribe()
        else:
            self.cradle.on_drive(self._on_cradle_drive)
        self._thread = threading.Thread(target=self._run, name="maru-sim physics", daemon=True)
        self._thread.start()
        log.info(
            "simulating robots %s at %gx real time%s", list(self.config.robots), self.config.speed,
            " into the fake cradle" if self.cradle is not None else "",
        )
        if self.config.occlude:
            log.info("pattern occluded for robots %s, region %s", self.config.occlude.robots or "none",
                     self.config.occlude.region or "none")
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        for subscription in self._subscriptions:
            subscription.undeclare()
        if self._core is not None:
            self._core.close(stop_robots=True)
        self.authority.release()

    def __enter__(self) -> SimDriver:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    def _on_cradle_drive(self, robot_id: int, right: float, left: float) -> None:
        if robot_id in self.physics.index:
            self.physics.command(robot_id, right, left)

    def _apply(self, wheels: Wheels) -> None:
        self.physics.command(wheels.robot_id, wheels.right, wheels.left)

    def _on_teleport(self, msg: SimTeleport, _key: str) -> None:
        try:
            self.set_poses({p.robot_id: (p.x, p.y, p.heading) for p in msg.poses})
        except ValueError as error:
            log.warning("teleport refused: %s", error)

    def _run(self) -> None:
        dt, speed = self.config.physics_dt, self.config.speed
        real_time = speed == 1.0
        behind_limit = self.config.limits.max_age_s if real_time else _BEHIND_RESET_S

        def pace_from_now() -> tuple[float, int]:
            """The next step is due now; at 1x simulation time is wall time from here."""
            steps = self.physics.steps
            if real_time:
                self._t0 = time.time() - (steps + 1) * dt
            return time.monotonic() - dt / speed, steps

        wall0, step0 = pace_from_now()
        warned = False
        while not self._stop.is_set():
            delay = wall0 + (self.physics.steps + 1 - step0) * dt / speed - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                break
            if delay < -behind_limit:
                if not warned:
                    log.warning(
                        "the simulation fell %.1f s behind %gx real time (a stalled or overloaded host); %s",
                        -delay, speed, "its robots froze that long while fleet time went on" if real_time
                        else "it runs slower",
                    )
                    warned = True
                wall0, step0 = pace_from_now()
            self.physics.step()
            t = self.time
            self.authority.publish(t)
            if self._core is not None:
                self._core.poll(t)
            self._report(t)

    def _report(self, t: float) -> None:
        cfg, imp = self.config, self.config.imperfections
        self._dropout = advance_dropouts(imp, self._rng, self._dropout, cfg.physics_dt)
        rel = self.physics.steps * cfg.physics_dt
        due = np.flatnonzero(rel >= self._next_status)
        publish_truth = rel >= self._next_truth
        if due.size == 0 and not publish_truth:
            return
        pos, vel, heading, motion = self.physics.snapshot()
        blind = (self._dropout > 0) | occluded(cfg.occlude, self._ids, pos)
        if publish_truth:
            self._next_truth = rel + 1.0 / cfg.truth_hz
            self._truth_pub.put(SimTruth(t=t, robots=[
                SimRobotTruth(
                    robot_id=r, x=pos[i, 0], y=pos[i, 1], vx=vel[i, 0], vy=vel[i, 1], heading=heading[i],
                    v=motion[i, 0], psi=motion[i, 1], dropout=bool(blind[i]),
                )
                for i, r in enumerate(cfg.robots)
            ]))
        if due.size == 0:
            return
        self._next_status[due] = np.maximum(self._next_status[due], rel - cfg.physics_dt) + status_intervals(imp, self._rng, due.size)
        lost = packets_lost(imp, self._rng, due.size)
        px, deg = observe_pose(imp, self._rng, cfg.projector.world_to_px(pos[due]), cfg.projector.heading_to_px(heading[due]))
        px = np.clip(np.rint(px), *INT16).astype(int)
        deg = np.rint(deg).astype(int)
        yaw = np.round(np.rad2deg(heading[due]), 2)
        for j, i in enumerate(due):
            if lost[j] or blind[i]:
                continue
            self._send(cfg.robots[i], int(px[j, 0]), int(px[j, 1]), int(deg[j]), float(yaw[j]), t)

    def _send(self, robot_id: int, x_px: int, y_px: int, heading_deg: int, yaw_deg: float, t: float) -> None:
        self.reports_sent += 1
        if self.cradle is not None:
            self.cradle.set_status(Status(
                robot_id, x_px, y_px, heading_deg, self.config.battery_mv, int(round(yaw_deg * 100)), 0, 0,
            ))
            return
        self._status_pubs[robot_id].put(RobotStatus(
            robot_id=robot_id, x_px=x_px, y_px=y_px, heading_deg=heading_deg, battery_mv=self.config.battery_mv,
            yaw_deg=yaw_deg, pitch_deg=0.0, roll_deg=0.0, t=t,
        ))
