"""Evidence, one rule (issue 10 §4): one accepted estimation per upload; a std needs drives.

The reproduced defect: three estimations of one upload were all accepted, and the version built
from them had S0 std 1.7·10⁻²⁰ and θ std 0. Now re-accepting replaces, the database refuses a
second accepted estimation of one measurement, and a road type with fewer than
``evidence_min_drives_for_std`` drives keeps the previous stds, which the response, the
version's source and the audit log name.
"""

from __future__ import annotations

from datetime import UTC, datetime
from functools import cache
from typing import Any

import numpy as np
import pytest
from sqlalchemy import Engine, update
from sqlalchemy.exc import IntegrityError

from roadload import DEFAULT_VEHICLE
from roadload_service.estimations.evidence import road_type_evidence
from roadload_service.estimations.models import Estimation
from roadload_service.settings import Settings
from tests.service.api.conftest import Actor, StrictClient, assert_problem

from .conftest import ESTIMATIONS, upload
from .synthetic import CHANNEL_MAP, Recording, recording

STDS = ["S0_std", "theta_std", "speed_std"]


@cache
def _recording(seed: int, speed_kmh: float) -> Recording:
    return recording(seed, speed_kmh=speed_kmh)


def _measurement(client: StrictClient, actor: Actor, rec: Recording, region: str) -> int:
    meta = {"channel_map": CHANNEL_MAP, "road_type": "city", "region": region}
    response = upload(client, actor, rec.content, metadata=meta)
    assert response.status_code == 201, response.text
    return int(response.json()["id"])


def _estimated(
    client: StrictClient, actor: Actor, run: Any, measurement_id: int, **extra: Any
) -> int:
    response = client.post(
        ESTIMATIONS, json={"measurement_id": measurement_id, **extra}, headers=actor.headers
    )
    assert response.status_code == 202, response.text
    estimation_id = int(response.json()["id"])
    run(estimation_id)
    return estimation_id


def _accept(client: StrictClient, actor: Actor, estimation_id: int) -> dict[str, Any]:
    response = client.post(f"{ESTIMATIONS}/{estimation_id}/accept", headers=actor.headers)
    assert response.status_code == 200, response.text
    body: dict[str, Any] = response.json()
    assert body["accepted"]
    return body


def _est(client: StrictClient, actor: Actor, estimation_id: int) -> dict[str, Any]:
    response = client.get(f"{ESTIMATIONS}/{estimation_id}", headers=actor.headers)
    body: dict[str, Any] = response.json()
    return body


def _audit(client: StrictClient, admin: Actor, action: str) -> list[dict[str, Any]]:
    items = client.get("/api/v1/audit", params={"limit": 500}, headers=admin.headers).json()
    return [e for e in items["items"] if e["action"] == action]


def test_three_estimations_of_one_upload_are_one_drive(
    client: StrictClient,
    engineer: Actor,
    admin: Actor,
    region: dict[str, Any],
    run: Any,
    engine: Engine,
) -> None:
    measurement = _measurement(client, engineer, _recording(31, 50.0), region["name"])
    ids = [
        _estimated(client, engineer, run, measurement),
        _estimated(client, engineer, run, measurement, smoother=True),
        _estimated(client, engineer, run, measurement, payload="50%"),
    ]
    # Each accept replaces the one before: the upload has exactly one accepted estimation.
    for i, estimation_id in enumerate(ids):
        _accept(client, engineer, estimation_id)
        states = [_est(client, engineer, e)["accepted"] for e in ids]
        assert states == [e == estimation_id for e in ids], (i, states)
    earlier = _est(client, engineer, ids[0])
    assert earlier["accepted_at"] is None and earlier["region_id"] is None
    listed = client.get(
        ESTIMATIONS,
        params={"measurement_id": measurement, "accepted": "true"},
        headers=engineer.headers,
    ).json()
    assert [e["id"] for e in listed["items"]] == [ids[2]]
    unaccepted = {e["object_id"]: e["detail"] for e in _audit(client, admin, "estimation.unaccept")}
    assert unaccepted[ids[0]]["replaced_by"] == ids[1]
    assert unaccepted[ids[1]]["replaced_by"] == ids[2]
    accepted = {e["object_id"]: e["detail"] for e in _audit(client, admin, "estimation.accept")}
    assert accepted[ids[2]]["replaces"] == [ids[1]]
    # Accepting the accepted one again is still a 409.
    assert_problem(
        client.post(f"{ESTIMATIONS}/{ids[2]}/accept", headers=engineer.headers),
        409,
        "already accepted",
    )

    # The database itself refuses a second accepted estimation of the upload, whoever writes.
    with engine.connect() as conn, pytest.raises(IntegrityError):
        with conn.begin():
            conn.execute(
                update(Estimation)
                .where(Estimation.id == ids[0])
                .values(accepted_at=datetime.now(UTC), region_id=region["id"], road_type="city")
            )

    build = f"/api/v1/regions/{region['id']}/versions/from-estimations"
    body = {"reason": "one drive", "confirm": True}  # below the minimum: confirmed (issue 15)
    response = client.post(build, json=body, headers=admin.headers)
    assert response.status_code == 201, response.text
    made = response.json()
    v1 = client.get(f"/api/v1/regions/{region['id']}/versions/1", headers=admin.headers).json()
    city, before = made["dataset"]["road_types"]["city"], v1["dataset"]["road_types"]["city"]
    # The defect was S0 std 1.7e-20 and θ std 0: now the stds are version 1's.
    for std in STDS:
        assert city[std] == before[std], std
    assert city["S0_std"] > 1e-7 and city["theta_std"] > 0
    third = _est(client, engineer, ids[2])
    assert city["S0_mean"] == pytest.approx(third["s0_m3"], rel=1e-12)
    assert city["theta_mean"] == pytest.approx(third["theta"], rel=1e-12)
    evidence = made["evidence"]
    assert evidence["min_drives_for_std"] == 5 and evidence["previous_version"] == 1
    assert evidence["road_types"]["city"] == {
        "estimation_ids": [ids[2]],
        "drives": 1,
        "theta_drives": 1,
        "from_drives": ["S0_mean", "theta_mean", "speed_mean"],
        "kept_previous": STDS,
    }
    assert evidence["kept"] == [
        {
            "road_type": "city",
            "statistics": STDS,
            "reason": "1 drive; at least 5 are needed for a standard deviation "
            "(ROADLOAD_EVIDENCE_MIN_DRIVES_FOR_STD)",
            "from_version": 1,
        }
    ]
    message = evidence["message"]
    assert message.startswith("city: S0_std, theta_std, speed_std kept from version 1 (1 drive;")
    # The stored version says so too: its source (provenance) and the audit entry.
    stored = client.get(f"/api/v1/regions/{region['id']}/versions/2", headers=admin.headers)
    assert stored.json()["source"].endswith(message)
    entry = next(
        e
        for e in _audit(client, admin, "dataset_version.from_estimations")
        if e["object_id"] == made["id"]
    )
    assert entry["detail"]["evidence"]["kept"] == evidence["kept"]


