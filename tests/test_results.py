"""Results files: round trip, corrupt lines named by number, resume bookkeeping, config hash."""

from __future__ import annotations

import json
from datetime import datetime, timedelta, timezone
from pathlib import Path

import pytest
from pydantic import BaseModel, ValidationError

from maru_fleet.results import (
    DuplicateEpisodeError,
    EpisodeResult,
    ResultsFileError,
    ResultsWriter,
    completed_indices,
    config_hash,
    new_session_id,
    read_results,
    software_version,
)

T0 = datetime(2026, 1, 2, 3, 4, 5, tzinfo=timezone.utc)


def episode(index: int, method: str = "wnum", outcome: str = "success", **changes: object) -> EpisodeResult:
    fields: dict[str, object] = dict(
        session_id="s-1",
        method=method,
        index=index,
        kind="crossing" if index % 2 == 0 else "random",
        outcome=outcome,
        time=12.5 + index,
        robot_ids=[1, 2, 3],
        robot_times=[10.0, 11.5, None if outcome != "success" else 12.0],
        extra_times=[0.5, 1.0, 1.5 + index],
        min_distance=0.42,
        starts=[(1.5, 0.0), (-0.75, 1.3), (-0.75, -1.3)],
        goals=[(-1.5, 0.0), (0.75, -1.3), (0.75, 1.3)],
        software_version="0.1.0+gabc",
        config_hash="0123456789abcdef",
        started_at=T0 + timedelta(minutes=index),
        ended_at=T0 + timedelta(minutes=index, seconds=13),
    )
    fields.update(changes)
    return EpisodeResult.model_validate(fields)


def test_round_trip_keeps_every_field(tmp_path: Path) -> None:
    path = tmp_path / "session.jsonl"
    written = [episode(0), episode(1, outcome="timeout"), episode(2, outcome="tipped")]
    with ResultsWriter(path) as writer:
        for result in written:
            writer.append(result)
    assert read_results(path) == written
    assert len(path.read_text().splitlines()) == 3
    assert written[1].extra_time == pytest.approx((0.5 + 1.0 + 2.5) / 3)
    assert written[0].robots == 3


def test_each_line_is_on_disk_as_soon_as_append_returns(tmp_path: Path) -> None:
    path = tmp_path / "session.jsonl"
    writer = ResultsWriter(path)
    writer.append(episode(0))
    # Another reader sees the line before the writer is closed (flushed + fsynced per episode).
    assert [r.index for r in read_results(path)] == [0]
    writer.append(episode(1))
    assert [r.index for r in read_results(path)] == [0, 1]
    writer.close()
    writer.close()


@pytest.mark.parametrize(
    ("bad_line", "expected"),
    [
        ("{not json", "not valid JSON"),
        (json.dumps({"hello": 1}), "not an episode result"),
        ("__outcome__", "outcome"),
        ("__robots__", "3 entries for 4 robots"),
    ],
)
def test_corrupt_line_is_reported_with_its_number(tmp_path: Path, bad_line: str, expected: str) -> None:
    good = [episode(i).model_dump_json() for i in range(4)]
    if bad_line == "__outcome__":
        bad_line = episode(9).model_dump_json().replace('"success"', '"exploded"')
    elif bad_line == "__robots__":
        bad_line = episode(9).model_dump_json().replace('"robot_ids":[1,2,3]', '"robot_ids":[1,2,3,4]')
    path = tmp_path / "bad.jsonl"
    path.write_text("\n".join([good[0], good[1], bad_line, good[2], good[3]]) + "\n")
    with pytest.raises(ResultsFileError) as caught:
        read_results(path)
    assert caught.value.line == 3
    assert f"{path}:3:" in str(caught.value)
    assert expected in str(caught.value)


