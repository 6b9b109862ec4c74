"""Hostile and careless inputs to every JSON and CSV endpoint: the right 4xx, nothing stored.

Each case is one request that must be refused with a given status and a ``detail`` that names
the problem (a field, a unit, the rule broken). Around each, every table's row count and the
data directory's file list are compared: a refused request leaves no row and no file. The
case count goes to the CI figures table ("bad inputs tried and rejected").

Uploads of measurement files have their own bad-file cases (tests/service/estimations); here
only what does not depend on the file readers.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import Engine, MetaData, func, select

from roadload import reference_document
from roadload_service.settings import Settings
from tests.hardening.figures import record

from .conftest import Actor, StrictClient, assert_problem

V1 = "/api/v1"
REGION_A = reference_document()["regions"]["A"]
VEHICLE = {
    "name": "probe",
    "sprung_mass_kg": {"0%": 380.0, "50%": 420.0, "100%": 460.0},
    "unsprung_mass_kg": 40.0,
    "suspension_stiffness_n_per_m": 22000.0,
    "suspension_damping_ns_per_m": 1500.0,
    "tyre_stiffness_n_per_m": 200000.0,
}


def _dataset(**changes: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
    """Region A's dataset with ``changes`` applied (each mutates a deep copy)."""
    data = copy.deepcopy(REGION_A)
    for change in changes.values():
        change(data)
    return data


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    keys = path.split(".")

    def change(data: dict[str, Any]) -> None:
        target = data
        for key in keys[:-1]:
            target = target[key]
        target[keys[-1]] = value

    return change


def _drop(path: str) -> Callable[[dict[str, Any]], None]:
    keys = path.split(".")

    def change(data: dict[str, Any]) -> None:
        target = data
        for key in keys[:-1]:
            target = target[key]
        del target[keys[-1]]

    return change


@dataclass
class Case:
    """One bad request: where, what, and the refusal expected."""

    name: str
    method: str
    path: str
    status: int
    detail: str  # a fragment the problem's detail must contain (case-insensitive)
    json_body: Any = None
    raw: bytes | None = None
    content_type: str = "application/json"
    actor: str = "admin"
    query: dict[str, Any] = field(default_factory=dict)


def _json(value: Any) -> bytes:
    # allow_nan: the point of some cases is to send NaN/Infinity literals, which are not JSON.
    return json.dumps(value, allow_nan=True).encode()


NUL_RULE = "text must not contain NUL (U+0000)"
"""The refusal of a NUL, the same on SQLite (which could store it) and PostgreSQL (which not)."""

BOUNDARY = "nul-boundary-7f3a"
GOOD_CSV = b"time_s,speed_kmh\n" + b"".join(f"{k / 100},50.0\n".encode() for k in range(40))


def _multipart(
    content: bytes = GOOD_CSV, *, filename: bytes = b"drive.csv", metadata: bytes = b"{}"
) -> bytes:
    """A measurement upload written by hand: a client library would escape a NUL in a name."""
    return (
        f"--{BOUNDARY}\r\n".encode()
        + b'Content-Disposition: form-data; name="metadata"\r\n\r\n'
        + metadata
        + f"\r\n--{BOUNDARY}\r\n".encode()
        + b'Content-Disposition: form-data; name="file"; filename="'
        + filename
        + b'"\r\nContent-Type: text/csv\r\n\r\n'
        + content
        + f"\r\n--{BOUNDARY}--\r\n".encode()
    )


MULTIPART = f"multipart/form-data; boundary={BOUNDARY}"

