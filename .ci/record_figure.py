"""Write one figure record from ``.ci/run`` itself, e.g. the time a step took.

Usage: ``python3 .ci/record_figure.py FIGURE VALUE [--unit U] [--context TEXT]``. The record
goes to ``$ROADLOAD_FIGURES_DIR`` in the format the tests write (``tests/hardening/figures.py``),
so ``.ci/figures.py`` prints it in the same table. Without that variable it writes nothing and
says so; it never fails the run for a figure.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root: tests/

from tests.hardening.figures import ENV_VAR, record


def main(argv: list[str] | None = None) -> int:
    """Write the record; return 0."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("figure")
    parser.add_argument("value", type=float)
    parser.add_argument("--unit", default="")
    parser.add_argument("--context", default="")
    args = parser.parse_args(argv)
    path = record(args.figure, args.value, unit=args.unit, context=args.context)
    if path is None:
        print(f"record_figure: {ENV_VAR} is not set; {args.figure!r} not recorded")
    return 0


if __name__ == "__main__":
    sys.exit(main())
