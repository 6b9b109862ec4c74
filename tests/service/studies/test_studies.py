"""Study routes: create, run (inline), results equal the core's, replay, cancel, 422s, plots."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from sqlalchemy import func, select

import roadload
from roadload_service.campaigns.schemas import CAMPAIGN_SETTING_NAMES
from roadload_service.jobs.models import Job, JobUnit
from roadload_service.settings import Settings
from roadload_service.studies.models import Study
from tests.service.api.conftest import Actor, StrictClient, assert_problem
from tests.service.studies.conftest import SMALL, chunk_indices

API = "/api/v1"
STUDIES = f"{API}/studies"

FACTORS: list[dict[str, Any]] = [
    # Population only: reuses the baseline's simulations.
    {"name": "usage_concentration", "levels": [5]},
    # Simulating: the tyre variant.
    {"name": "tyre_stiffness_factor", "levels": [1.25]},
]


def create(client: StrictClient, actor: Actor, status: int = 202, **body: Any) -> dict[str, Any]:
    payload = {"region": "A", "seed": 7, "chunk_size": 1, **SMALL, "factors": FACTORS, **body}
    response = client.post(STUDIES, json=payload, headers=actor.headers)
    assert response.status_code == status, response.text
    out: dict[str, Any] = response.json()
    if status == 202:
        assert response.headers["location"] == f"{STUDIES}/{out['id']}"
    return out


def run_study(
    client: StrictClient, actor: Actor, run_inline: Callable[[int], None], **body: Any
) -> dict[str, Any]:
    study = create(client, actor, **body)
    run_inline(study["id"])
    got: dict[str, Any] = client.get(f"{STUDIES}/{study['id']}", headers=actor.headers).json()
    assert got["status"] == "succeeded", got
    return got


def _core_study(factors: list[dict[str, Any]], **extra: Any) -> roadload.Study:
    settings = roadload.CampaignSettings.from_dict(
        {k: v for k, v in SMALL.items() if k in CAMPAIGN_SETTING_NAMES}
    )
    return roadload.run_study(
        roadload.reference_region("A"),
        roadload.DEFAULT_VEHICLE,
        settings,
        7,
        [roadload.factor_from_dict(f) for f in factors],
        **extra,
    )


def _without_provenance(doc: dict[str, Any]) -> dict[str, Any]:
    # Provenance says who ran it (the service: a study id and "celery"); all else is equal.
    return {k: v for k, v in doc.items() if k != "provenance"}


def _saved(result: roadload.CampaignResult, directory: Path) -> dict[str, Any]:
    # Saved as result.json, as the service names it: the spectra sidecar's name in it follows.
    directory.mkdir(parents=True)
    path = directory / "result.json"
    result.save(path)
    doc: dict[str, Any] = json.loads(path.read_text("utf-8"))
    return doc


def test_create_run_and_results_equal_the_core(
    client: StrictClient,
    engineer: Actor,
    run_inline: Callable[[int], None],
    app: FastAPI,
    tmp_path: Path,
) -> None:
    study = create(client, engineer, name="tyres and usage")
    assert study["status"] == "queued" and study["progress"] == 0.0
    assert study["seed"] == 7 and study["region"] == "A" and study["name"] == "tyres and usage"
    assert study["variants_total"] == 3 and study["variants_simulating"] == 2
    # N = 2 customers × 15 situations for each of the two simulating variants.
    assert study["profiles_total"] == 2 * 2 * 15 and study["profiles_done"] == 0
    assert [v["simulates"] for v in study["plan"]["variants"]] == [True, False, True]
    # One unit per (simulating variant, chunk of one customer), plus the aggregation.
    assert len(chunk_indices(app, study["id"])) == 4
    sid = study["id"]
    for path in ("results", "variants/0/results", "plots/tornado", "plots/quantile"):
        assert_problem(client.get(f"{STUDIES}/{sid}/{path}", headers=engineer.headers), 409)

    run_inline(sid)
    done = client.get(f"{STUDIES}/{sid}", headers=engineer.headers).json()
    assert done["status"] == "succeeded" and done["progress"] == 1.0
    assert done["profiles_done"] == done["profiles_total"] and done["error"] is None

    response = client.get(f"{STUDIES}/{sid}/results", headers=engineer.headers)
    assert response.status_code == 200
    doc = response.json()
    expected = _core_study(FACTORS)
    # The API study is the CLI study of the same seed: every number of study.json.
    assert _without_provenance(doc) == _without_provenance(
        json.loads(json.dumps(expected.document))
    )
    assert doc["kind"] == "study" and doc["provenance"]["study_id"] == sid
    for index, result in expected.results.items():
        got = client.get(f"{STUDIES}/{sid}/variants/{index}/results", headers=engineer.headers)
        assert got.status_code == 200
        want = _saved(result, tmp_path / f"variant{index}")
        assert _without_provenance(got.json()) == _without_provenance(want)
    assert_problem(
        client.get(f"{STUDIES}/{sid}/variants/3/results", headers=engineer.headers), 404, "variant"
    )
    # A variant's spectra download beside its result.json, and the pair loads with them.
    base = f"{STUDIES}/{sid}/variants/1"
    (tmp_path / "download").mkdir()
    got = client.get(f"{base}/results", headers=engineer.headers)
    (tmp_path / "download" / "result.json").write_bytes(got.content)
    blob = client.get(f"{base}/result.json.spectra.bin", headers=engineer.headers)
    assert blob.status_code == 200 and blob.headers["content-type"] == "application/octet-stream"
    (tmp_path / "download" / "result.json.spectra.bin").write_bytes(blob.content)
    loaded = roadload.CampaignResult.load(tmp_path / "download" / "result.json", verify=True)
    assert loaded.has_spectra
    np.testing.assert_array_equal(
        loaded.profile_spectra(loaded.settings.criteria[0]),
        expected.results[1].profile_spectra(loaded.settings.criteria[0]),
    )
    assert_problem(
        client.get(f"{base}/result.json.customers.bin", headers=engineer.headers), 404, "inline"
    )
    assert client.get(f"{base}/result.json.other", headers=engineer.headers).status_code == 422


def test_the_study_with_a_reference_reports_the_life_ratio_to_it(
    client: StrictClient,
    engineer: Actor,
    run_inline: Callable[[int], None],
    app: FastAPI,
    settings: Settings,
) -> None:
    from roadload_service.campaigns import flows as campaign_flows

    made = client.post(
        f"{API}/campaigns",
        json={"region": "B", "seed": 11, **SMALL, "chunk_size": 2},
        headers=engineer.headers,
    )
    assert made.status_code == 202
    cid = made.json()["id"]
    # Not finished yet: refused, and nothing stored.
    assert_problem(
        client.post(
            STUDIES,
            json={
                "region": "A",
                "seed": 7,
                **SMALL,
                "factors": FACTORS[:1],
                "reference_campaign_id": cid,
            },
            headers=engineer.headers,
        ),
        422,
        "reference_campaign_id",
    )
    campaign_flows.run_chunk(app.state.sessionmaker, settings, cid, 0)
    campaign_flows.aggregate(app.state.sessionmaker, settings, cid)
    study = run_study(client, engineer, run_inline, factors=FACTORS[:1], reference_campaign_id=cid)
    doc = client.get(f"{STUDIES}/{study['id']}/results", headers=engineer.headers).json()
    reference = roadload.CampaignResult.from_dict(
        client.get(f"{API}/campaigns/{cid}/results", headers=engineer.headers).json()
    )
    expected = _core_study(FACTORS[:1], reference=reference)
    assert doc["factors"][0]["life_ratio_to_reference"] == json.loads(
        json.dumps(expected.document["factors"][0]["life_ratio_to_reference"])
    )
    assert doc["reference"]["region"] == "B" and doc["reference"]["seed"] == 11


def test_idempotent_create(client: StrictClient, engineer: Actor, app: FastAPI) -> None:
    headers = engineer.headers | {"Idempotency-Key": f"study-{engineer.id}"}
    body = {"region": "A", "seed": 3, **SMALL, "factors": FACTORS}
    first = client.post(STUDIES, json=body, headers=headers)
    again = client.post(STUDIES, json=body, headers=headers)
    assert first.status_code == again.status_code == 202
    assert first.json()["id"] == again.json()["id"]
    assert again.headers["location"] == first.headers["location"]
    with app.state.sessionmaker() as session:
        assert (
            session.scalar(
                select(func.count()).select_from(Study).where(Study.owner_id == engineer.id)
            )
            == 1
        )
    # The same key with another body is refused, and stores nothing.
    other = client.post(STUDIES, json={**body, "seed": 4}, headers=headers)
    assert_problem(other, 422, "Idempotency-Key")


def _stored_studies(app: FastAPI, owner_id: int) -> int:
    with app.state.sessionmaker() as session:
        return int(
            session.scalar(
                select(func.count()).select_from(Study).where(Study.owner_id == owner_id)
            )
            or 0
        )


@pytest.mark.parametrize(
    ("body", "status", "words"),
    [
        ({"factors": []}, 422, "factors"),
        ({"factors": [{"name": "criteria", "levels": [["sprung_acceleration"]]}]}, 422, ""),
        ({"factors": [{"name": "criteria", "levels": [1]}]}, 422, "criteria"),
        ({"factors": [{"name": "no_such_setting", "levels": [1]}]}, 422, "no_such_setting"),
        ({"factors": [{"name": "theta_min", "levels": [-1]}]}, 422, "theta_min"),
        ({"factors": [{"name": "theta_min", "levels": ["0.2"]}]}, 422, "theta_min"),
        ({"factors": [{"name": "theta_min", "levels": [0.2, 0.2]}]}, 422, "repeated"),
        ({"factors": [FACTORS[0], FACTORS[0]]}, 422, "twice"),
        ({"factors": [{"name": "theta_min", "levels": [0.2]}], "beta": 3}, 422, "beta"),
        ({"simulations_per_situation": 0}, 422, "simulations_per_situation"),
        ({"region": "nowhere"}, 422, "nowhere"),
        ({"vehicle_id": 999_999}, 422, "vehicle"),
        ({"reference_campaign_id": 999_999}, 422, "reference_campaign_id"),
        ({"seed": -1}, 422, "seed"),
        # Every variant meets the campaign limits: the variant's N is the service's limit + 1.
        (
            {"factors": [{"name": "simulations_per_situation", "levels": [1001]}]},
            422,
            "simulations_per_situation",
        ),
        # The variant limit: 1 + 40 levels.
        (
            {"factors": [{"name": "mileage_km", "levels": [1000.0 + i for i in range(40)]}]},
            422,
            "ROADLOAD_MAX_STUDY_VARIANTS",
        ),
    ],
)
def test_invalid_requests_are_422_naming_the_field_and_store_nothing(
    client: StrictClient,
    engineer: Actor,
    app: FastAPI,
    body: dict[str, Any],
    status: int,
    words: str,
) -> None:
    before = _stored_studies(app, engineer.id)
    create_body = {"region": "A", "seed": 7, **SMALL, "factors": FACTORS, **body}
    response = client.post(STUDIES, json=create_body, headers=engineer.headers)
    assert_problem(response, status, words)
    assert _stored_studies(app, engineer.id) == before


def test_a_variant_above_the_sample_limit_is_named(
    client: StrictClient, engineer: Actor, app: FastAPI, settings: Settings
) -> None:
    before = _stored_studies(app, engineer.id)
    # A profile length whose variant alone exceeds max_profile_samples (L / Δx).
    too_long_km = settings.max_profile_samples * 0.05 / 1000.0 * 2
    response = client.post(
        STUDIES,
        json={
            "region": "A",
            **SMALL,
            "factors": [{"name": "profile_length_km", "levels": [too_long_km]}],
        },
        headers=engineer.headers,
    )
    body = assert_problem(response, 422, "variant profile_length_km=")
    assert body["setting"] == "ROADLOAD_MAX_PROFILE_SAMPLES"
    assert _stored_studies(app, engineer.id) == before


def test_viewers_cannot_create_and_others_cannot_cancel(
    client: StrictClient, engineer: Actor, other_engineer: Actor, viewer: Actor, admin: Actor
) -> None:
    assert_problem(
        client.post(STUDIES, json={"region": "A", "factors": FACTORS}, headers=viewer.headers),
        403,
    )
    study = create(client, engineer)
    url = f"{STUDIES}/{study['id']}"
    assert client.get(url, headers=viewer.headers).status_code == 200
    assert_problem(client.post(f"{url}/cancel", headers=other_engineer.headers), 403, "owner")
    assert_problem(client.delete(url, headers=engineer.headers), 409, "queued")
    cancelled = client.post(f"{url}/cancel", headers=admin.headers)
    assert cancelled.status_code == 200 and cancelled.json()["status"] == "cancelled"
    assert_problem(client.post(f"{url}/cancel", headers=engineer.headers), 409, "cancelled")
    assert_problem(client.get(f"{url}/results", headers=engineer.headers), 409)
    assert client.delete(url, headers=engineer.headers).status_code == 204
    assert_problem(client.get(url, headers=engineer.headers), 404)


def test_a_running_study_cancelled_stores_no_further_chunk(
    client: StrictClient, engineer: Actor, app: FastAPI, settings: Settings
) -> None:
    from roadload_service.studies import flows

    factory = app.state.sessionmaker
    study = create(client, engineer)
    sid = study["id"]
    first, *rest = chunk_indices(app, sid)
    flows.run_chunk(factory, settings, sid, first)
    running = client.get(f"{STUDIES}/{sid}", headers=engineer.headers).json()
    assert running["status"] == "running" and running["profiles_done"] == 2 * 15 // 2
    assert 0 < running["progress"] < 1
    # Started: the cancel is cooperative, the job turns cancelled when a unit notices.
    asked = client.post(f"{STUDIES}/{sid}/cancel", headers=engineer.headers).json()
    assert asked["cancel_requested"] is True
    for index in rest:
        flows.run_chunk(factory, settings, sid, index)
    flows.aggregate(factory, settings, sid)
    final = client.get(f"{STUDIES}/{sid}", headers=engineer.headers).json()
    assert final["status"] == "cancelled" and final["profiles_done"] == 2 * 15 // 2
    with factory() as session:
        job_id = session.scalar(select(Study.job_id).where(Study.id == sid))
        finished = session.scalar(
            select(func.count())
            .select_from(JobUnit)
            .where(JobUnit.job_id == job_id, JobUnit.finished_at.is_not(None))
        )
        assert finished == 1
        row = session.get(Study, sid)
        assert row is not None and row.result_path is None


def test_list_and_filters(
    client: StrictClient, engineer: Actor, other_engineer: Actor, run_inline: Callable[[int], None]
) -> None:
    done = run_study(client, engineer, run_inline)
    queued = create(client, other_engineer, region="B")
    page = client.get(STUDIES, params={"owner": engineer.id}, headers=engineer.headers).json()
    assert [s["id"] for s in page["items"]] == [done["id"]]
    assert (
        page["items"][0] == client.get(f"{STUDIES}/{done['id']}", headers=engineer.headers).json()
    )
    by_region = client.get(
        STUDIES, params={"region": "B", "owner": other_engineer.id}, headers=engineer.headers
    ).json()
    assert [s["id"] for s in by_region["items"]] == [queued["id"]]
    queued_page = client.get(
        STUDIES, params={"status": "queued", "owner": engineer.id}, headers=engineer.headers
    ).json()
    assert queued_page["total"] == 0


def test_tornado_and_quantile_plots(
    client: StrictClient, engineer: Actor, run_inline: Callable[[int], None]
) -> None:
    factors = [
        {"name": "mileage_km", "levels": [50_000.0]},
        {"name": "tyre_stiffness_factor", "levels": [1.25]},
    ]
    study = run_study(client, engineer, run_inline, factors=factors)
    sid = study["id"]
    doc = client.get(f"{STUDIES}/{sid}/results", headers=engineer.headers).json()
    criterion = doc["criteria"][-1]
    fig = client.get(
        f"{STUDIES}/{sid}/plots/tornado", params={"criterion": criterion}, headers=engineer.headers
    ).json()
    (bars,) = fig["data"]
    assert bars["type"] == "bar" and bars["orientation"] == "h"
    by_label = {row["label"]: row for row in doc["factors"]}
    assert bars["y"] == [
        label
        for name in doc["ranking"][criterion]
        for label, row in by_label.items()
        if row["name"] == name
    ]
    for label, x, plus, minus in zip(
        bars["y"], bars["x"], bars["error_x"]["array"], bars["error_x"]["arrayminus"], strict=True
    ):
        ratio = by_label[label]["ratio"][criterion]
        # The bar is ln(ratio), the whiskers reach ln of the interval's ends (to rounding).
        assert x == pytest.approx(math.log(ratio["value"]), rel=1e-12)
        assert x + plus == pytest.approx(math.log(ratio["high"]), rel=1e-12, abs=1e-12)
        assert x - minus == pytest.approx(math.log(ratio["low"]), rel=1e-12, abs=1e-12)
    # Damage is proportional to the mileage: the ratio is the mileages' (to rounding).
    mileage = by_label["mileage_km=50000"]["ratio"][criterion]
    assert mileage["value"] == pytest.approx(50_000.0 / doc["settings"]["mileage_km"], rel=1e-12)

    quantile = client.get(f"{STUDIES}/{sid}/plots/quantile", headers=engineer.headers).json()
    curves = [t for t in quantile["data"] if t["mode"] == "lines+markers"]
    assert [t["name"] for t in curves] == [v["label"] for v in study["plan"]["variants"]]
    baseline = client.get(f"{STUDIES}/{sid}/variants/0/results", headers=engineer.headers).json()
    assert sorted(baseline["customers"][doc["criteria"][0]]) == curves[0]["x"]
    assert_problem(
        client.get(
            f"{STUDIES}/{sid}/plots/tornado",
            params={"criterion": "nope"},
            headers=engineer.headers,
        ),
        422,
        "criterion",
    )


def test_deleting_a_finished_study_removes_its_files(
    client: StrictClient,
    engineer: Actor,
    run_inline: Callable[[int], None],
    settings: Settings,
    app: FastAPI,
) -> None:
    study = run_study(client, engineer, run_inline, factors=FACTORS[:1])
    directory = settings.data_dir / "studies" / str(study["id"])
    assert (directory / "study.json").is_file()
    assert client.delete(f"{STUDIES}/{study['id']}", headers=engineer.headers).status_code == 204
    assert not directory.exists()
    with app.state.sessionmaker() as session:
        assert session.get(Job, study["job_id"]) is None


def test_an_unreadable_chunk_file_is_simulated_again(
    client: StrictClient, engineer: Actor, app: FastAPI, settings: Settings
) -> None:
    from roadload_service.studies import flows

    factory = app.state.sessionmaker
    study = create(client, engineer, factors=FACTORS[1:])
    sid = study["id"]
    indices = chunk_indices(app, sid)
    for index in indices:
        flows.run_chunk(factory, settings, sid, index)
    # Variant 1's first chunk, damaged on disk after it was stored.
    damaged = settings.data_dir / "studies" / str(sid) / "variants" / "1" / "chunks" / "00000.npz"
    damaged.write_bytes(b"not an npz file")
    flows.aggregate(factory, settings, sid)
    with factory() as session:
        units = {
            (u.name, u.index): u
            for u in session.scalars(select(JobUnit).where(JobUnit.job_id == study["job_id"]))
        }
    # Unit 2 is variant 1's chunk 0 (variant 0 has units 0 and 1): unsent, for the reaper.
    assert units[("chunk", 2)].finished_at is None and units[("chunk", 2)].sent_at is None
    assert units[("aggregate", 0)].sent_at is None
    assert all(units[("chunk", i)].finished_at is not None for i in (0, 1, 3))
    assert client.get(f"{STUDIES}/{sid}", headers=engineer.headers).json()["status"] == "running"
    flows.run_chunk(factory, settings, sid, 2)
    flows.aggregate(factory, settings, sid)
    done = client.get(f"{STUDIES}/{sid}", headers=engineer.headers).json()
    assert done["status"] == "succeeded"
    doc = client.get(f"{STUDIES}/{sid}/results", headers=engineer.headers).json()
    expected = _core_study(FACTORS[1:])
    assert _without_provenance(doc) == _without_provenance(
        json.loads(json.dumps(expected.document))
    )


def test_creation_is_audited(client: StrictClient, engineer: Actor, admin: Actor) -> None:
    study = create(client, engineer)
    entries = client.get(
        f"{API}/audit",
        params={"object_type": "study", "object_id": study["id"]},
        headers=admin.headers,
    ).json()["items"]
    assert [e["action"] for e in entries] == ["study.create"]
    assert entries[0]["actor_id"] == engineer.id
    assert entries[0]["detail"]["factors"] == [f["name"] for f in FACTORS]
    assert entries[0]["detail"]["variants"] == 3


def test_its_job_names_the_study(client: StrictClient, engineer: Actor, admin: Actor) -> None:
    study = create(client, engineer)
    job = client.get(f"{API}/jobs/{study['job_id']}", headers=admin.headers).json()
    assert job["kind"] == "study" and job["status"] == "queued"
    assert job["subject"] == {"collection": "studies", "id": study["id"]}
    listed = client.get(f"{API}/jobs", params={"kind": "study"}, headers=admin.headers).json()
    assert study["job_id"] in [j["id"] for j in listed["items"]]
    assert {j["kind"] for j in listed["items"]} == {"study"}


def test_a_study_is_a_submission_held_to_the_active_jobs_limit(
    settings: Settings, engineer: Actor, app: FastAPI
) -> None:
    from roadload_service.app import create_app

    engine = app.state.sessionmaker.kw["bind"]
    limited = create_app(settings.model_copy(update={"max_active_jobs_per_user": 1}), engine=engine)
    body = {"region": "A", "seed": 7, **SMALL, "factors": FACTORS}
    with StrictClient(limited) as client:
        assert client.post(STUDIES, json=body, headers=engineer.headers).status_code == 202
        assert_problem(client.post(STUDIES, json=body, headers=engineer.headers), 429)
    assert _stored_studies(app, engineer.id) == 1
