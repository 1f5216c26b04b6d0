"""A Foxglove ``foxglove.SceneUpdate`` (JSON encoding) drawn from fleet snapshots and goals.

Foxglove renders a channel natively when its schema carries a well-known name, so robots and
goals show in the 3D panel without any layout work. The models below are the schema: they
cover the documented fields this view uses, and the primitive arrays it never fills are sent
empty, as the viewer expects every array to be present. The scene itself is built as plain
dicts (the recorder draws it several times a second; building models cost ten times more).
"""

from __future__ import annotations

import math
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from maru_fleet.messages import FleetSnapshot, Goal, RobotState

FRAME_ID = "world"
SCENE_SCHEMA_NAME = "foxglove.SceneUpdate"

_ROBOT_HEIGHT = 0.10
_GOAL_HEIGHT = 0.01
_GOAL_RADIUS = 0.10
# A qualitative palette (one colour per robot id), muted so tipped/lost colours stand out.
_PALETTE = (
    (0.12, 0.47, 0.71), (1.00, 0.50, 0.05), (0.17, 0.63, 0.17), (0.58, 0.40, 0.74),
    (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.50, 0.50, 0.50), (0.74, 0.74, 0.13),
    (0.09, 0.75, 0.81), (0.68, 0.78, 0.91), (1.00, 0.73, 0.47), (0.60, 0.87, 0.54),
    (0.77, 0.69, 0.84), (0.77, 0.61, 0.58), (0.97, 0.71, 0.82), (0.86, 0.86, 0.55),
)