def test_torn_last_line_is_named_and_resume_drops_it(tmp_path: Path) -> None:
    path = tmp_path / "session.jsonl"
    with ResultsWriter(path) as writer:
        writer.append(episode(0))
        writer.append(episode(1))
    whole = episode(2).model_dump_json()
    with open(path, "a") as handle:  # a crash in the middle of writing episode 2
        handle.write(whole[: len(whole) // 2])
    with pytest.raises(ResultsFileError) as caught:
        read_results(path)
    assert caught.value.line == 3 and "--resume" in str(caught.value)
    assert completed_indices(path) == {0, 1}

    with ResultsWriter(path) as writer:  # the resumed session redoes episode 2
        writer.append(episode(2))
    assert [r.index for r in read_results(path)] == [0, 1, 2]


def test_a_whole_last_line_cut_before_its_newline_still_counts(tmp_path: Path) -> None:
    path = tmp_path / "session.jsonl"
    path.write_text(episode(0).model_dump_json() + "\n" + episode(1).model_dump_json())
    assert [r.index for r in read_results(path)] == [0, 1]
    assert completed_indices(path) == {0, 1}
    with ResultsWriter(path) as writer:
        writer.append(episode(2))
    assert [r.index for r in read_results(path)] == [0, 1, 2]
    assert path.read_text().endswith("\n") and len(path.read_text().splitlines()) == 3


def test_resume_bookkeeping_never_counts_an_episode_twice(tmp_path: Path) -> None:
    path = tmp_path / "session.jsonl"
    assert completed_indices(path) == set()
    with ResultsWriter(path) as writer:
        for i in (0, 1, 2):
            writer.append(episode(i))
        writer.append(episode(0, method="vanilla"))
    assert completed_indices(path) == {0, 1, 2}
    assert completed_indices(path, method="vanilla") == {0}
    assert completed_indices(path, method="tmpc") == set()

    plan = range(6)
    with ResultsWriter(path) as writer:  # resumed: skips what is done, refuses a repeat
        done = completed_indices(path, method="wnum")
        for i in plan:
            if i not in done:
                writer.append(episode(i))
        with pytest.raises(DuplicateEpisodeError):
            writer.append(episode(4))
    indices = [r.index for r in read_results(path) if r.method == "wnum"]
    assert sorted(indices) == list(plan)
    assert len(indices) == len(set(indices))


def test_duplicate_lines_in_a_file_are_reported_with_both_numbers(tmp_path: Path) -> None:
    path = tmp_path / "twice.jsonl"
    line = episode(5).model_dump_json()
    path.write_text("\n".join([episode(4).model_dump_json(), line, line]) + "\n")
    with pytest.raises(ResultsFileError) as caught:
        read_results(path)
    assert caught.value.line == 3 and "line 2" in str(caught.value)


def test_model_rejects_inconsistent_or_versioned_results() -> None:
    with pytest.raises(ValidationError, match="schema version"):
        episode(0, v=2)
    with pytest.raises(ValidationError, match="ended_at"):
        episode(0, ended_at=T0 - timedelta(seconds=1))
    with pytest.raises(ValidationError):
        episode(0, started_at=datetime(2026, 1, 1))  # naive time: which clock?
    with pytest.raises(ValidationError):
        episode(0, extra_field=1)


class _Settings(BaseModel):
    method: str
    weights: dict[str, float]


def test_config_hash_is_stable_and_sensitive() -> None:
    a = _Settings(method="wnum", weights={"goal": 5.52, "obs": 15.09})
    reordered = {"weights": {"obs": 15.09, "goal": 5.52}, "method": "wnum"}
    assert config_hash(a) == config_hash(reordered)
    assert config_hash(a) != config_hash(_Settings(method="wnum", weights={"goal": 5.53, "obs": 15.09}))
    assert len(config_hash(a)) == 16 and int(config_hash(a), 16) >= 0


def test_session_id_and_version_are_usable() -> None:
    first, second = new_session_id(), new_session_id()
    assert first != second and first[:8].isdigit()
    assert software_version().startswith("0.1.0")
