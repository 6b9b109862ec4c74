from __future__ import annotations

import copy
import uuid
from typing import Any

from sqlalchemy import Engine, func, select
from sqlalchemy.orm import Session

from roadload import reference_document
from roadload_service.audit.models import AuditEntry
from roadload_service.datasets.formats import SURVEY_COLUMNS
from roadload_service.datasets.models import DatasetVersion

from .conftest import Actor, StrictClient, assert_problem

BASE = "/api/v1/regions"


def _dataset() -> dict[str, Any]:
    data: dict[str, Any] = reference_document()["regions"]["A"]
    data.pop("virtual_customers", None)
    return data


def _make_region(client: StrictClient, admin: Actor, **extra: Any) -> dict[str, Any]:
    body = {"name": f"R-{uuid.uuid4().hex[:8]}", "dataset": _dataset(), **extra}
    response = client.post(BASE, json=body, headers=admin.headers)
    assert response.status_code == 201, response.text
    region: dict[str, Any] = response.json()
    assert response.headers["location"] == f"{BASE}/{region['id']}"
    assert region["latest_version"] == 1
    return region


def _version_count(engine: Engine) -> int:
    with Session(engine) as session:
        return session.scalar(select(func.count()).select_from(DatasetVersion)) or 0


def test_seeded_regions_are_listed(client: StrictClient, viewer: Actor) -> None:
    body = client.get(BASE, headers=viewer.headers).json()
    names = {r["name"] for r in body["items"]}
    assert {"A", "B"} <= names
    assert body["limit"] == 50 and body["offset"] == 0 and body["total"] >= 2


def test_pagination_limits(client: StrictClient, viewer: Actor, settings: Any) -> None:
    page = client.get(f"{BASE}?limit=1&offset=1", headers=viewer.headers).json()
    assert len(page["items"]) == 1 and page["limit"] == 1 and page["offset"] == 1
    too_big = settings.pagination_max_limit + 1
    body = assert_problem(client.get(f"{BASE}?limit={too_big}", headers=viewer.headers), 422)
    assert body["errors"][0]["loc"] == "query.limit"
    assert_problem(client.get(f"{BASE}?offset=-1", headers=viewer.headers), 422, "query.offset")


def test_versions_are_numbered_and_immutable(
    client: StrictClient, admin: Actor, viewer: Actor
) -> None:
    region = _make_region(client, admin)
    data = _dataset()
    data["road_types"]["city"]["S0_mean"] = 2e-4
    url = f"{BASE}/{region['id']}/versions"
    response = client.post(
        url, json={"reason": "new roads", "dataset": data}, headers=admin.headers
    )
    assert response.status_code == 201, response.text
    v2 = response.json()
    assert v2["number"] == 2 and v2["author_id"] == admin.id
    assert response.headers["location"] == f"{url}/2"
    listing = client.get(url, headers=viewer.headers).json()
    assert [v["number"] for v in listing["items"]] == [2, 1]
    one = client.get(f"{url}/1", headers=viewer.headers).json()
    two = client.get(f"{url}/2", headers=viewer.headers).json()
    # Version 1 kept its value: a change is a new version.
    assert one["dataset"]["road_types"]["city"]["S0_mean"] == 0.00011438
    assert two["dataset"]["road_types"]["city"]["S0_mean"] == 2e-4
    assert two["parent_id"] == one["id"]
    changes = client.get(f"{url}/1/diff/2", headers=viewer.headers).json()["changes"]
    assert changes == [{"field": "road_types.city.S0_mean", "old": 0.00011438, "new": 2e-4}]
    assert client.get(f"{url}/2/diff/2", headers=viewer.headers).json()["changes"] == []
    # No route changes or deletes a version.
    assert_problem(client.put(f"{url}/1", json={}, headers=admin.headers), 405)
    assert_problem(client.delete(f"{url}/1", headers=admin.headers), 405)
    assert_problem(client.get(f"{url}/9", headers=viewer.headers), 404, "no version 9")
    assert_problem(client.get(f"{BASE}/999999", headers=viewer.headers), 404, "no region")


