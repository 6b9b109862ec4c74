"""Print the quick loop's time as the full run measured it, in seconds.

Usage: ``python3 .ci/quick_loop_time.py JUNIT_XML``. The quick loop (``pytest -m "not slow"``)
is a subset of the full suite, so instead of running it a second time (about 2.7 min of CI),
its time is the sum of the durations the full run's JUnit report gives its tests (setup, call
and teardown), plus the time to collect it. The tests are those ``pytest --collect-only -m
"not slow"`` lists. The figure leaves out what only a separate run would pay (interpreter
start, its own session fixtures' first set-up is inside the first test's time either way).
"""

from __future__ import annotations

import subprocess
import sys
import time
import xml.etree.ElementTree as ET


def junit_id(nodeid: str) -> tuple[str, str]:
    """Return the (classname, name) JUnit gives the test of a pytest node id."""
    path, *rest = nodeid.split("::")
    module = path.removesuffix(".py").replace("/", ".")
    *classes, name = rest
    return ".".join([module, *classes]), name


def main(argv: list[str]) -> int:
    """Print the quick loop's time; return 0, or 1 when a quick test has no duration."""
    report = ET.parse(argv[0]).getroot()
    times: dict[tuple[str, str], float] = {}
    for case in report.iter("testcase"):
        times[(case.get("classname", ""), case.get("name", ""))] = float(case.get("time", 0))
    started = time.monotonic()
    listed = subprocess.run(
        [sys.executable, "-m", "pytest", "--collect-only", "-q", "-m", "not slow"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    collect_s = time.monotonic() - started
    ids = [line for line in listed.splitlines() if "::" in line]
    missing = [i for i in ids if junit_id(i) not in times]
    if missing:
        print(f"quick_loop_time: {len(missing)} quick tests not in the report, e.g. {missing[0]}")
        return 1
    total = collect_s + sum(times[junit_id(i)] for i in ids)
    print(f"{total:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