# Text with U+0000 by every way text reaches the database. PostgreSQL cannot store NUL and
# SQLite would, so each is refused before storage, naming the field, on both backends.
NUL_CASES: list[Case] = [
    Case(
        "NUL in a vehicle name",
        "POST",
        "/vehicles",
        422,
        f"body.name: {NUL_RULE}",
        json_body={**VEHICLE, "name": "nul\u0000name"},
    ),
    Case(
        "NUL in an extra vehicle key",
        "POST",
        "/vehicles",
        422,
        f"{NUL_RULE} (at x\\u0000)",
        json_body={**VEHICLE, "x\u0000": 1.0},
    ),
    Case(
        "NUL in a campaign name",
        "POST",
        "/campaigns",
        422,
        f"body.name: {NUL_RULE}",
        json_body={"region": "A", "name": "a\u0000"},
    ),
    Case(
        "NUL in a campaign's region name",
        "POST",
        "/campaigns",
        422,
        f"body.region: {NUL_RULE}",
        json_body={"region": "A\u0000"},
    ),
    Case(
        "NUL in a campaign criterion",
        "POST",
        "/campaigns",
        422,
        f"body.criteria: {NUL_RULE} (at 0)",
        json_body={"region": "A", "criteria": ["sprung_acceleration\u0000"]},
    ),
    Case(
        "NUL in a vehicle override key",
        "POST",
        "/campaigns",
        422,
        f"body.vehicle_overrides: {NUL_RULE}",
        json_body={"region": "A", "vehicle_overrides": {"tyre\u0000": 1.0}},
    ),
    Case(
        "NUL in a comparison criterion",
        "POST",
        "/comparisons",
        422,
        f"body.criterion: {NUL_RULE}",
        json_body={"campaign_ids": [1], "reference_campaign_id": 1, "criterion": "x\u0000"},
    ),
    Case(
        "NUL in a region description",
        "POST",
        "/regions",
        422,
        f"body.description: {NUL_RULE}",
        json_body={"name": "nul-region", "description": "d\u0000", "dataset": REGION_A},
    ),
    Case(
        "NUL deep in a dataset",
        "POST",
        "/regions/{region}/versions",
        422,
        f"body.dataset: {NUL_RULE} (at road_types.city.S0_mean)",
        json_body={
            "reason": "r",
            "dataset": _dataset(a=_set("road_types.city.S0_mean", "1\u0000")),
        },
    ),
    Case(
        "NUL in a schedule event's road",
        "POST",
        "/schedules",
        422,
        NUL_RULE,
        json_body={
            "campaign_id": 1,
            "events": [{"name": "e", "road": "C\u0000", "speed_kmh": 50.0}],
        },
    ),
    Case(
        "NUL in a schedule's weights",
        "POST",
        "/schedules",
        422,
        NUL_RULE,
        json_body={
            "campaign_id": 1,
            "weights": {"x\u0000": 1.0},
            "events": [{"name": "e", "road": "C", "speed_kmh": 50.0}],
        },
    ),
    Case(
        "NUL in a version reason",
        "POST",
        "/regions/{region}/versions",
        422,
        f"body.reason: {NUL_RULE}",
        json_body={"reason": "r\u0000", "dataset": REGION_A},
    ),
    Case(
        "NUL in the reason of a version from estimations",
        "POST",
        "/regions/{region}/versions/from-estimations",
        422,
        f"body.reason: {NUL_RULE}",
        json_body={"reason": "r\u0000"},
    ),
    Case(
        "NUL in a user name",
        "POST",
        "/users",
        422,
        "body.username",
        json_body={"username": "u\u0000", "password": "p" * 12},
    ),
    Case(
        "NUL in an API key name",
        "POST",
        "/api-keys",
        422,
        f"body.name: {NUL_RULE}",
        json_body={"name": "k\u0000"},
    ),
    Case(
        "NUL in a sign-in name (JSON)",
        "POST",
        "/auth/session",
        422,
        f"body.username: {NUL_RULE}",
        json_body={"username": "a\u0000", "password": "whatever"},
    ),
    Case(
        "NUL in a sign-in name (form)",
        "POST",
        "/auth/token",
        422,
        f"body.username: {NUL_RULE}",
        raw=b"username=a%00b&password=whatever",
        content_type="application/x-www-form-urlencoded",
    ),
    Case(
        "NUL in the reason query of a survey upload",
        "POST",
        "/regions/{region}/survey",
        422,
        f"query.reason: {NUL_RULE}",
        raw=b"city:0%\n100\n",
        content_type="text/csv",
        query={"reason": "survey\u0000"},
    ),
    Case(
        "NUL in the reason query of a CSV import",
        "POST",
        "/regions/{region}/versions/import",
        422,
        f"query.reason: {NUL_RULE}",
        raw=b"road_type\n",
        content_type="text/csv",
        query={"reason": "import\u0000", "format": "csv"},
    ),
    Case(
        "NUL in the source of a JSON import",
        "POST",
        "/regions/{region}/versions/import",
        422,
        f"body.source: {NUL_RULE}",
        json_body={"dataset": REGION_A, "source": "s\u0000"},
        query={"reason": "import", "format": "json"},
    ),
    Case(
        "NUL in a tables CSV",
        "POST",
        "/regions/{region}/versions/import",
        422,
        f"row 2, S0_mean: {NUL_RULE}",
        raw=b"road_type,S0_mean\ncity,1\x00\n",
        content_type="text/csv",
        query={"reason": "import", "format": "csv"},
    ),
    Case(
        "NUL in a survey CSV header",
        "POST",
        "/regions/{region}/survey",
        422,
        f"header: {NUL_RULE}",
        raw=b"city:0%\x00\n100\n",
        content_type="text/csv",
        query={"reason": "survey"},
    ),
    Case(
        "NUL in a query filter",
        "GET",
        "/campaigns",
        422,
        f"query.region: {NUL_RULE}",
        query={"region": "A\u0000"},
    ),
    Case(
        "NUL in an audit filter",
        "GET",
        "/audit",
        422,
        f"query.action: {NUL_RULE}",
        query={"action": "x\u0000"},
    ),
    Case(
        "NUL in upload metadata",
        "POST",
        "/measurements",
        422,
        f"metadata.notes: {NUL_RULE}",
        raw=_multipart(metadata=b'{"notes": "n\\u0000"}'),
        content_type=MULTIPART,
    ),
    Case(
        "NUL in an upload's channel map",
        "POST",
        "/measurements",
        422,
        f"metadata.channel_map: {NUL_RULE} (at speed)",
        raw=_multipart(metadata=b'{"channel_map": {"speed": "speed\\u0000"}}'),
        content_type=MULTIPART,
    ),
    Case(
        "NUL in an upload's time channel",
        "POST",
        "/measurements",
        422,
        f"metadata.time_channel: {NUL_RULE}",
        raw=_multipart(metadata=b'{"time_channel": "time_s\\u0000"}'),
        content_type=MULTIPART,
    ),
    Case(
        "NUL in an upload's file name",
        "POST",
        "/measurements",
        422,
        f"file name: {NUL_RULE}",
        raw=_multipart(filename=b"dri\x00ve.csv"),
        content_type=MULTIPART,
    ),
    Case(
        "NUL in an uploaded CSV's channel name",
        "POST",
        "/measurements",
        422,
        f'drive.csv: header column 2 "speed\\u0000_kmh" (a channel name): {NUL_RULE}',
        raw=_multipart(GOOD_CSV.replace(b"speed_kmh", b"speed\x00_kmh")),
        content_type=MULTIPART,
    ),
]

