"""Optuna tuning of the MPC goal and obstacle weights, per method and setting.

Only generated instances are used (never the benchmark files), half Random and half Crossing,
drawn from a seed disjoint from evaluation seeds. The best weights go into weights.json as a
named entry whose source says how they were obtained.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from sim.evaluate import evaluate
from sim.instances import Instances, generate

log = logging.getLogger(__name__)

TUNING_SEED_OFFSET = 10_000  # instance seeds for tuning never coincide with `maru eval` seeds


class TuningSettings(BaseModel):
    """One study: which method and setting, how many trials on how many episodes."""

    model_config = ConfigDict(frozen=True)

    method: Literal["vanilla", "tmpc"]
    kinematics: Literal["holonomic", "diff-drive"] = "holonomic"
    robots: int = Field(ge=2)
    trials: int = Field(default=30, ge=1)
    episodes: int = Field(default=50, ge=2, description="half Random, half Crossing")
    seed: int = 0
    goal_range: tuple[float, float] = (0.1, 10.0)
    obstacle_range: tuple[float, float] = (1.0, 60.0)
    winding: float = Field(default=100.0, description="T-MPC's winding weight, kept fixed")

    def describe(self) -> str:
        return (
            f"{self.method} {self.kinematics} N={self.robots}, {self.trials} Optuna TPE trials "
            f"(seed {self.seed}) on {self.episodes} generated Random+Crossing episodes"
        )


@dataclass(frozen=True)
class TuningResult:
    settings: TuningSettings
    goal: float
    obstacle: float
    winding: float
    score: float
    success_rate: float
    mean_extra_time: float


def tuning_instances(settings: TuningSettings) -> Instances:
    """The study's generated episodes: Random then Crossing, seeded apart from evaluation."""
    half = settings.episodes // 2
    seed = TUNING_SEED_OFFSET + settings.seed
    rnd = generate("random", settings.episodes - half, settings.robots, settings.kinematics, seed)
    crs = generate("crossing", half, settings.robots, settings.kinematics, seed + 1)
    return Instances(
        np.concatenate([rnd.starts, crs.starts]),
        np.concatenate([rnd.goals, crs.goals]),
        "random+crossing",
        f"tuning seed {seed}: {rnd.episodes} random + {crs.episodes} crossing",
    )


def score(success_rate: float, mean_extra_time: float, time_limit: float) -> float:
    """Success first; the published-way extra time (failures at the limit) breaks ties."""
    return success_rate - mean_extra_time / time_limit


def tune(
    settings: TuningSettings, on_trial: Callable[[int, float], None] | None = None
) -> TuningResult:
    """Run one seeded TPE study and return the best weights."""
    import optuna

    from maru_fleet.navigation.controller import CostWeights
    from sim.judge import JudgeSettings

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    inst = tuning_instances(settings)
    judge = JudgeSettings.for_kinematics(settings.kinematics)
    winding = settings.winding if settings.method == "tmpc" else 0.0

    def objective(trial: optuna.Trial) -> float:
        weights = CostWeights(
            goal=trial.suggest_float("goal", *settings.goal_range, log=True),
            obstacle=trial.suggest_float("obstacle", *settings.obstacle_range, log=True),
            winding=winding,
        )
        report = evaluate(
            settings.method, settings.kinematics, inst, seed=settings.seed, judge=judge,
            weights=weights, weights_source="tuning trial",
        )
        s = report.summary
        trial.set_user_attr("success_rate", s.success_rate)
        trial.set_user_attr("mean_extra_time", s.mean_extra_time)
        value = score(s.success_rate, s.mean_extra_time, judge.time_limit)
        if on_trial is not None:
            on_trial(trial.number, value)
        return value

    sampler = optuna.samplers.TPESampler(seed=settings.seed)
    study = optuna.create_study(direction="maximize", sampler=sampler)
    study.optimize(objective, n_trials=settings.trials)
    best = study.best_trial
    return TuningResult(
        settings=settings,
        goal=float(best.params["goal"]),
        obstacle=float(best.params["obstacle"]),
        winding=winding,
        score=float(best.value),
        success_rate=float(best.user_attrs["success_rate"]),
        mean_extra_time=float(best.user_attrs["mean_extra_time"]),
    )


def save(result: TuningResult, path: Path | None = None) -> None:
    """Write the best weights into weights.json (or `path`) as the entry for this setting."""
    from maru_fleet.navigation import presets
    from maru_fleet.navigation.controller import CostWeights

    s = result.settings
    source = (
        f"tuned: {s.describe()}; best score {result.score:.3f} "
        f"(success {100 * result.success_rate:.0f}%, extra {result.mean_extra_time:.2f} s)"
    )
    weights = CostWeights(goal=result.goal, obstacle=result.obstacle, winding=result.winding)
    presets.set_weights(s.method, s.kinematics, s.robots, weights, source, path=path or presets.WEIGHTS_PATH)
