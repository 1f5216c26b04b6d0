"""The operator's hold on a running session: pause, resume, abort, from any thread.

Signal handlers and key readers only flip these flags; the session loop looks at them every
fleet snapshot and does the stopping itself, so robots are stopped by one code path.
"""

from __future__ import annotations

import threading
from typing import Literal

State = Literal["running", "paused", "aborted"]


class SessionControl:
    """Thread-safe run state; `wait_resumed` blocks a paused session until resume or abort."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._state: State = "running"

    @property
    def state(self) -> State:
        with self._cond:
            return self._state

    def _set(self, state: State) -> None:
        with self._cond:
            if self._state != "aborted":
                self._state = state
            self._cond.notify_all()

    def pause(self) -> None:
        self._set("paused")

    def resume(self) -> None:
        self._set("running")

    def abort(self) -> None:
        self._set("aborted")

    @property
    def interrupted(self) -> bool:
        """True while paused or once aborted: a running episode must end now."""
        return self.state != "running"

    def wait_resumed(self, poll: float = 0.2) -> State:
        """Block while paused; returns "running" or "aborted"."""
        with self._cond:
            while self._state == "paused":
                self._cond.wait(poll)
            return self._state