def test_enough_drives_give_the_std_and_a_repeated_file_is_one_drive(
    settings: Settings, engine: Engine, engineer: Actor, admin: Actor
) -> None:
    from roadload_service.app import create_app
    from roadload_service.estimations import flows

    two = settings.model_copy(update={"evidence_min_drives_for_std": 2})
    app = create_app(two, engine=engine)
    with StrictClient(app) as client:
        region = client.post(
            "/api/v1/regions",
            json={
                "name": f"ev2-{datetime.now(UTC).timestamp():.6f}",
                "dataset": _reference_a(),
                "reason": "test region",
            },
            headers=admin.headers,
        ).json()

        def run(estimation_id: int) -> None:
            flows.run_estimation(app.state.sessionmaker, two, estimation_id)

        first, second = _recording(31, 50.0), _recording(32, 40.0)
        original = _estimated(
            client, engineer, run, _measurement(client, engineer, first, region["name"])
        )
        other = _estimated(
            client, engineer, run, _measurement(client, engineer, second, region["name"])
        )
        # The same bytes uploaded again: another measurement, but the same drive.
        again = _estimated(
            client, engineer, run, _measurement(client, engineer, first, region["name"])
        )
        for estimation_id in (original, other, again):
            _accept(client, engineer, estimation_id)
        build = f"/api/v1/regions/{region['id']}/versions/from-estimations"
        response = client.post(build, json={"reason": "two drives"}, headers=admin.headers)
        assert response.status_code == 201, response.text
        made = response.json()
        evidence = made["evidence"]
        assert evidence["min_drives_for_std"] == 2
        assert evidence["kept"] == []
        assert evidence["ignored_estimation_ids"] == [original]
        assert evidence["road_types"]["city"]["estimation_ids"] == [other, again]
        assert evidence["road_types"]["city"]["kept_previous"] == []
        assert f"estimations {original} not used" in evidence["message"]
        s0 = [_est(client, engineer, e)["s0_m3"] for e in (other, again)]
        city = made["dataset"]["road_types"]["city"]
        assert city["S0_std"] == pytest.approx(float(np.std(s0, ddof=1)), rel=1e-9)
        assert city["S0_mean"] == pytest.approx(float(np.mean(s0)), rel=1e-9)


def _reference_a() -> dict[str, Any]:
    from roadload import reference_document

    dataset: dict[str, Any] = reference_document()["regions"]["A"]
    dataset.pop("virtual_customers", None)
    return dataset


def _row(i: int, road: str, s0: float, theta: float | None, speed: float) -> Estimation:
    return Estimation(
        id=i,
        owner_id=1,
        vehicle_snapshot=DEFAULT_VEHICLE.to_dict(),
        payload="0%",
        road_type=road,
        s0_m3=s0,
        theta=theta,
        mean_speed_kmh=speed,
    )


def test_theta_needs_its_own_drives_and_a_road_type_without_theta_is_left_out() -> None:
    rows = [
        _row(i, "country", 1e-5 * (1 + i / 10), 1.5 + i / 10 if i < 3 else None, 60.0 + i)
        for i in range(5)
    ]
    rows.append(_row(9, "highway", 1e-6, None, 120.0))
    evidence = road_type_evidence(rows, min_drives=5)
    assert set(evidence) == {"country"}  # highway: no θ mean can be formed
    country = evidence["country"]
    assert (country.drives, country.theta_drives) == (5, 3)
    assert set(country.values) == {"S0_mean", "S0_std", "theta_mean", "speed_mean", "speed_std"}
    assert country.values["S0_std"] == pytest.approx(
        float(np.std([float(r.s0_m3 or 0) for r in rows[:5]], ddof=1))
    )
    assert list(country.kept) == ["theta_std"]
    assert country.kept["theta_std"].startswith("3 drives with a finite θ; at least 5")
    assert road_type_evidence(rows, min_drives=3)["country"].kept == {}


def test_the_rule_is_a_setting(monkeypatch: pytest.MonkeyPatch) -> None:
    from pydantic import ValidationError

    assert Settings().evidence_min_drives_for_std == 5
    monkeypatch.setenv("ROADLOAD_EVIDENCE_MIN_DRIVES_FOR_STD", "3")
    assert Settings().evidence_min_drives_for_std == 3
    monkeypatch.setenv("ROADLOAD_EVIDENCE_MIN_DRIVES_FOR_STD", "1")  # no std from one drive
    with pytest.raises(ValidationError):
        Settings()
