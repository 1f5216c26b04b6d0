"""The lab configuration: one validated file describes a whole fleet, simulated or real.

`maru up --config FILE` starts every process from it, so a mistake is caught here, once, with
the offending field named, instead of as a crash in one of a dozen child processes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from maru_fleet.keys import Keys
from maru_fleet.messages import ROBOT_ID_MAX, ROBOT_ID_MIN

Method = Literal["auto", "vanilla", "tmpc", "wnum", "orca"]
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


class ConfigError(ValueError):
    """A lab configuration that cannot be used; the message names the file and the field."""


class _Strict(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class RobotConfig(_Strict):
    """One robot: its id on the cradle protocol, where it is served, how its wheels respond."""

    id: int = Field(ge=ROBOT_ID_MIN, le=ROBOT_ID_MAX)
    cradle: str | None = Field(default=None, description="serial port of the cradle serving it")
    wheels: Path | None = Field(default=None, description="wheel calibration file; default fit if absent")


class TableBounds(_Strict):
    """Usable table in world units (the published experiment: x -4.0..3.6, y -2.6..2.6)."""

    xmin: float = -4.0
    xmax: float = 3.6
    ymin: float = -2.6
    ymax: float = 2.6

    @model_validator(mode="after")
    def _ordered(self) -> TableBounds:
        if not (self.xmin < self.xmax and self.ymin < self.ymax):
            raise ValueError("table needs xmin < xmax and ymin < ymax")
        return self

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.xmin, self.xmax, self.ymin, self.ymax)


class Rates(_Strict):
    """Loop rates and freshness limits, in seconds of fleet time."""

    pose_hz: float = Field(default=20.0, gt=0, le=200)
    control_period: float = Field(default=0.1, gt=0, le=1.0)
    stale_after: float = Field(default=0.3, gt=0, description="agent stops when its data is older")
    lost_after: float = Field(default=1.0, gt=0, description="pose server flags a robot lost")


class SimConfig(_Strict):
    """Simulated-driver options (ignored with the serial driver)."""

    speed: float = Field(default=1.0, gt=0, le=20)
    imperfections: bool = True
    seed: int = 0
    fake_cradle: bool = Field(
        default=False,
        description="rehearse the hardware path: simulated robots behind a fake cradle on a pty, "
        "driven by the real serial driver",
    )


class LabConfig(_Strict):
    """Everything `maru up` needs to bring a fleet up."""

    name: str = "lab"
    driver: Literal["sim", "serial"] = "sim"
    robots: list[RobotConfig] = Field(min_length=1)
    table: TableBounds = TableBounds()
    projector: Path | None = Field(default=None, description="projector calibration; 100 px/unit if absent")
    method: Method = Field(default="auto", description="auto: wnum once trained weights exist, else vanilla")
    planner: Path | None = Field(default=None, description="trained planner weights (wnum)")
    allow_untrained: bool = False
    prefix: str = "maru"
    router: str = Field(default=DEFAULT_ROUTER, description="Zenoh endpoint the launcher listens on")
    rates: Rates = Rates()
    physical_radius: float = Field(default=0.15, gt=0)
    planning_radius: float = Field(default=0.20, gt=0)
    goal_tolerance: float = Field(default=0.30, gt=0)
    sim: SimConfig = SimConfig()

    @field_validator("prefix")
    @classmethod
    def _valid_prefix(cls, value: str) -> str:
        Keys(value)
        return value

    @field_validator("robots")
    @classmethod
    def _unique_ids(cls, robots: list[RobotConfig]) -> list[RobotConfig]:
        ids = [r.id for r in robots]
        duplicates = sorted({i for i in ids if ids.count(i) > 1})
        if duplicates:
            raise ValueError(f"robot ids must be unique; repeated: {duplicates}")
        return robots

    @model_validator(mode="after")
    def _driver_needs(self) -> LabConfig:
        if self.driver == "serial":
            missing = [r.id for r in self.robots if not r.cradle]
            if missing:
                raise ValueError(f"driver 'serial' needs a cradle port for every robot; missing for {missing}")
        return self

    @property
    def robot_ids(self) -> list[int]:
        return [r.id for r in self.robots]

    @property
    def cradles(self) -> dict[str, list[int]]:
        """Robot ids served by each cradle port, in configuration order."""
        ports: dict[str, list[int]] = {}
        for robot in self.robots:
            if robot.cradle:
                ports.setdefault(robot.cradle, []).append(robot.id)
        return ports

    def robot(self, robot_id: int) -> RobotConfig:
        for robot in self.robots:
            if robot.id == robot_id:
                return robot
        raise KeyError(f"robot {robot_id} is not in lab configuration {self.name!r}")


def _resolve(config: LabConfig, base: Path) -> LabConfig:
    """Make file paths relative to the configuration file, so a config works from any cwd."""

    def rel(path: Path | None) -> Path | None:
        return None if path is None or path.is_absolute() else (base / path)

    robots = [r.model_copy(update={"wheels": rel(r.wheels)}) if r.wheels else r for r in config.robots]
    return config.model_copy(
        update={"robots": robots, "projector": rel(config.projector), "planner": rel(config.planner)}
    )


def _describe(error: ValidationError) -> str:
    parts = []
    for item in error.errors():
        where = ".".join(str(p) for p in item["loc"]) or "(top level)"
        parts.append(f"{where}: {item['msg']}")
    return "; ".join(parts)


def parse_lab_config(data: object, source: str = "<config>", base: Path | None = None) -> LabConfig:
    """Validate an already-loaded mapping; `base` resolves relative file paths."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of settings at the top level")
    try:
        config = LabConfig.model_validate(data)
    except ValidationError as error:
        raise ConfigError(f"{source}: {_describe(error)}") from None
    return _resolve(config, base) if base is not None else config


def load_lab_config(path: str | Path) -> LabConfig:
    """Read and validate a YAML lab configuration; every error names the file and the field."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise ConfigError(f"{path}: cannot read the lab configuration ({error.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ConfigError(f"{path}: not valid YAML ({error})".replace("\n", " ")) from None
    return parse_lab_config(data, str(path), path.resolve().parent)

