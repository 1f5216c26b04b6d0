"""Tuning: generated instances only, seeded studies, results written as named entries."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from maru_fleet.navigation import presets
from sim.tuning import TuningSettings, save, tune, tuning_instances


def test_tuning_instances_are_generated_and_seeded() -> None:
    s = TuningSettings(method="vanilla", robots=3, episodes=6, seed=2)
    a, b = tuning_instances(s), tuning_instances(s)
    np.testing.assert_array_equal(a.starts, b.starts)
    assert a.episodes == 6 and a.robots == 3
    np.testing.assert_array_equal(a.goals[3:], -a.starts[3:])  # second half Crossing
    other = tuning_instances(s.model_copy(update={"seed": 3}))
    assert not np.allclose(a.starts, other.starts)


def test_tune_is_seeded_and_saves_a_named_entry(tmp_path: Path) -> None:
    s = TuningSettings(method="tmpc", robots=3, episodes=2, trials=2, seed=1)
    first, again = tune(s), tune(s)
    assert (first.goal, first.obstacle) == (again.goal, again.obstacle)
    assert s.goal_range[0] <= first.goal <= s.goal_range[1] and first.winding == 100.0
    path = tmp_path / "weights.json"
    shutil.copy(presets.WEIGHTS_PATH, path)
    save(first, path)
    entry = presets.weight_entry("tmpc", "holonomic", 3, path)
    assert entry["source"].startswith("tuned: tmpc holonomic N=3")
    assert (entry["goal"], entry["obstacle"]) == (first.goal, first.obstacle)
    before = json.loads(presets.WEIGHTS_PATH.read_text())["entries"]
    had = any((e["method"], e["kinematics"], e["n_agents"]) == ("tmpc", "holonomic", 3) for e in before)
    assert len(json.loads(path.read_text())["entries"]) == len(before) + (0 if had else 1)