CASES: list[Case] = [
    # -- malformed, truncated, empty, wrong type of body ----------------------------------------
    Case("truncated JSON", "POST", "/vehicles", 422, "json", raw=b'{"name": "x", "sprung'),
    Case("empty body", "POST", "/vehicles", 422, "body", raw=b""),
    Case("JSON array for an object", "POST", "/vehicles", 422, "object", raw=b"[1, 2]"),
    Case("not JSON at all", "POST", "/campaigns", 422, "json", raw=b"region=A&seed=1"),
    Case("binary body", "POST", "/regions", 422, "json", raw=bytes(range(256)) * 4),
    Case(
        "JSON sent as text/plain",
        "POST",
        "/vehicles",
        422,
        "valid dictionary",
        raw=_json(VEHICLE),
        content_type="text/plain",
    ),
    # -- NaN / Infinity ------------------------------------------------------------------------
    Case(
        "NaN mass",
        "POST",
        "/vehicles",
        422,
        "unsprung_mass_kg",
        raw=_json({**VEHICLE, "unsprung_mass_kg": math.nan}),
    ),
    Case(
        "Infinite stiffness",
        "POST",
        "/vehicles",
        422,
        "tyre_stiffness_n_per_m",
        raw=_json({**VEHICLE, "tyre_stiffness_n_per_m": math.inf}),
    ),
    Case(
        "NaN profile length",
        "POST",
        "/campaigns",
        422,
        "profile_length_km",
        raw=_json({"region": "A", "profile_length_km": math.nan}),
    ),
    Case(
        "NaN S0 in a dataset",
        "POST",
        "/regions/{region}/versions",
        422,
        "S0_mean",
        raw=_json(
            {"reason": "r", "dataset": _dataset(a=_set("road_types.city.S0_mean", math.nan))}
        ),
    ),
    # -- wrong types ---------------------------------------------------------------------------
    Case(
        "mass as text",
        "POST",
        "/vehicles",
        422,
        "unsprung_mass_kg",
        json_body={**VEHICLE, "unsprung_mass_kg": "forty"},
    ),
    Case(
        "seed as float", "POST", "/campaigns", 422, "seed", json_body={"region": "A", "seed": 1.5}
    ),
    Case(
        "seed as bool", "POST", "/campaigns", 422, "seed", json_body={"region": "A", "seed": True}
    ),
    Case(
        "campaign ids as a string",
        "POST",
        "/comparisons",
        422,
        "campaign_ids",
        json_body={"campaign_ids": "1,2", "reference_campaign_id": 1},
    ),
    Case(
        "usage as a list",
        "POST",
        "/regions/{region}/versions",
        422,
        "usage",
        json_body={"reason": "r", "dataset": _dataset(a=_set("usage_percent", [1, 2, 3]))},
    ),
    # -- out of range --------------------------------------------------------------------------
    Case(
        "negative mass",
        "POST",
        "/vehicles",
        422,
        "unsprung_mass_kg",
        json_body={**VEHICLE, "unsprung_mass_kg": -40.0},
    ),
    Case("negative seed", "POST", "/campaigns", 422, "seed", json_body={"region": "A", "seed": -1}),
    Case(
        "design quantile of 1",
        "POST",
        "/campaigns",
        422,
        "design_quantile",
        json_body={"region": "A", "design_quantile": 1.0},
    ),
    Case(
        "zero simulations",
        "POST",
        "/campaigns",
        422,
        "simulations_per_situation",
        json_body={"region": "A", "simulations_per_situation": 0},
    ),
    Case(
        "speed correlation above 1",
        "POST",
        "/campaigns",
        422,
        "speed_correlation",
        json_body={"region": "A", "speed_correlation": 1.5},
    ),
    Case(
        "tyre factor of zero",
        "POST",
        "/campaigns",
        422,
        "tyre_stiffness_factor",
        json_body={"region": "A", "vehicle_overrides": {"tyre_stiffness_factor": 0}},
    ),
    Case(
        "usage totalling 90 %",
        "POST",
        "/regions/{region}/versions",
        422,
        "100",
        json_body={"reason": "r", "dataset": _dataset(a=_set("usage_percent.city.0%", 10.6))},
    ),
    Case(
        "negative S0 std",
        "POST",
        "/regions/{region}/versions",
        422,
        "S0_std",
        json_body={"reason": "r", "dataset": _dataset(a=_set("road_types.city.S0_std", -1e-5))},
    ),
    Case(
        "page limit above the cap",
        "GET",
        "/campaigns",
        422,
        "limit",
        query={"limit": 10**6},
    ),
    Case("negative offset", "GET", "/vehicles", 422, "offset", query={"offset": -1}),
    # -- missing or unknown names ----------------------------------------------------------------
    Case(
        "missing road type",
        "POST",
        "/regions/{region}/versions",
        422,
        "off_road",
        json_body={"reason": "r", "dataset": _dataset(a=_drop("road_types.off_road"))},
    ),
    Case(
        "unknown payload label",
        "POST",
        "/regions/{region}/versions",
        422,
        "75%",
        json_body={"reason": "r", "dataset": _dataset(a=_set("usage_percent.city.75%", 1.0))},
    ),
    Case(
        "unknown campaign setting",
        "POST",
        "/campaigns",
        422,
        "warp_factor",
        json_body={"region": "A", "warp_factor": 9},
    ),
    Case(
        "unknown vehicle parameter",
        "POST",
        "/campaigns",
        422,
        "flux_capacitance",
        json_body={"region": "A", "vehicle_overrides": {"flux_capacitance": 1.21}},
    ),
    Case("unknown region", "POST", "/campaigns", 422, "Atlantis", json_body={"region": "Atlantis"}),
    Case(
        "unknown criterion",
        "POST",
        "/campaigns",
        422,
        "criteria",
        json_body={"region": "A", "criteria": ["steering_wheel_torque"]},
    ),
    Case(
        "unknown role",
        "POST",
        "/users",
        422,
        "role",
        json_body={"username": "u1", "password": "p" * 12, "role": "god"},
    ),
    Case(
        "unknown key scope",
        "POST",
        "/api-keys",
        422,
        "scope",
        json_body={"name": "k", "scope": "everything"},
    ),
    # -- duplicate names -----------------------------------------------------------------------
    Case(
        "duplicate region name",
        "POST",
        "/regions",
        409,
        "A",
        json_body={"name": "A", "dataset": REGION_A},
    ),
    Case(
        "duplicate user name",
        "POST",
        "/users",
        409,
        "admin",
        json_body={"username": "{admin_name}", "password": "p" * 12},
    ),
    # -- CSV endpoints -------------------------------------------------------------------------
    Case(
        "survey CSV with a missing column",
        "POST",
        "/regions/{region}/survey",
        422,
        "off_road:100%",
        raw=b"city:0%,city:50%\n50,50\n",
        content_type="text/csv",
        query={"reason": "survey 2026"},
    ),
    Case(
        "survey CSV with a decimal comma",
        "POST",
        "/regions/{region}/survey",
        422,
        "row 2",
        raw=(
            ",".join(f"{r}:{p}" for r in REGION_A["road_types"] for p in ("0%", "50%", "100%"))
            + "\n"
            + ";".join(["6,666"] * 15)
            + "\n"
        ).encode(),
        content_type="text/csv",
        query={"reason": "survey 2026"},
    ),
    Case(
        "binary posing as a version CSV",
        "POST",
        "/regions/{region}/versions/import",
        422,
        "UTF-8",
        raw=b"\x89PNG\r\n\x1a\n" + bytes(range(256)),
        content_type="text/csv",
        query={"reason": "import", "format": "csv"},
    ),
    Case(
        "empty version CSV",
        "POST",
        "/regions/{region}/versions/import",
        422,
        "empty CSV",
        raw=b"",
        content_type="text/csv",
        query={"reason": "import", "format": "csv"},
    ),
    # -- proving-ground schedules: no file is read, the body is strict ---------------------------
    Case(
        "a schedule road naming a server file",
        "POST",
        "/schedules",
        422,
        "reads no file",
        json_body={
            "campaign_id": 2**31 - 1,
            "events": [{"name": "e", "road": "../../etc/passwd", "speed_kmh": 50.0}],
        },
    ),
    Case(
        "a schedule event's speed as text",
        "POST",
        "/schedules",
        422,
        "speed_kmh",
        json_body={"campaign_id": 1, "events": [{"name": "e", "road": "C", "speed_kmh": "50"}]},
    ),
    Case(
        "a schedule event with an unknown member",
        "POST",
        "/schedules",
        422,
        "path",
        json_body={
            "campaign_id": 1,
            "events": [{"name": "e", "road": "C", "speed_kmh": 50.0, "path": "/tmp/x.csv"}],
        },
    ),
    Case(
        "a schedule of 51 events",
        "POST",
        "/schedules",
        422,
        "events",
        json_body={
            "campaign_id": 1,
            "events": [{"name": f"e{i}", "road": "C", "speed_kmh": 50.0} for i in range(51)],
        },
    ),
    Case(
        "a schedule's quantile of 1",
        "POST",
        "/schedules",
        422,
        "quantile",
        json_body={
            "campaign_id": 1,
            "quantile": 1.0,
            "events": [{"name": "e", "road": "C", "speed_kmh": 50.0}],
        },
    ),
    *NUL_CASES,
]


