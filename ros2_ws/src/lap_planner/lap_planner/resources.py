"""Where the packaged data (config/, tracks/) lives: in the source tree (editable install) or
in ``share/lap_planner`` of an installed prefix (colcon / ament)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE = "lap_planner"


def _candidates(kind: str):
    yield Path(__file__).resolve().parent.parent / kind            # source tree
    prefixes = [sys.prefix] + os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)
    for prefix in filter(None, prefixes):
        yield Path(prefix) / "share" / PACKAGE / kind


def resource_dir(kind: str) -> Path:
    """The first existing ``kind`` folder (``config`` or ``tracks``)."""
    for cand in _candidates(kind):
        if cand.is_dir():
            return cand
    raise FileNotFoundError(f"lap_planner data folder '{kind}' not found")


def resource_path(kind: str, name: str) -> Path:
    return resource_dir(kind) / name
