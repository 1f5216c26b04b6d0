"""Episodes from either kind of results file, in the one shape the statistics need.

Session results (``maru_fleet.results``, one JSON line per episode) and batch evaluations
(``maru eval --json``: one object per method, episodes by index) both become ``Episode`` rows.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from maru_fleet.results import OUTCOMES, ResultsFileError, read_results

ALTERNATING = "alternating"
UNKNOWN_KIND = "unknown"


@dataclass(frozen=True)
class Episode:
    """One episode: ``extra_time`` is the mean over its robots, failures counted at the limit."""

    method: str
    robots: int
    kind: str
    index: int
    outcome: str
    extra_time: float
    time: float
    source: str
    instances: str = ""
    """The instance set as its file names it (batch evaluations); empty when not known."""

    @property
    def success(self) -> bool:
        return self.outcome == "success"

    @property
    def setting(self) -> tuple[int, str]:
        return (self.robots, self.kind)


class EpisodeFileError(ValueError):
    """A file the report cannot use; the message says which file and what to do."""


def _kind_from_label(label: str) -> str | None:
    text = label.lower()
    for kind in ("crossing", "random"):
        if kind in text:
            return kind
    if "alternating" in text or "continuous" in text:
        return ALTERNATING
    return None


def _eval_kind(data: dict[str, Any], path: Path) -> str:
    for field in ("kind", "instances", "instance_set"):
        value = data.get(field)
        if isinstance(value, str) and (kind := _kind_from_label(value)):
            return kind
    return _kind_from_label(path.stem) or UNKNOWN_KIND


def _episode_kind(kind: str, index: int) -> str:
    """A continuous chain alternates: even episodes are Crossing, odd ones Random-like."""
    if kind == ALTERNATING:
        return "crossing" if index % 2 == 0 else "random"
    return kind


def _from_eval(data: dict[str, Any], path: Path) -> list[Episode]:
    try:
        method = str(data["method"])
        robots = int(data["robots"])
        rows = data["episodes"]
    except (KeyError, TypeError, ValueError) as error:
        raise EpisodeFileError(f"{path}: not a `maru eval --json` file (missing or bad {error})") from None
    kind = _eval_kind(data, path)
    instances = str(data.get("instances", ""))
    episodes = []
    for number, row in enumerate(rows, start=1):
        try:
            outcome = str(row["outcome"])
            if outcome not in OUTCOMES:
                raise ValueError(f"outcome {outcome!r}")
            index = int(row["index"])
            episodes.append(
                Episode(method, robots, _episode_kind(kind, index), index, outcome,
                        float(row["extra_time"]), float(row["time"]), str(path), instances)
            )
        except (KeyError, TypeError, ValueError) as error:
            raise EpisodeFileError(f"{path}: episode entry {number} is not usable (bad {error})") from None
    return episodes


def load_episodes(path: str | os.PathLike[str]) -> list[Episode]:
    """Rows of one file, whichever of the two formats it is."""
    path = Path(path)
    if not path.is_file():
        raise EpisodeFileError(f"{path}: no such file")
    text = path.read_text(encoding="utf-8", errors="replace")
    try:
        whole = json.loads(text)
    except ValueError:
        whole = None
    if isinstance(whole, dict) and "episodes" in whole:
        return _from_eval(whole, path)
    try:
        results = read_results(path)
    except ResultsFileError as error:
        raise EpisodeFileError(str(error)) from None
    return [
        Episode(r.method, r.robots, r.kind, r.index, r.outcome, r.extra_time, r.time, str(path))
        for r in results
    ]


def load_many(paths: Iterable[str | os.PathLike[str]]) -> list[Episode]:
    """Rows of several files; the same episode of the same method twice is an error, not data."""
    seen: dict[tuple[str, int, str, int], str] = {}
    episodes: list[Episode] = []
    for path in paths:
        for episode in load_episodes(path):
            key = (episode.method, episode.robots, episode.kind, episode.index)
            if key in seen:
                raise EpisodeFileError(
                    f"{episode.source}: episode {episode.index} of {episode.method} (N={episode.robots}, "
                    f"{episode.kind}) is also in {seen[key]}; pass only one of the two files"
                )
            seen[key] = episode.source
            episodes.append(episode)
    return episodes
