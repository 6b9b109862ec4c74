"""pyproject.toml's dependency floors exclude every version with a known advisory (issue 10).

Each floor names the advisories it shuts out; the test fails when a floor is lowered (or
removed) so that the last affected version is allowed again, and when the environment runs a
version below it. Raising a floor later (a new advisory) means adding it here too.
"""

from __future__ import annotations

import tomllib
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

PYPROJECT = Path(__file__).resolve().parents[2] / "pyproject.toml"

# name -> (last affected version, first fixed version, the advisories)
FLOORS: dict[str, tuple[str, str, str]] = {
    "python-multipart": (
        "0.0.31",
        "0.0.32",
        "CVE-2024-53981 (0.0.18), GHSA-wp53-j4wj-2cfg (0.0.22), GHSA-mj87-hwqh-73pj (0.0.26), "
        "GHSA-pp6c-gr5w-3c5g (0.0.27), CVE-2026-53537..53539 (0.0.30), CVE-2026-53540 (0.0.31)",
    ),
    "starlette": (
        "1.3.0",
        "1.3.1",
        "CVE-2024-47874 (0.40.0), CVE-2025-54121 (0.47.2), CVE-2025-62727 (0.49.1), "
        "CVE-2026-48710 (1.0.1), CVE-2026-54282 (1.3.0), CVE-2026-54283 (1.3.1)",
    ),
    "h11": ("0.15.0", "0.16.0", "CVE-2025-43859"),
    "pyjwt": (
        "2.12.1",
        "2.13.0",
        "CVE-2024-53861 (2.10.1), CVE-2026-32597 (2.12.0), CVE-2026-48522..48526 (2.13.0)",
    ),
    "fastapi": ("0.109.0", "0.109.1", "CVE-2024-24762"),
    "uvicorn": ("0.11.6", "0.11.7", "CVE-2020-7694, CVE-2020-7695"),
    "celery": ("5.2.1", "5.2.2", "CVE-2021-23727"),
    "redis": ("4.5.3", "4.5.4", "CVE-2023-28858, CVE-2023-28859"),
    "sqlalchemy": ("1.2.19", "1.3.0", "CVE-2019-7164, CVE-2019-7548"),
}


def _requirements() -> dict[str, Requirement]:
    doc = tomllib.loads(PYPROJECT.read_text(encoding="utf-8"))
    out = {}
    for line in doc["project"]["dependencies"]:
        req = Requirement(line)
        out[canonicalize_name(req.name)] = req
    return out


@pytest.mark.parametrize("name", sorted(FLOORS))
def test_floor_excludes_the_affected_versions(name: str) -> None:
    affected, fixed, advisories = FLOORS[name]
    req = _requirements().get(canonicalize_name(name))
    assert req is not None, f"{name} must be a direct dependency with a floor ({advisories})"
    assert not req.specifier.contains(affected, prereleases=True), (
        f"{req} allows {name} {affected}: {advisories}"
    )
    assert req.specifier.contains(fixed, prereleases=True) or any(
        Version(s.version) > Version(fixed) for s in req.specifier if s.operator == ">="
    ), f"{req} should admit the fixed {fixed}"


@pytest.mark.parametrize("name", sorted(FLOORS))
def test_the_installed_version_is_above_the_floor(name: str) -> None:
    _, fixed, advisories = FLOORS[name]
    try:
        installed = Version(version(name))
    except PackageNotFoundError:
        pytest.fail(f"{name} is not installed")
    assert installed >= Version(fixed), f"{name} {installed} is affected by {advisories}"


def test_the_check_has_teeth() -> None:
    # The old floor that let CVE-2024-53981 in would have been caught.
    assert Requirement("python-multipart>=0.0.9").specifier.contains(FLOORS["python-multipart"][0])
