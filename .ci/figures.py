"""Print the figures table of one CI run from the records its tests wrote.

Usage: ``python3 .ci/figures.py DIR`` (``DIR`` defaults to ``$ROADLOAD_FIGURES_DIR``). Tests
write one JSON record per measured number (``tests/hardening/figures.py``); this folds the
records of each figure (a sum of counts, or the largest of latencies) and prints one table:
first the rows the hardening issue asks for, in its order, each marked "not recorded" when no
test of this run measured it, then any other figure. It fails only on an unreadable record,
never on a missing one: which suites ran is `.ci/run`'s business.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

EXPECTED: tuple[str, ...] = (
    "bad inputs tried",
    "bad inputs rejected",
    "fuzz examples run",
    "fuzz 5xx responses",
    "fuzz schema mismatches",
    "role × route cells checked",
    "limit refusals checked",
    "faults injected",
    "faults survived",
    "peak API memory per hostile request",
    "hostile uploads refused",
    "load p50 idle",
    "load p95 idle",
    "load p99 idle",
    "load errors idle",
    "load p50 busy",
    "load p95 busy",
    "load p99 busy",
    "load errors busy",
    "load p95 busy / idle",
    "load service p95 idle",
    "load service p95 busy",
    "load generator late > 20 ms idle",
    "load generator late > 20 ms busy",
    # written by .ci/run itself (.ci/record_figure.py), not by a test
    "full suite time",
    "quick loop time",
)
"""Rows printed even when absent, so a suite that silently stopped recording shows."""


@dataclass
class Row:
    """The records of one figure, folded."""

    figure: str
    combine: str
    unit: str = ""
    values: list[float] = field(default_factory=list)
    # Values by where they come from; one test may record once per case.
    contexts: dict[str, list[float]] = field(default_factory=dict)

    def fold(self, values: list[float]) -> float:
        """Return the sum, or the largest value for ``combine="max"``."""
        return max(values) if self.combine == "max" else sum(values)

    def total(self) -> float:
        """Return the fold of every value."""
        return self.fold(self.values)

    def sources(self) -> str:
        """Return ``context: value`` per context, folded, in alphabetical order."""
        return ", ".join(f"{c}: {_number(self.fold(v))}" for c, v in sorted(self.contexts.items()))


def load(directory: Path) -> dict[str, Row]:
    """Return the folded rows of every ``*.json`` record in ``directory``."""
    rows: dict[str, Row] = {}
    for path in sorted(directory.glob("*.json")):
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
            figure = str(record["figure"])
            value = float(record["value"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise SystemExit(f"figures: unreadable record {path}: {exc}") from None
        row = rows.setdefault(
            figure, Row(figure, str(record.get("combine", "sum")), str(record.get("unit", "")))
        )
        row.values.append(value)
        context = str(record.get("context", ""))
        if context:
            row.contexts.setdefault(context, []).append(value)
    return rows


def _number(value: float) -> str:
    if value == int(value) and abs(value) < 1e15:
        return str(int(value))
    return f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"


def table(rows: dict[str, Row]) -> str:
    """Return the table as text, expected rows first."""
    names = list(EXPECTED) + sorted(set(rows) - set(EXPECTED))
    lines = []
    for name in names:
        row = rows.get(name)
        if row is None:
            lines.append((name, "not recorded", ""))
            continue
        value = _number(row.total()) + (f" {row.unit}" if row.unit else "")
        how = "max" if row.combine == "max" else "sum"
        detail = f"{how} of {len(row.values)}: {row.sources()}" if row.contexts else ""
        lines.append((name, value, detail))
    width = max(len(name) for name, _, _ in lines)
    value_width = max(len(value) for _, value, _ in lines)
    out = [f"{'figure':<{width}}  {'value':>{value_width}}  from", "-" * (width + value_width + 8)]
    out += [f"{n:<{width}}  {v:>{value_width}}  {d}".rstrip() for n, v, d in lines]
    return "\n".join(out)


def main(argv: list[str]) -> int:
    """Print the table of the records in ``argv[1]`` (or ``$ROADLOAD_FIGURES_DIR``)."""
    target = argv[1] if len(argv) > 1 else os.environ.get("ROADLOAD_FIGURES_DIR", "")
    if not target:
        print("usage: figures.py DIR (or set ROADLOAD_FIGURES_DIR)", file=sys.stderr)
        return 2
    directory = Path(target)
    rows = load(directory) if directory.is_dir() else {}
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
