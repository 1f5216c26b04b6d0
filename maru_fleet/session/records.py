"""One finished episode as a results line: the judge's verdict plus the context to trust it."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime

import numpy as np

from maru_fleet.results import EpisodeResult
from maru_fleet.session.judge import EpisodeJudge
from maru_fleet.session.plan import PlannedEpisode


@dataclass(frozen=True)
class SessionIdentity:
    """What every line of one session's results file carries besides the episode itself."""

    session_id: str
    software_version: str
    config_hash: str


def episode_result(
    judge: EpisodeJudge,
    planned: PlannedEpisode,
    method: str,
    identity: SessionIdentity,
    started_at: datetime,
    ended_at: datetime,
) -> EpisodeResult:
    """The results line of a judged episode; starts are where the robots actually were."""
    if not judge.done or judge.verdict == "aborted":
        raise ValueError(f"episode {planned.index} has no verdict to record ({judge.verdict})")
    starts = planned.starts if judge.starts is None else np.where(np.isnan(judge.starts), planned.starts, judge.starts)
    min_distance = judge.min_distance if np.isfinite(judge.min_distance) else judge.closest_any
    if not np.isfinite(min_distance):
        raise ValueError(f"episode {planned.index}: no two robots were ever seen together")
    return EpisodeResult(
        session_id=identity.session_id,
        method=method,
        index=planned.index,
        kind=planned.kind,
        outcome=judge.verdict,
        time=max(judge.elapsed, 0.0),
        robot_ids=list(judge.robot_ids),
        robot_times=judge.robot_times(),
        extra_times=[float(x) for x in judge.extra_times()],
        min_distance=float(min_distance),
        starts=[(float(x), float(y)) for x, y in starts],
        goals=[(float(x), float(y)) for x, y in judge.goals],
        software_version=identity.software_version,
        config_hash=identity.config_hash,
        started_at=started_at,
        ended_at=ended_at,
    )
