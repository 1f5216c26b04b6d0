"""One episode's robot states and goals, cut out of a recording by the goals' episode ids."""

from __future__ import annotations

import os

from maru_fleet.keys import Keys
from maru_fleet.messages import FleetSnapshot, Goal
from maru_fleet.recording.reader import RecordingReader
from maru_fleet.recording.schemas import TopicTable, schema_name


class EpisodeNotRecorded(ValueError):
    """The recording holds no goals for the episode asked for."""


def episode_from_recording(
    path: str | os.PathLike[str], episode_id: int, prefix: str | None = None
) -> tuple[list[FleetSnapshot], list[Goal]]:
    """Snapshots from the first goal of ``episode_id`` until the first goal of a later episode.

    The prefix is taken from the recording's goal topics unless given.
    """
    snapshots: list[tuple[int, FleetSnapshot]] = []
    goals: list[tuple[int, Goal]] = []
    tables: dict[str, TopicTable] = {}
    wanted = {schema_name(FleetSnapshot), schema_name(Goal)}
    for message in RecordingReader(path).messages(schemas=wanted):
        if isinstance(message.value, FleetSnapshot):
            snapshots.append((message.log_ns, message.value))
        elif isinstance(message.value, Goal):
            goal_prefix = message.topic.split("/robot/")[0]
            table = tables.setdefault(goal_prefix, TopicTable(Keys(goal_prefix)))
            if (prefix is None or goal_prefix == prefix) and table.model_for(message.topic) is Goal:
                goals.append((message.log_ns, message.value))
    mine = [(t, g) for t, g in goals if g.episode_id == episode_id]
    if not mine:
        known = sorted({g.episode_id for _, g in goals})
        listing = ", ".join(map(str, known[:20])) or "none"
        raise EpisodeNotRecorded(f"{path}: no goals of episode {episode_id} (episodes recorded: {listing})")
    start = min(t for t, _ in mine)
    later = [t for t, g in goals if g.episode_id > episode_id and t >= start]
    end = min(later) if later else None
    window = [s for t, s in snapshots if t >= start and (end is None or t < end)]
    latest: dict[int, Goal] = {}
    for _, goal in sorted(mine, key=lambda item: item[0]):
        latest[goal.robot_id] = goal
    return window, [latest[i] for i in sorted(latest)]
