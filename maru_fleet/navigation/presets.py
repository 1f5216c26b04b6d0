"""Default cost weights per method, kinematics and agent count, read from ``weights.json``.

Format of ``weights.json`` (kept deliberately plain so tuning can write to it)::

    {"format": 1,
     "entries": [{"method": "wnum", "kinematics": "holonomic", "n_agents": 9,
                  "goal": 2.67, "obstacle": 19.9, "winding": 100.0, "boundary": 1.0,
                  "source": "published (reference-notes, holonomic N=9)"}, ...]}

One entry per (method, kinematics, n_agents); weights are raw values, before the Controller's
normalisations. ``source`` says where the numbers come from ("published ...", "tuned ...").
A missing N falls back to the nearest N of the same method and kinematics, with a warning.
Use ``set_weights`` to add or replace an entry (e.g. after an Optuna run).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from maru_fleet.navigation.controller import CostWeights

log = logging.getLogger(__name__)

WEIGHTS_PATH = Path(__file__).with_name("weights.json")
WEIGHTS_FORMAT = 1
# ORCA has no cost weights; its Navigator carries Vanilla MPC's so NavConfig stays uniform.
_WEIGHTS_METHOD = {"orca": "vanilla"}


def _load(path: Path) -> list[dict[str, Any]]:
    data = json.loads(path.read_text())
    if data.get("format") != WEIGHTS_FORMAT:
        raise ValueError(f"{path}: weights format {data.get('format')} is not {WEIGHTS_FORMAT}")
    return list(data["entries"])


def weight_entry(
    method: str, kinematics: str, n_agents: int, path: Path = WEIGHTS_PATH
) -> dict[str, Any]:
    """The table entry used for this setting (nearest N if the exact one is missing)."""
    method = _WEIGHTS_METHOD.get(method, method)
    candidates = [
        e for e in _load(path) if e["method"] == method and e["kinematics"] == kinematics
    ]
    if not candidates:
        raise ValueError(
            f"no cost weights for method {method!r} with kinematics {kinematics!r} in {path}; "
            "add an entry with presets.set_weights or pass weights explicitly"
        )
    entry = min(candidates, key=lambda e: (abs(e["n_agents"] - n_agents), -e["n_agents"]))
    if entry["n_agents"] != n_agents:
        log.warning(
            "no %s/%s weights for N=%d; using those for N=%d (%s)",
            method, kinematics, n_agents, entry["n_agents"], entry["source"],
        )
    return entry


def default_weights(
    method: str, kinematics: str, n_agents: int, path: Path = WEIGHTS_PATH
) -> CostWeights:
    """CostWeights for a method ("vanilla", "tmpc", "wnum", "orca"), kinematics and N."""
    entry = weight_entry(method, kinematics, n_agents, path)
    return CostWeights(**{k: entry[k] for k in CostWeights.model_fields})


def set_weights(
    method: str,
    kinematics: str,
    n_agents: int,
    weights: CostWeights,
    source: str,
    path: Path = WEIGHTS_PATH,
) -> None:
    """Add or replace the entry for (method, kinematics, n_agents), recording its source."""
    entries = [
        e
        for e in _load(path)
        if (e["method"], e["kinematics"], e["n_agents"]) != (method, kinematics, n_agents)
    ]
    entries.append(
        {"method": method, "kinematics": kinematics, "n_agents": n_agents,
         **weights.model_dump(), "source": source}
    )
    entries.sort(key=lambda e: (e["method"], e["kinematics"], e["n_agents"]))
    path.write_text(json.dumps({"format": WEIGHTS_FORMAT, "entries": entries}, indent=1) + "\n")
