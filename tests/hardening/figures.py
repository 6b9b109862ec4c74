"""Figure records: numbers a test measured, for the table `.ci/run` prints at its end.

A test calls `record`; when ``ROADLOAD_FIGURES_DIR`` names a directory (``.ci/run`` sets it),
one JSON file per call is written there, and ``.ci/figures.py`` folds them into one table.
Outside CI nothing is written, so a plain ``pytest`` leaves no files behind.

A record is ``{"figure", "value", "unit", "context", "combine"}``: records of one figure are
summed (``combine="sum"``: counts such as examples run, on several backends) or the largest
is shown (``combine="max"``: a latency, the worse of several runs); ``context`` says where a
value comes from (a backend, a setup) and is listed beside the total.
"""

from __future__ import annotations

import json
import os
import re
import uuid
from pathlib import Path
from typing import Literal

ENV_VAR = "ROADLOAD_FIGURES_DIR"


def figures_dir() -> Path | None:
    """Return the directory records go to, or None when figures are not collected."""
    value = os.environ.get(ENV_VAR)
    return Path(value) if value else None


def record(
    figure: str,
    value: float,
    *,
    unit: str = "",
    context: str = "",
    combine: Literal["sum", "max"] = "sum",
) -> Path | None:
    """Write one figure record; return its file (None when not collecting).

    Parameters
    ----------
    figure : str
        The row of the table, e.g. ``"fuzz examples run"``. Rows `.ci/figures.py` expects
        are listed there; any other name gets a row of its own.
    value : float
        The number.
    unit : str
        Shown after the number, e.g. ``"ms"``.
    context : str
        Where the number comes from, e.g. ``"sqlite"`` or ``"embedded, busy"``.
    combine : {"sum", "max"}
        How records of the same figure are folded.
    """
    directory = figures_dir()
    if directory is None:
        return None
    directory.mkdir(parents=True, exist_ok=True)
    slug = re.sub(r"[^a-z0-9]+", "-", figure.lower()).strip("-") or "figure"
    path = directory / f"{slug}-{uuid.uuid4().hex[:12]}.json"
    body = {
        "figure": figure,
        "value": float(value),
        "unit": unit,
        "context": context,
        "combine": combine,
    }
    # Written under a temporary name and renamed, so the table never reads half a record.
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(body), encoding="utf-8")
    tmp.replace(path)
    return path
