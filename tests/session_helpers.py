"""Shared by the session tests: `maru session` as a real process, and cleaning up after a kill."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def session_argv(*args: str) -> list[str]:
    """`maru session ARGS` run as the launcher runs any command module (no CLI registration needed)."""
    return [sys.executable, "-m", "deploy.launcher", "deploy.commands.session_cmd", "session", *map(str, args)]


def start_session(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        session_argv(*args), cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        stdin=subprocess.DEVNULL, env={**os.environ, "PYTHONUNBUFFERED": "1", "COLUMNS": "120"},
    )


def run_session(*args: str, timeout: float = 150.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        session_argv(*args), cwd=REPO, capture_output=True, text=True, timeout=timeout,
        stdin=subprocess.DEVNULL, env={**os.environ, "COLUMNS": "120"},
    )


def kill_orphans(log_dir: Path) -> list[int]:
    """SIGKILL the fleet children a killed session left behind (their pids are in its log)."""
    text = (log_dir / "all.log").read_text() if (log_dir / "all.log").exists() else ""
    pids = [int(p) for p in re.findall(r"\bpid (\d+)\)", text)]
    for pid in pids:
        try:
            os.killpg(pid, signal.SIGKILL)  # each child leads its own process group
        except ProcessLookupError:
            pass
    return pids
