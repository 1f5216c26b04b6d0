"""Versioned, dated calibration files: round trips, refusals with clear messages, age warnings."""

from __future__ import annotations

import json
import logging
from datetime import datetime, timedelta, timezone

import pytest

from calibration.camera import CameraIntrinsics
from calibration.files import load_or_warn
from calibration.projector import ProjectorCalibration
from calibration.table import TableHomography
from calibration.wheels import DEFAULT_WHEELS, WheelModel

IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
SAMPLES = [
    CameraIntrinsics.pinhole(1280, 720, 1000.0, (-0.3, 0.1, 0.0, 0.0, 0.0)),
    TableHomography(homography=IDENTITY, rms=0.001, points=6),
    ProjectorCalibration.from_scale(98.0),
    WheelModel(robot_id=2, a=40.0),
]


@pytest.mark.parametrize("calibration", SAMPLES, ids=lambda c: type(c).__name__)
def test_round_trip_keeps_version_and_date(tmp_path, calibration) -> None:
    path = tmp_path / "cal.json"
    calibration.save(path)
    data = json.loads(path.read_text())
    assert data["version"] == 1
    assert datetime.fromisoformat(data["date"]) <= datetime.now(timezone.utc)
    assert type(calibration).load(path) == calibration


@pytest.mark.parametrize("calibration", SAMPLES, ids=lambda c: type(c).__name__)
def test_wrong_version_is_refused_by_name(tmp_path, calibration) -> None:
    path = tmp_path / "cal.json"
    data = json.loads(calibration.model_dump_json())
    path.write_text(json.dumps({**data, "version": 7}))
    with pytest.raises(ValueError, match=rf"{path}: {type(calibration).KIND} version 7 is not the supported version 1; re"):
        type(calibration).load(path)


def test_malformed_files_are_refused_with_the_field_named(tmp_path) -> None:
    path = tmp_path / "camera.json"
    good = json.loads(SAMPLES[0].model_dump_json())
    path.write_text(json.dumps({**good, "matrix": [[1, 0], [0, 1]]}))
    with pytest.raises(ValueError, match=r"malformed camera calibration \(matrix\.0\.2: Field required.*maru calibrate camera"):
        CameraIntrinsics.load(path)
    path.write_text(json.dumps({**good, "distortion": [0.1, 0.2]}))
    with pytest.raises(ValueError, match=r"distortion: Value error, OpenCV takes 4, 5, 8, 12 or 14 .* not 2"):
        CameraIntrinsics.load(path)
    path.write_text(json.dumps({**good, "focal": 3}))
    with pytest.raises(ValueError, match=r"focal: Extra inputs"):
        CameraIntrinsics.load(path)
    path.write_text("[1, 2]")
    with pytest.raises(ValueError, match="expected a JSON object"):
        CameraIntrinsics.load(path)
    path.write_text("{truncated")
    with pytest.raises(ValueError, match="cannot read the camera calibration"):
        CameraIntrinsics.load(path)
    singular = {**json.loads(SAMPLES[1].model_dump_json()), "homography": [[1, 0, 0], [2, 0, 0], [0, 0, 1]]}
    path.write_text(json.dumps(singular))
    with pytest.raises(ValueError, match="singular"):
        TableHomography.load(path)


def test_age_and_staleness() -> None:
    now = datetime(2026, 3, 1, tzinfo=timezone.utc)
    fresh = TableHomography(homography=IDENTITY, date=(now - timedelta(days=2)).isoformat())
    old = TableHomography(homography=IDENTITY, date=(now - timedelta(days=45)).isoformat())
    assert fresh.age_days(now) == pytest.approx(2.0)
    assert not fresh.is_stale(now) and old.is_stale(now)
    assert DEFAULT_WHEELS.age_days() is None and not DEFAULT_WHEELS.is_stale()


def test_missing_and_stale_files_warn_clearly(tmp_path, caplog) -> None:
    caplog.set_level(logging.WARNING, logger="calibration.files")
    assert load_or_warn(TableHomography, None, "no positions") is None
    assert load_or_warn(TableHomography, tmp_path / "nope.json", "no positions") is None
    stale = TableHomography(homography=IDENTITY, date="2020-01-01T00:00:00+00:00")
    stale.save(tmp_path / "table.json")
    assert load_or_warn(TableHomography, tmp_path / "table.json", "no positions") == stale
    messages = [r.getMessage() for r in caplog.records]
    assert messages[0] == "no table calibration configured: no positions; recalibrate the table (`maru calibrate table`)"
    assert "nope.json is missing: no positions" in messages[1]
    assert "is stale: fitted 2020-01-01" in messages[2] and "limit 30" in messages[2]
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(ValueError, match="version None"):
        load_or_warn(TableHomography, tmp_path / "bad.json", "no positions")