def test_bad_dataset_is_422_and_nothing_is_stored(
    client: StrictClient, engine: Engine, admin: Actor
) -> None:
    region = _make_region(client, admin)
    before = _version_count(engine)
    bad = _dataset()
    bad["usage_percent"]["city"]["0%"] += 5
    url = f"{BASE}/{region['id']}/versions"
    response = client.post(url, json={"reason": "typo", "dataset": bad}, headers=admin.headers)
    assert_problem(response, 422, "usage sums to 105")
    missing = copy.deepcopy(_dataset())
    del missing["road_types"]["city"]["theta_std"]
    response = client.post(url, json={"reason": "x", "dataset": missing}, headers=admin.headers)
    assert_problem(response, 422, "theta_std")
    body = {"name": f"R-{uuid.uuid4().hex[:8]}", "dataset": bad}
    assert_problem(client.post(BASE, json=body, headers=admin.headers), 422, "usage sums")
    assert client.get(f"{BASE}?limit=500", headers=admin.headers).json()["total"] >= 1
    names = {
        r["name"] for r in client.get(f"{BASE}?limit=500", headers=admin.headers).json()["items"]
    }
    assert body["name"] not in names
    assert _version_count(engine) == before
    # Missing reason: a field-level 422.
    errors = assert_problem(
        client.post(url, json={"dataset": _dataset()}, headers=admin.headers), 422
    )
    assert any(e["loc"] == "body.reason" for e in errors["errors"])


def test_s0_outside_the_iso_bounds_is_422_on_every_route_and_nothing_is_stored(
    client: StrictClient, engine: Engine, admin: Actor
) -> None:
    region = _make_region(client, admin)
    url = f"{BASE}/{region['id']}/versions"
    before = _version_count(engine)
    typo = _dataset()
    typo["road_types"]["city"]["S0_mean"] = 114.38  # Table 2's 114.38·10⁻⁶ m³ without its 10⁻⁶
    bounds = "is outside the ISO 8608 bounds 1e-08 to 0.524288 m³ (0.01 to 524288·10⁻⁶ m³"
    wide = _dataset()
    wide["road_types"]["country"]["S0_std"] = 39.54  # the std in 10⁻⁶ m³, the mean in m³
    spread = "road_types.country: S0_std 39.54 m³ (39540000·10⁻⁶ m³) is more than 3 × S0_mean"
    csv_text = client.get(f"{url}/1/export?format=csv", headers=admin.headers).text
    assert "city,0.00011438," in csv_text
    attempts = [
        (client.post(url, json={"reason": "typo", "dataset": typo}, headers=admin.headers), bounds),
        (client.post(url, json={"reason": "typo", "dataset": wide}, headers=admin.headers), spread),
        (
            client.post(f"{url}/import?reason=typo", json={"dataset": typo}, headers=admin.headers),
            bounds,
        ),
        (
            client.post(
                f"{url}/import?format=csv&reason=typo",
                content=csv_text.replace("city,0.00011438,", "city,114.38,"),
                headers={**admin.headers, "Content-Type": "text/csv"},
            ),
            bounds,
        ),
        (
            client.post(
                BASE,
                json={"name": f"R-{uuid.uuid4().hex[:8]}", "dataset": typo},
                headers=admin.headers,
            ),
            bounds,
        ),
    ]
    for response, detail in attempts:
        body = assert_problem(response, 422, detail)
        assert body["title"] == "Invalid dataset"
        assert body["detail"].startswith("region ")
    assert (
        "road_types.city: S0_mean 114.38 m³ (114380000·10⁻⁶ m³)" in attempts[0][0].json()["detail"]
    )
    assert _version_count(engine) == before
    listing = client.get(url, headers=admin.headers).json()
    assert [v["number"] for v in listing["items"]] == [1]


def test_duplicate_region_is_409(client: StrictClient, admin: Actor) -> None:
    region = _make_region(client, admin)
    response = client.post(
        BASE, json={"name": region["name"], "dataset": _dataset()}, headers=admin.headers
    )
    assert_problem(response, 409, "exists")


def test_json_export_import_round_trip_with_survey(
    client: StrictClient, admin: Actor, viewer: Actor
) -> None:
    region = _make_region(client, admin)
    rows = [[100 / 15] * 15, [10.0] * 10 + [0.0] * 5]
    csv_text = ",".join(SURVEY_COLUMNS) + "\n" + "\n".join(",".join(map(repr, r)) for r in rows)
    url = f"{BASE}/{region['id']}"
    response = client.post(
        f"{url}/survey?reason=survey%202026",
        content=csv_text,
        headers={**admin.headers, "Content-Type": "text/csv"},
    )
    assert response.status_code == 201, response.text
    v2 = response.json()
    assert v2["number"] == 2 and v2["survey_respondents"] == 2 and v2["surveyed_customers"] == 2
    survey = client.get(f"{url}/versions/2/survey", headers=viewer.headers)
    assert survey.headers["content-type"].startswith("text/csv")
    lines = survey.text.strip().splitlines()
    assert lines[0] == ",".join(SURVEY_COLUMNS)
    assert [list(map(float, line.split(","))) for line in lines[1:]] == rows
    assert_problem(client.get(f"{url}/versions/1/survey", headers=viewer.headers), 404)

    exported = client.get(f"{url}/versions/2/export", headers=viewer.headers)
    assert exported.status_code == 200
    doc = exported.json()
    assert doc["dataset"]["survey_rows"] == rows
    imported = client.post(f"{url}/versions/import?reason=restore", json=doc, headers=admin.headers)
    assert imported.status_code == 201, imported.text
    assert imported.json()["number"] == 3
    assert imported.json()["survey_sha256"] == v2["survey_sha256"]
    assert client.get(f"{url}/versions/2/diff/3", headers=viewer.headers).json()["changes"] == []