def _snapshot(engine: Engine, data_dir: Path) -> tuple[dict[str, int], list[str]]:
    """Row count of every table, and every file under the data directory."""
    metadata = MetaData()
    metadata.reflect(engine)
    with engine.connect() as conn:
        counts = {
            name: int(conn.execute(select(func.count()).select_from(table)).scalar_one())
            for name, table in metadata.tables.items()
            # Bookkeeping, not data: an idempotency claim, and a rate bucket's counter (a
            # submission refused after its rate check has still counted), are written for
            # refused requests too.
            if name not in ("alembic_version", "idempotency_keys", "rate_buckets")
        }
    files = sorted(str(p.relative_to(data_dir)) for p in data_dir.rglob("*") if p.is_file())
    return counts, files


@pytest.fixture
def region_id(client: StrictClient, admin: Actor) -> int:
    regions = client.get(f"{V1}/regions", headers=admin.headers).json()["items"]
    return int(next(r["id"] for r in regions if r["name"] == "A"))


# Over ten seconds (every case through the app, the database and the data directory compared
# before and after): CI runs it, the quick loop does not.
@pytest.mark.slow
def test_every_bad_input_is_refused_and_stores_nothing(
    client: StrictClient,
    admin: Actor,
    engine: Engine,
    settings: Settings,
    region_id: int,
    backend: str,
) -> None:
    failures: list[str] = []
    for case in CASES:
        path = V1 + case.path.format(region=region_id)
        before = _snapshot(engine, settings.data_dir)
        headers = {**admin.headers, "Content-Type": case.content_type}
        content = case.raw
        if content is None and case.json_body is not None:
            body = json.dumps(case.json_body).replace("{admin_name}", admin.user.username)
            content = body.encode()
        response = client.request(
            case.method, path, content=content, headers=headers, params=case.query
        )
        try:
            problem = assert_problem(response, case.status)
            detail = str(problem.get("detail", ""))
            if case.detail.lower() not in detail.lower():
                failures.append(f"{case.name}: detail {detail!r} lacks {case.detail!r}")
        except AssertionError as exc:
            failures.append(f"{case.name}: {exc}")
        if _snapshot(engine, settings.data_dir) != before:
            failures.append(f"{case.name}: something was stored")
    record("bad inputs tried", len(CASES), context=f"JSON and CSV bodies, {backend}")
    record(
        "bad inputs rejected", len(CASES) - len(failures), context=f"JSON and CSV bodies, {backend}"
    )
    assert not failures, "\n".join(failures)


