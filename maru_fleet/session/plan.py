"""What a session will run: its episodes in order, and whether they chain or stand alone.

A continuous session chains episodes (the goals of one are the starts of the next, robots never
reset); a batch runs independent instances, each preceded by a reposition to its starts. The
plan is plain arrays so that the session core does not depend on where instances come from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CROSSING_TOLERANCE = 1e-6  # goals this close to -starts make a Crossing episode


@dataclass(frozen=True)
class PlannedEpisode:
    """One episode of the plan: its index in the instance set, kind, starts and goals (N, 2)."""

    index: int
    kind: str
    starts: np.ndarray
    goals: np.ndarray


@dataclass(frozen=True)
class SessionPlan:
    """Episodes in the order they run; `continuous`: each starts where the previous stopped."""

    episodes: tuple[PlannedEpisode, ...]
    continuous: bool
    source: str

    @property
    def robots(self) -> int:
        return int(self.episodes[0].starts.shape[0])

    def remaining(self, done: set[int]) -> list[PlannedEpisode]:
        """Episodes not yet in the results file, in order (a resumed session starts at the first)."""
        return [e for e in self.episodes if e.index not in done]


def episode_kind(starts: np.ndarray, goals: np.ndarray) -> str:
    """Crossing when every goal is the antipode of its start, else Random (a chain alternates)."""
    return "crossing" if np.allclose(goals, -starts, atol=CROSSING_TOLERANCE) else "random"


def make_plan(starts: np.ndarray, goals: np.ndarray, kind: str, source: str) -> SessionPlan:
    """Plan from (E, N, 2) starts and goals; kind "alternating" makes a continuous session."""
    starts = np.asarray(starts, dtype=np.float64)
    goals = np.asarray(goals, dtype=np.float64)
    if starts.ndim != 3 or starts.shape != goals.shape or starts.shape[-1] != 2 or not len(starts):
        raise ValueError(f"starts {starts.shape} and goals {goals.shape} must both be (E, N, 2), E >= 1")
    continuous = kind == "alternating"
    if continuous and not np.allclose(starts[1:], goals[:-1]):
        raise ValueError(f"{source}: a continuous session needs each episode to start at the previous goals")
    episodes = tuple(
        PlannedEpisode(
            index=k,
            kind=episode_kind(s, g) if continuous or kind not in ("crossing", "random") else kind,
            starts=s,
            goals=g,
        )
        for k, (s, g) in enumerate(zip(starts, goals))
    )
    return SessionPlan(episodes, continuous, source)
