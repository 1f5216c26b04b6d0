"""Supervisor: prefixed logs in one place, restart with backoff after a crash, stop everything."""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

from deploy.launcher import BackoffPolicy, ChildSpec, Supervisor

SLEEPER = [sys.executable, "-c", "import time, sys\nprint('up', flush=True)\nwhile True: time.sleep(0.1)"]
CRASHER = [sys.executable, "-c", "print('crashing', flush=True); raise SystemExit(3)"]


def wait_for(predicate, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def test_restart_after_sigkill_and_logs_gathered(tmp_path: Path) -> None:
    sup = Supervisor(tmp_path, policy=BackoffPolicy(first=0.1, cap=0.4, healthy=5.0))
    try:
        sup.start(ChildSpec("agent-3", SLEEPER))
        sup.start(ChildSpec("flaky", CRASHER))
        sup.start(ChildSpec("once", CRASHER, restart=False))
        first = sup.pid("agent-3")
        assert wait_for(lambda: "up" in (tmp_path / "agent-3.log").read_text())
        os.kill(first, signal.SIGKILL)
        assert wait_for(lambda: sup.restarts("agent-3") == 1 and sup.running("agent-3"))
        assert sup.pid("agent-3") != first
        assert wait_for(lambda: sup.restarts("flaky") >= 3)
        assert sup.restarts("once") == 0
    finally:
        sup.close()
    combined = (tmp_path / "all.log").read_text()
    assert "[agent-3] up" in combined and "[flaky] crashing" in combined
    assert "agent-3: killed by SIGKILL" in combined and "restarting in 0.1 s" in combined
    assert "once: exited with code 3" in combined and "not restarted" in combined
    delays = [e.text for e in sup.events if e.name == "flaky" and "restarting" in e.text]
    assert ["0.1 s" in delays[0], "0.2 s" in delays[1], "0.4 s" in delays[2]] == [True] * 3, delays
    assert not sup.running("agent-3")
