"""Episode metrics: success / collision / timeout rates and the extra time to goal.

The headline extra time is computed the published way (every agent of every episode, failures
at `time_limit - |g - s| / v_max`) so it compares with the paper's table; the mean over
successful episodes only is reported beside it.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel

from maru_fleet.session.judge import extra_times
from sim.judge import COLLISION, OUTCOME_NAMES, SUCCESS, TIMEOUT, JudgeSettings, JudgeState


class EpisodeResult(BaseModel):
    """One episode's verdict as written to `maru eval --json`."""

    index: int
    outcome: str
    time: float
    extra_time: float
    min_distance: float


class Summary(BaseModel):
    """Rates are fractions in [0, 1]; extra times in seconds."""

    episodes: int
    success_rate: float
    collision_rate: float
    timeout_rate: float
    mean_extra_time: float
    mean_extra_time_success: float | None


def agent_extra_times(
    settings: JudgeSettings, starts: np.ndarray, goals: np.ndarray, state: JudgeState
) -> np.ndarray:
    """(E, N) extra time per agent; an agent that collided or never arrived gets the time limit."""
    arrived = state.reached & ~state.collided & (state.goal_step >= 0)
    arrival = np.where(arrived, state.goal_step * settings.dt, np.nan)
    return extra_times(arrival, starts, goals, settings.v_max, settings.time_limit)


def episode_results(
    settings: JudgeSettings, starts: np.ndarray, goals: np.ndarray, state: JudgeState
) -> list[EpisodeResult]:
    """Per-episode verdicts; the episode's extra time is the mean over its agents."""
    extra = agent_extra_times(settings, starts, goals, state).mean(axis=1)
    return [
        EpisodeResult(
            index=i,
            outcome=OUTCOME_NAMES[int(state.outcome[i])],
            time=round(float(state.end_step[i]) * settings.dt, 10),
            extra_time=float(extra[i]),
            min_distance=float(state.min_distance[i]),
        )
        for i in range(state.outcome.shape[0])
    ]


def summarize(
    settings: JudgeSettings, starts: np.ndarray, goals: np.ndarray, state: JudgeState
) -> Summary:
    """Rates over episodes and both extra-time means."""
    extra = agent_extra_times(settings, starts, goals, state)
    ok = state.outcome == SUCCESS
    return Summary(
        episodes=int(state.outcome.shape[0]),
        success_rate=float(ok.mean()),
        collision_rate=float((state.outcome == COLLISION).mean()),
        timeout_rate=float((state.outcome == TIMEOUT).mean()),
        mean_extra_time=float(extra.mean()),
        mean_extra_time_success=float(extra[ok].mean()) if ok.any() else None,
    )
