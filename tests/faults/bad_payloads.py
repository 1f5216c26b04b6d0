"""Payloads every fleet receiver must refuse, and the fleet's topics to send them on.

One definition for the fault tests that flood the stack and the session process with them.
"""

from __future__ import annotations

import json

from bus_helpers import sample_messages
from maru_fleet.keys import Keys
from maru_fleet.messages import CameraDetections, Clock, EStop, FleetSnapshot, Goal, Plan, RobotStatus, WheelCommand
from sim.sim_topics import SimPose, SimTeleport

KINDS = ("malformed", "invalid", "version", "oversized")
OVERSIZED = b"[" + b"0," * 600_000 + b"0]"  # 1.2 MB, over every receiver's payload limit


def bad_payloads(model: object) -> dict[str, bytes]:
    """One payload of each refused kind for a topic carrying `model`'s type."""
    newer = json.loads(model.model_dump_json())
    newer["v"] = model.SCHEMA_VERSION + 1
    return {
        "malformed": b'\xff\xfd{"v": 1, "robot_id": ',
        "invalid": b'{"v": 1, "unexpected": [1, 2, 3]}',
        "version": json.dumps(newer).encode(),
        "oversized": OVERSIZED,
    }


def fleet_topics(keys: Keys, robots: list[int]) -> dict[str, object]:
    """Every fleet topic and a valid message of its type."""
    samples = sample_messages()
    teleport = SimTeleport(poses=[SimPose(robot_id=1, x=0.0, y=0.0)], t=1.0)
    table: dict[str, object] = {}
    for rid in robots:
        table[keys.status(rid)] = samples[RobotStatus]
        table[keys.wheels(rid)] = samples[WheelCommand]
        table[keys.goal(rid)] = samples[Goal]
        table[keys.plan(rid)] = samples[Plan]
    table.update({
        keys.fleet_states: samples[FleetSnapshot], keys.estop: samples[EStop],
        keys.estop_release: samples[EStop], keys.clock: samples[Clock], keys.sim_teleport: teleport,
        keys.detections("top"): samples[CameraDetections],
    })
    return table
