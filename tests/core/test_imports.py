"""The numerical core stays a pure library (ARCHITECTURE.md layering)."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

FORBIDDEN = (
    "fastapi",
    "starlette",
    "sqlalchemy",
    "alembic",
    "celery",
    "kombu",
    "redis",
    "plotly",
    "uvicorn",
    "roadload_service",
    "roadload_worker",
    "roadload_cli",
)
ROOT = Path(__file__).resolve().parents[2]


def test_import_roadload_pulls_in_no_service_layer() -> None:
    code = (
        "import sys, roadload\n"
        f"bad = sorted({{m.split('.')[0] for m in sys.modules}} & set({FORBIDDEN!r}))\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"import roadload loaded: {out.stdout.strip()}"


def test_import_contracts_hold() -> None:
    exe = shutil.which("lint-imports")
    if exe is None:
        pytest.fail("lint-imports (import-linter, a test dependency) is not installed")
    out = subprocess.run([exe], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def test_readme_test_command_is_what_ci_runs() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    blocks = [b.split("```", 1)[0] for b in readme.split("```bash\n")[1:3]]
    assert len(blocks) == 2, "README must start with two command blocks (run, test)"
    test_command = blocks[1].strip()
    assert "pytest" in test_command
    assert test_command in ci, ".ci/run must call the README's test command verbatim"
