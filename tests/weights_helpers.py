"""A weights file for tests: the shipped file's authors' ("published") entries only.

Tests that add, list or default named configurations start from it, so what they expect does
not change whenever a tuning run ships a new configuration.
"""

from __future__ import annotations

import json
from pathlib import Path

from maru_fleet.navigation import presets


def published_weights_file(path: Path) -> Path:
    """Write the shipped published entries, each its setting's default, to `path`."""
    entries = [
        {**e.model_dump(exclude_none=True), "default": True}
        for e in presets.load_entries()
        if e.name == presets.PUBLISHED
    ]
    path.write_text(json.dumps({"format": presets.WEIGHTS_FORMAT, "entries": entries}, indent=1) + "\n")
    return path