def test_csv_export_import_round_trip(client: StrictClient, admin: Actor, viewer: Actor) -> None:
    region = _make_region(client, admin)
    url = f"{BASE}/{region['id']}/versions"
    csv_export = client.get(f"{url}/1/export?format=csv", headers=viewer.headers)
    assert csv_export.headers["content-type"].startswith("text/csv")
    assert csv_export.text.splitlines()[0].startswith("road_type,S0_mean,S0_std")
    edited = csv_export.text.replace("25.31", "26.0")
    response = client.post(
        f"{url}/import?format=csv&reason=speeds",
        content=edited,
        headers={**admin.headers, "Content-Type": "text/csv"},
    )
    assert response.status_code == 201, response.text
    changes = client.get(f"{url}/1/diff/2", headers=viewer.headers).json()["changes"]
    assert changes == [{"field": "road_types.city.speed_mean", "old": 25.31, "new": 26.0}]
    again = client.get(f"{url}/2/export?format=csv", headers=viewer.headers).text
    assert again == edited
    # A malformed CSV is a 422 naming the row.
    broken = edited.replace("26.0", "fast")
    response = client.post(
        f"{url}/import?format=csv&reason=x",
        content=broken,
        headers={**admin.headers, "Content-Type": "text/csv"},
    )
    assert_problem(response, 422, "row 2, speed_mean")


def test_bad_survey_rows_are_422(client: StrictClient, admin: Actor) -> None:
    region = _make_region(client, admin)
    csv_text = ",".join(SURVEY_COLUMNS) + "\n" + ",".join(["5"] * 15)
    response = client.post(
        f"{BASE}/{region['id']}/survey?reason=x",
        content=csv_text,
        headers={**admin.headers, "Content-Type": "text/csv"},
    )
    assert_problem(response, 422, "sums to 75")
    response = client.post(
        f"{BASE}/{region['id']}/survey?reason=x",
        content="a,b\n1,2",
        headers={**admin.headers, "Content-Type": "text/csv"},
    )
    assert_problem(response, 422, "header")


def test_dataset_changes_are_audited(client: StrictClient, engine: Engine, admin: Actor) -> None:
    region = _make_region(client, admin)
    url = f"{BASE}/{region['id']}/versions"
    doc = client.get(f"{url}/1/export", headers=admin.headers).json()
    client.post(f"{url}/import?reason=again", json=doc, headers=admin.headers)
    with Session(engine) as session:
        actions = set(
            session.scalars(select(AuditEntry.action).where(AuditEntry.actor_id == admin.id))
        )
    assert {"region.create", "dataset_version.create", "dataset_version.import"} <= actions
    audit = client.get(
        f"/api/v1/audit?actor_id={admin.id}&object_type=region", headers=admin.headers
    ).json()
    assert [e["object_id"] for e in audit["items"]] == [region["id"]]


def test_engineer_cannot_write_datasets(
    client: StrictClient, engineer: Actor, viewer: Actor
) -> None:
    body = {"name": "nope", "dataset": _dataset()}
    assert_problem(client.post(BASE, json=body, headers=engineer.headers), 403, "admin")
    assert_problem(client.post(BASE, json=body, headers=viewer.headers), 403)


def test_oversized_json_bodies_are_refused(client: StrictClient, admin: Actor) -> None:
    from collections.abc import Iterator

    from roadload_service.api.bodies import MAX_BODY_BYTES

    headers = {**admin.headers, "Content-Type": "application/json"}
    announced = client.post(
        BASE, content=b"{}", headers={**headers, "Content-Length": str(MAX_BODY_BYTES + 1)}
    )
    assert_problem(announced, 413, "exceeds")

    def chunks() -> Iterator[bytes]:
        yield b'{"name": "x", "description": "'
        for _ in range(MAX_BODY_BYTES // 2**20 + 1):
            yield b"a" * 2**20
        yield b'"}'

    streamed = client.post(BASE, content=chunks(), headers=headers)
    assert_problem(streamed, 413, "exceeds")
