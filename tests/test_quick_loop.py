"""The quick loop, ``pytest -m "not slow"``, leaves out the slow suites (tests/conftest.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# One file of each kind: real processes, kills, fuzzing, the browser, both databases, and the
# CLI file whose real-process tests sit beside quick ones.
PATHS = [
    "tests/e2e/test_durability.py",
    "tests/worker/test_faults.py",
    "tests/hardening/test_fuzz.py",
    "tests/frontend/test_dashboard.py",
    "tests/service/test_seed.py",
    "tests/cli/test_service_commands.py",
]


def _collected(marks: str) -> list[str]:
    command = [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider"]
    done = subprocess.run(
        [*command, "-m", marks, *PATHS],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert done.returncode in (0, 5), done.stdout + done.stderr  # 5: nothing collected
    return [line for line in done.stdout.splitlines() if "::" in line]


# It collects six suites in a pytest process of its own: CI's business, not the quick loop's.
@pytest.mark.slow
def test_the_quick_loop_leaves_out_the_slow_suites() -> None:
    quick = _collected("not slow")
    files = {line.split("::", 1)[0] for line in quick}
    assert files == {"tests/service/test_seed.py", "tests/cli/test_service_commands.py"}
    assert not [t for t in quick if "[postgresql" in t]  # SQLite only; CI runs both
    assert [t for t in quick if "[sqlite" in t]
    # The CLI's real serve/api/worker processes are out, its parser tests in.
    assert not [t for t in quick if "test_serve_" in t or "test_worker_command" in t]
    assert not [t for t in quick if "test_postgres_" in t]
    assert [t for t in quick if "test_backup_and_restore_round_trip" in t]
    assert [t for t in quick if "test_register_on_a_fresh_parser" in t]
