"""Copy a finished planner into the package, with the settings and curve summary that produced it."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from maru_fleet.navigation.planner import PLANNERS_DIR, Planner, planner_filename
from sim.train.logbook import read_rows
from sim.train.prior import ConventionPrior

MAX_BYTES = 1_000_000
DEFAULT_FIT_STEPS = ConventionPrior.model_fields["steps"].default
DEFAULT_TARGET = ConventionPrior.model_fields["target"].default


def _convention_flags(prior: dict | None) -> list[str]:
    """The `maru train` options that give this convention prior (none without one)."""
    if not prior:
        return []
    flags = ["--convention-prior", f"--convention-near {prior['engage_gap']}"]
    if prior.get("target", DEFAULT_TARGET) != DEFAULT_TARGET:
        flags.append(f"--convention-target {prior['target']}")
    if prior.get("course_horizon"):
        flags += [f"--convention-course {prior['course_horizon']}", f"--convention-clearance {prior['course_clearance']}"]
    if prior.get("side_band"):
        flags.append(f"--convention-side-band {prior['side_band']}")
    if prior.get("side_own_speed"):
        flags.append(f"--convention-side-own-speed {prior['side_own_speed']}")
    if prior.get("close_gap"):
        flags += [f"--convention-close-gap {prior['close_gap']}", f"--convention-close-floor {prior['close_floor']}"]
    if prior.get("steps", DEFAULT_FIT_STEPS) != DEFAULT_FIT_STEPS:
        flags.append(f"--convention-fit-steps {prior['steps']}")
    if prior.get("anchor"):
        flags.append(f"--convention-anchor {prior['anchor']}")
    return flags


def ship_planner(planner_path: Path, run_dir: Path, directory: Path = PLANNERS_DIR) -> Path:
    """Install `planner_path` as the default planner for its setting; writes NAME.json beside it."""
    planner = Planner.load(planner_path)
    if not planner.trained:
        raise ValueError(f"{planner_path} is an untrained planner; train it before shipping")
    size = Path(planner_path).stat().st_size
    if size > MAX_BYTES:
        raise ValueError(f"{planner_path} is {size} bytes; shipped planners must stay under {MAX_BYTES}")
    meta = planner.metadata
    t = meta["training"]
    name = planner_filename(meta["kinematics"], meta["n_agents"])
    directory.mkdir(parents=True, exist_ok=True)
    target = directory / name
    shutil.copyfile(planner_path, target)
    rows = read_rows(Path(run_dir) / "log.csv") if (Path(run_dir) / "log.csv").exists() else []
    evals = [r for r in rows if "eval_success" in r]
    record = {
        "file": name,
        "bytes": size,
        "kinematics": meta["kinematics"],
        "n_agents": meta["n_agents"],
        "arch": planner.arch,
        "hidden": meta.get("hidden"),
        "training": meta.get("training"),
        "command": " ".join(
            [
                f"maru train --kinematics {t['kinematics']} --robots {t['robots']} --seed {t['seed']}",
                f"--iterations {t['iterations']} --episodes-per-rollout {t['episodes_per_rollout']}",
                f"--lr {t['ppo']['lr']} --entropy {t['ppo']['entropy_coef']} --minibatch {t['ppo']['minibatch']}",
                f"--eval-every {t['eval_every']} --eval-episodes {t['eval_episodes']}",
            ]
            + [f"--log-std-init {t['log_std_init']}"]
            + ([f"--arch {t['arch']}"] if t.get("arch", "mlp") != "mlp" else [])
            + _convention_flags(t.get("prior"))
            + (["--domain-randomisation"] if t["domain_randomisation"] else [])
        ),
        "eval": next((r for r in evals if r["iteration"] == t.get("iterations_done")), evals[-1] if evals else None),
    }
    target.with_suffix(".json").write_text(json.dumps(record, indent=1) + "\n")
    return target
