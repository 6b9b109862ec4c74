"""Schedule files under the data directory: one schedule.json per schedule.

Paths are relative to the data directory (the row holds it, so the directory can move).
"""

from __future__ import annotations

SCHEDULE_DIR = "schedules"


def schedule_dir(schedule_id: int) -> str:
    """Return the schedule's directory, relative to the data directory."""
    return f"{SCHEDULE_DIR}/{schedule_id}"


def schedule_relpath(schedule_id: int) -> str:
    """Return the relative path of the schedule's schedule.json."""
    return f"{schedule_dir(schedule_id)}/schedule.json"
