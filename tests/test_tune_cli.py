"""`maru tune --save NAME` end to end: the best trial lands in the given weights file, nowhere else."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from weights_helpers import published_weights_file

from maru_fleet.navigation import presets


def _maru(*args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-c", "from deploy.cli import main; main()", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=180)


@pytest.fixture()
def weights_file(tmp_path: Path) -> Path:
    return published_weights_file(tmp_path / "weights.json")


def test_save_round_trip_through_eval(tmp_path: Path, weights_file: Path) -> None:
    shipped = presets.WEIGHTS_PATH.read_bytes()
    proc = _maru("tune", "--method", "vanilla", "--robots", "3", "--trials", "1", "--episodes", "2",
                 "--seed", "5", "--save", "tiny-run", "--weights-file", str(weights_file))
    assert proc.returncode == 0, proc.stderr
    assert "saved as vanilla/holonomic/N=3 'tiny-run'" in proc.stdout and "not the default" in proc.stdout
    assert presets.WEIGHTS_PATH.read_bytes() == shipped
    entry = presets.weight_entry("vanilla", "holonomic", 3, weights_file, "tiny-run")
    assert entry.tuning is not None and (entry.tuning.trials, entry.tuning.seed) == (1, 5)
    assert "tuning seed 10005" in entry.tuning.instances
    assert presets.weight_entry("vanilla", "holonomic", 3, weights_file).name == "published"

    out = tmp_path / "r.json"
    proc = _maru("eval", "--method", "vanilla", "--robots", "3", "--instances", "random:1",
                 "--weights", "tiny-run", "--weights-file", str(weights_file), "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert data["weights_name"] == "tiny-run" and data["weights_source"] == (
        f"{entry.source} ({weights_file} vanilla/holonomic/N=3)"
    )


def test_default_flag_moves_the_setting_default(weights_file: Path) -> None:
    proc = _maru("tune", "--method", "tmpc", "--robots", "3", "--trials", "1", "--episodes", "2",
                 "--save", "mine", "--default", "--weights-file", str(weights_file))
    assert proc.returncode == 0, proc.stderr
    assert presets.weight_entry("tmpc", "holonomic", 3, weights_file).name == "mine"


@pytest.mark.parametrize(
    "args, fragment",
    [
        (("--save", "published"), "authors' weights"),
        (("--save", "Has Space"), "lower-case"),
        (("--default",), "--default needs --save NAME"),
    ],
)
def test_refused_before_any_trial(weights_file: Path, args: tuple[str, ...], fragment: str) -> None:
    proc = _maru("tune", "--method", "vanilla", "--robots", "3", "--weights-file", str(weights_file), *args)
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("maru tune: ") and fragment in proc.stderr
    assert "tuning vanilla" not in proc.stderr  # no study was started
    assert weights_file.read_bytes() == published_weights_file(weights_file.with_name("fresh.json")).read_bytes()
