"""Navigation: winding numbers, robot models, the MPC Controller, the Planner, baselines.

The decision step is ``navigator.Navigator`` (build one with ``make_navigator``); everything is
batched over B egos so agent processes, batch evaluation and training share one code path.
Importing this package does not import torch (``planner_net`` does, on demand).
"""

from maru_fleet.navigation.controller import Controller, CostWeights
from maru_fleet.navigation.navigator import (
    REAL_TABLE,
    Decision,
    NavConfig,
    Navigator,
    make_navigator,
)
from maru_fleet.navigation.planner import (
    Planner,
    PlannerUnavailable,
    encode_observation,
    load_planner,
    untrained_planner,
)
from maru_fleet.navigation.presets import default_weights
from maru_fleet.navigation.robots import DIFF_DRIVE, HOLONOMIC, robot_model
from maru_fleet.navigation.state import EgoBatch, NeighbourBatch, world_to_batches
from maru_fleet.navigation.winding import winding_number

__all__ = [
    "DIFF_DRIVE",
    "HOLONOMIC",
    "REAL_TABLE",
    "Controller",
    "CostWeights",
    "Decision",
    "EgoBatch",
    "NavConfig",
    "Navigator",
    "NeighbourBatch",
    "Planner",
    "PlannerUnavailable",
    "default_weights",
    "encode_observation",
    "load_planner",
    "make_navigator",
    "robot_model",
    "untrained_planner",
    "winding_number",
    "world_to_batches",
]
