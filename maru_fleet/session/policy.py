"""What the session does after each outcome: go on, reposition first, or hold and ask.

Defaults: after a success go on; after a collision or a timeout drive every robot to the next
starts first (in a continuous session they stopped short); a tipped or lost robot needs hands on
the table, so the fleet holds until the operator resumes.
"""

from __future__ import annotations

from typing import Literal, get_args

from pydantic import BaseModel, ConfigDict

Action = Literal["continue", "reposition", "pause"]
JUDGED = ("success", "collision", "timeout", "tipped", "lost")


class PolicyError(ValueError):
    """A policy the operator wrote that cannot be used; says the accepted form."""


class OutcomePolicy(BaseModel):
    """Action per outcome; `continue` in a batch still repositions (every batch episode does)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    success: Action = "continue"
    collision: Action = "reposition"
    timeout: Action = "reposition"
    tipped: Action = "pause"
    lost: Action = "pause"

    def action(self, outcome: str) -> Action:
        return getattr(self, outcome)

    @classmethod
    def parse(cls, text: str | None) -> OutcomePolicy:
        """`collision=pause,timeout=continue` over the defaults; an empty text keeps them."""
        updates: dict[str, str] = {}
        for item in filter(None, (part.strip() for part in (text or "").split(","))):
            outcome, sep, action = (s.strip() for s in item.partition("="))
            if not sep or outcome not in JUDGED or action not in get_args(Action):
                raise PolicyError(
                    f"--on {item!r}: write OUTCOME=ACTION, OUTCOME one of {', '.join(JUDGED)}, "
                    f"ACTION one of {', '.join(get_args(Action))}"
                )
            updates[outcome] = action
        return cls(**updates)