def test_values_the_database_cannot_hold_are_a_4xx_and_store_nothing(
    client: StrictClient, admin: Actor, engine: Engine, settings: Settings, backend: str
) -> None:
    """Ids past PostgreSQL's int4 columns and text with NUL: refused, never a 500.

    The fuzzer found both on PostgreSQL (``integer out of range`` and ``cannot contain NUL``
    from the driver). SQLite holds 64-bit integers, so there the id names no row (404). It
    would store a NUL too, but text with NUL is refused before any database sees it, so
    that answer is the same on both backends: a 422 naming the field, nothing stored.
    """
    big = 2**31
    postgres = backend == "postgresql"
    got = client.get(f"{V1}/vehicles/{big}", headers=admin.headers)
    if postgres:
        assert_problem(got, 422, "outside the stored range")
    else:
        assert_problem(got, 404)
    listed = client.get(f"{V1}/vehicles", params={"owner_id": big}, headers=admin.headers)
    if postgres:
        assert_problem(listed, 422, "outside the stored range")
    else:
        assert listed.status_code == 200 and listed.json()["items"] == []
    # NUL: the same refusal on both backends (NUL_CASES covers every other way in).
    before = _snapshot(engine, settings.data_dir)
    named = client.post(
        f"{V1}/vehicles", json={**VEHICLE, "name": "nul\u0000name"}, headers=admin.headers
    )
    problem = assert_problem(named, 422, f"body.name: {NUL_RULE}")
    assert problem["errors"] == [
        {
            "field": "name",
            "message": NUL_RULE,
            "loc": "body.name",
            "msg": NUL_RULE,
            "type": "string_nul",
        }
    ]
    assert _snapshot(engine, settings.data_dir) == before