class _Fox(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class Timestamp(_Fox):
    sec: int = Field(ge=0)
    nsec: int = Field(ge=0, le=999_999_999)


class Duration(_Fox):
    sec: int = Field(ge=0)
    nsec: int = Field(ge=0, le=999_999_999)


class Vector3(_Fox):
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


class Quaternion(_Fox):
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    w: float = 1.0


class Pose(_Fox):
    position: Vector3
    orientation: Quaternion


class Color(_Fox):
    r: float = Field(ge=0, le=1)
    g: float = Field(ge=0, le=1)
    b: float = Field(ge=0, le=1)
    a: float = Field(ge=0, le=1)


class CylinderPrimitive(_Fox):
    pose: Pose
    size: Vector3
    bottom_scale: float = 1.0
    top_scale: float = 1.0
    color: Color


class ArrowPrimitive(_Fox):
    pose: Pose
    shaft_length: float
    shaft_diameter: float
    head_length: float
    head_diameter: float
    color: Color


class TextPrimitive(_Fox):
    pose: Pose
    billboard: bool = True
    font_size: float = 14.0
    scale_invariant: bool = True
    color: Color
    text: str


class KeyValuePair(_Fox):
    key: str
    value: str


class SceneEntity(_Fox):
    timestamp: Timestamp
    frame_id: str
    id: str
    lifetime: Duration = Duration(sec=0, nsec=0)
    frame_locked: bool = False
    metadata: list[KeyValuePair] = Field(default_factory=list)
    arrows: list[ArrowPrimitive] = Field(default_factory=list)
    cubes: list[dict[str, Any]] = Field(default_factory=list)
    spheres: list[dict[str, Any]] = Field(default_factory=list)
    cylinders: list[CylinderPrimitive] = Field(default_factory=list)
    lines: list[dict[str, Any]] = Field(default_factory=list)
    triangles: list[dict[str, Any]] = Field(default_factory=list)
    texts: list[TextPrimitive] = Field(default_factory=list)
    models: list[dict[str, Any]] = Field(default_factory=list)


class SceneUpdate(_Fox):
    deletions: list[dict[str, Any]] = Field(default_factory=list)
    entities: list[SceneEntity] = Field(default_factory=list)


Json = dict[str, Any]
_UNUSED_PRIMITIVES = ("cubes", "spheres", "lines", "triangles", "models")
_WHITE = {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}


def _flat_pose(x: float, y: float, z: float, heading: float = 0.0) -> Json:
    return {
        "position": {"x": x, "y": y, "z": z},
        "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(heading / 2.0), "w": math.cos(heading / 2.0)},
    }


def _entity(stamp_ns: int, entity_id: str, metadata: dict[str, str], **primitives: list[Json]) -> Json:
    entity: Json = {
        "timestamp": {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000},
        "frame_id": FRAME_ID,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [{"key": k, "value": v} for k, v in metadata.items()],
        "arrows": primitives.get("arrows", []),
        "cylinders": primitives.get("cylinders", []),
        "texts": primitives.get("texts", []),
    }
    entity.update({name: [] for name in _UNUSED_PRIMITIVES})
    return entity


def _colour(robot_id: int, alpha: float) -> Json:
    r, g, b = _PALETTE[(robot_id - 1) % len(_PALETTE)]
    return {"r": r, "g": g, "b": b, "a": alpha}


def _robot_colour(robot: RobotState) -> Json:
    if robot.tipped:
        return {"r": 0.85, "g": 0.10, "b": 0.10, "a": 1.0}
    if robot.lost:
        return {"r": 0.35, "g": 0.35, "b": 0.35, "a": 0.5}
    return _colour(robot.robot_id, 1.0)


def robot_entity(robot: RobotState, stamp_ns: int) -> Json:
    """A disc of the robot's radius, a heading arrow and its id, in the world frame."""
    diameter = 2.0 * robot.radius
    cylinder = {
        "pose": _flat_pose(robot.x, robot.y, _ROBOT_HEIGHT / 2.0, robot.heading),
        "size": {"x": diameter, "y": diameter, "z": _ROBOT_HEIGHT},
        "bottom_scale": 1.0,
        "top_scale": 1.0,
        "color": _robot_colour(robot),
    }
    arrow = {
        "pose": _flat_pose(robot.x, robot.y, _ROBOT_HEIGHT + 0.01, robot.heading),
        "shaft_length": robot.radius,
        "shaft_diameter": 0.03,
        "head_length": 0.08,
        "head_diameter": 0.08,
        "color": _WHITE,
    }
    text = {
        "pose": _flat_pose(robot.x, robot.y, _ROBOT_HEIGHT + 0.15),
        "billboard": True,
        "font_size": 14.0,
        "scale_invariant": True,
        "color": _WHITE,
        "text": str(robot.robot_id),
    }
    metadata = {"source": robot.source, "age": f"{robot.age:.3f}"}
    return _entity(stamp_ns, f"robot/{robot.robot_id}", metadata, cylinders=[cylinder], arrows=[arrow], texts=[text])


def goal_entity(goal: Goal, stamp_ns: int) -> Json:
    """A flat translucent disc at the goal, in the robot's colour, labelled with the episode."""
    cylinder = {
        "pose": _flat_pose(goal.x, goal.y, _GOAL_HEIGHT / 2.0),
        "size": {"x": 2 * _GOAL_RADIUS, "y": 2 * _GOAL_RADIUS, "z": _GOAL_HEIGHT},
        "bottom_scale": 1.0,
        "top_scale": 1.0,
        "color": _colour(goal.robot_id, 0.45),
    }
    text = {
        "pose": _flat_pose(goal.x, goal.y, 0.05),
        "billboard": True,
        "font_size": 11.0,
        "scale_invariant": True,
        "color": _colour(goal.robot_id, 1.0),
        "text": f"goal {goal.robot_id} (ep {goal.episode_id})",
    }
    metadata = {"episode_id": str(goal.episode_id)}
    return _entity(stamp_ns, f"goal/{goal.robot_id}", metadata, cylinders=[cylinder], texts=[text])


def scene_update(snapshot: FleetSnapshot | None, goals: dict[int, Goal], stamp_ns: int) -> Json:
    """The whole scene at one instant (a SceneUpdate as JSON): every robot and every goal."""
    entities = [robot_entity(robot, stamp_ns) for robot in (snapshot.robots if snapshot else [])]
    entities += [goal_entity(goal, stamp_ns) for _, goal in sorted(goals.items())]
    return {"deletions": [], "entities": entities}
