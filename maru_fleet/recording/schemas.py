"""Which message type lives on which key, and the JSON schemas a recording carries for them."""

from __future__ import annotations

import copy
import json
import re
from typing import Any

from pydantic import BaseModel, ConfigDict

from maru_fleet.keys import Keys
from maru_fleet.messages import (
    CameraDetections,
    Clock,
    EStop,
    FleetSnapshot,
    Goal,
    Message,
    Plan,
    RobotStatus,
    WheelCommand,
)
from maru_fleet.recording.scene import SCENE_SCHEMA_NAME, SceneUpdate

SCHEMA_PREFIX = "maru."
LIVELINESS_SCHEMA = "maru.recording.Liveliness"
SCENE_TOPIC = "/foxglove/scene"
"""Derived view, not a bus key: the leading '/' keeps it apart from the fleet's key space."""


class Liveliness(BaseModel):
    """A process's liveliness token appeared (alive) or vanished (died or left), as recorded."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    alive: bool


def inline_json_schema(schema: dict[str, Any]) -> dict[str, Any]:
    """Replace every local ``$ref`` by its definition: one self-contained schema per channel."""
    defs = schema.get("$defs", {})

    def resolve(node: Any) -> Any:
        if isinstance(node, dict):
            ref = node.get("$ref")
            if isinstance(ref, str) and ref.startswith("#/$defs/"):
                target = resolve(copy.deepcopy(defs[ref.removeprefix("#/$defs/")]))
                extra = {k: resolve(v) for k, v in node.items() if k != "$ref"}
                return {**target, **extra}
            return {k: resolve(v) for k, v in node.items() if k != "$defs"}
        if isinstance(node, list):
            return [resolve(item) for item in node]
        return node

    return resolve(schema)


def schema_name(model: type[BaseModel]) -> str:
    if model is SceneUpdate:
        return SCENE_SCHEMA_NAME
    if model is Liveliness:
        return LIVELINESS_SCHEMA
    return SCHEMA_PREFIX + model.__name__


def schema_bytes(model: type[BaseModel]) -> bytes:
    schema = inline_json_schema(model.model_json_schema())
    if model is SceneUpdate:
        schema["title"] = SCENE_SCHEMA_NAME
    return json.dumps(schema, separators=(",", ":")).encode("utf-8")


class TopicTable:
    """Maps a concrete key of one fleet to its message model, using the patterns of ``Keys``."""

    def __init__(self, keys: Keys) -> None:
        self.keys = keys
        placeholder = "\x00"
        templates: list[tuple[str, type[Message]]] = [
            (keys.status(placeholder), RobotStatus),
            (keys.wheels(placeholder), WheelCommand),
            (keys.goal(placeholder), Goal),
            (keys.plan(placeholder), Plan),
            (keys.detections(placeholder), CameraDetections),
            (keys.fleet_states, FleetSnapshot),
            (keys.estop, EStop),
            (keys.estop_release, EStop),
            (keys.clock, Clock),
        ]
        self._patterns = [
            (re.compile("^" + re.escape(template).replace(placeholder, "[^/]+") + "$"), model)
            for template, model in templates
        ]

    def model_for(self, key: str) -> type[Message] | None:
        for pattern, model in self._patterns:
            if pattern.match(key):
                return model
        return None
