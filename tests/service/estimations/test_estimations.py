"""Estimations through the API with the task body run in-process (issue 4 item 10).

Upload → estimate → accept → dataset version from the accepted evidence, the 409s and 422s
on the way, the profile and plots, the audit trail, and the reaper's handling of estimation
jobs (never sent, stale, out of attempts) next to campaigns.
"""

from __future__ import annotations

import csv
import io
from functools import cache
from typing import Any

import pytest
from fastapi import FastAPI
from sqlalchemy import select, update
from sqlalchemy.orm import Session

from roadload import read_opencrg
from roadload_service.audit.models import AuditEntry
from roadload_service.campaigns import scheduled as campaign_kind
from roadload_service.estimations import flows, service
from roadload_service.estimations import scheduled as estimation_kind
from roadload_service.estimations.models import Estimation
from roadload_service.jobs.models import Job, JobUnit
from roadload_service.settings import Settings
from tests.service.api.conftest import Actor, StrictClient, assert_problem

from .conftest import ESTIMATIONS, upload
from .synthetic import CHANNEL_MAP, Recording, recording

S0_TOLERANCE = 0.15
"""The issue's line for the paper's three sensors (the core's round trip met it with 3 %)."""


@cache
def _recording(seed: int, speed_kmh: float, length_m: float = 1000.0) -> Recording:
    return recording(seed, speed_kmh=speed_kmh, length_m=length_m)


def _measurement(
    client: StrictClient, actor: Actor, rec: Recording, region: str | None, road_type: str
) -> dict[str, Any]:
    meta = {"channel_map": CHANNEL_MAP, "road_type": road_type}
    if region is not None:
        meta["region"] = region
    response = upload(client, actor, rec.content, metadata=meta)
    assert response.status_code == 201, response.text
    body: dict[str, Any] = response.json()
    return body


def _start(client: StrictClient, actor: Actor, measurement_id: int, **extra: Any) -> dict[str, Any]:
    response = client.post(
        ESTIMATIONS, json={"measurement_id": measurement_id, **extra}, headers=actor.headers
    )
    assert response.status_code == 202, response.text
    body: dict[str, Any] = response.json()
    assert response.headers["location"] == f"{ESTIMATIONS}/{body['id']}"
    assert body["status"] == "queued" and body["s0_m3"] is None
    return body


def test_upload_estimate_accept_and_build_a_version(
    client: StrictClient,
    engineer: Actor,
    other_engineer: Actor,
    viewer: Actor,
    admin: Actor,
    region: dict[str, Any],
    run: Any,
) -> None:
    recs = [_recording(11, 40.0), _recording(12, 60.0)]
    ids = []
    for rec in recs:
        m = _measurement(client, engineer, rec, region["name"], "city")
        est = _start(client, engineer, m["id"], payload="0%")
        run(est["id"])
        ids.append(est["id"])
    got = client.get(f"{ESTIMATIONS}/{ids[0]}", headers=viewer.headers).json()
    assert got["status"] == "succeeded" and got["progress"] == 1.0 and got["attempts"] == 1
    assert got["iso_class"] in {"A", "B", "C"} and got["iri_m_per_km"] > 0
    assert got["mean_speed_kmh"] == pytest.approx(40.0, rel=0.02)
    # A 1 km drive holds four or five complete 200 m sections (the filter's start and the
    # speed smoothing shorten the profile a little).
    assert len(got["sections"]) in (4, 5) and got["sections"][0]["end_m"] == 200.0
    assert got["result"]["channels"] == [
        "suspension_travel",
        "sprung_acceleration",
        "unsprung_acceleration",
    ]
    assert abs(got["s0_m3"] / recs[0].s0_true_m3 - 1) < S0_TOLERANCE
    listing = client.get(ESTIMATIONS, params={"owner": engineer.id}, headers=viewer.headers)
    assert [e["id"] for e in listing.json()["items"]] == ids[::-1]

    # Profile files, written by the core's writers.
    csv_text = client.get(f"{ESTIMATIONS}/{ids[0]}/profile", headers=viewer.headers).text
    rows = list(csv.reader(io.StringIO(csv_text)))
    assert rows[0] == ["distance_m", "height_m"] and len(rows) > 19_000
    crg = client.get(
        f"{ESTIMATIONS}/{ids[0]}/profile", params={"format": "crg"}, headers=viewer.headers
    )
    distance, heights = read_opencrg(io.StringIO(crg.text))
    assert distance[1] - distance[0] == pytest.approx(0.05) and heights.size == len(rows) - 1
    assert heights[100] == pytest.approx(float(rows[101][1]), abs=1e-6)
    bad_format = client.get(
        f"{ESTIMATIONS}/{ids[0]}/profile", params={"format": "xls"}, headers=viewer.headers
    )
    assert_problem(bad_format, 422)
    psd = client.get(f"{ESTIMATIONS}/{ids[0]}/plots/psd", headers=viewer.headers).json()
    names = [t["name"] for t in psd["data"]]
    assert "estimate" in names and any(n.startswith("fitted ISO line") for n in names)
    assert sum(n.endswith("lower bound") for n in names) == 7  # classes B to H begin
    assert [a["text"] for a in psd["layout"]["annotations"]] == list("ABCDEFGH")
    prof = client.get(f"{ESTIMATIONS}/{ids[0]}/plots/profile", headers=viewer.headers).json()
    assert prof["layout"]["meta"]["decimated"] is True
    assert prof["layout"]["meta"]["points"] <= 5000 < prof["layout"]["meta"]["samples"]

    # Acceptance: the owner or an admin, once.
    accept = f"{ESTIMATIONS}/{ids[0]}/accept"
    assert_problem(client.post(accept, headers=other_engineer.headers), 403)
    assert_problem(client.post(accept, headers=viewer.headers), 403)
    done = client.post(accept, headers=engineer.headers)
    assert done.status_code == 200, done.text
    assert done.json()["accepted"] and done.json()["road_type"] == "city"
    assert done.json()["region_id"] == region["id"]
    assert_problem(client.post(accept, headers=admin.headers), 409, "already accepted")
    assert client.post(f"{ESTIMATIONS}/{ids[1]}/accept", headers=admin.headers).status_code == 200

    build = f"/api/v1/regions/{region['id']}/versions/from-estimations"
    assert_problem(client.post(build, json={"reason": "x"}, headers=engineer.headers), 403)
    body = {"reason": "two city drives", "confirm": True}  # 2 < 5 drives: confirmed (issue 15)
    response = client.post(build, json=body, headers=admin.headers)
    assert response.status_code == 201, response.text
    version = response.json()
    assert version["number"] == 2 and version["reason"] == "two city drives"
    assert f"city: {ids[0]}, {ids[1]}" in version["source"]
    city = version["dataset"]["road_types"]["city"]
    s0 = [client.get(f"{ESTIMATIONS}/{i}", headers=viewer.headers).json()["s0_m3"] for i in ids]
    assert city["S0_mean"] == pytest.approx(sum(s0) / 2)
    # Two drives are too few for a standard deviation (5 needed): the stds are version 1's.
    assert [(k["road_type"], k["statistics"]) for k in version["evidence"]["kept"]] == [
        ("city", ["S0_std", "theta_std", "speed_std"])
    ]
    assert "2 drives; at least 5 are needed" in version["evidence"]["message"]
    assert version["evidence"]["message"] in version["source"]
    assert city["speed_mean"] == pytest.approx(50.0, rel=0.02)
    truth = sum(r.s0_true_m3 for r in recs) / 2
    assert abs(city["S0_mean"] / truth - 1) < S0_TOLERANCE
    # Other road types and the usage table are carried over from version 1.
    first = client.get(f"/api/v1/regions/{region['id']}/versions/1", headers=viewer.headers)
    before = first.json()["dataset"]
    assert version["dataset"]["road_types"]["highway"] == before["road_types"]["highway"]
    assert version["dataset"]["usage_percent"] == before["usage_percent"]
    for std in ("S0_std", "theta_std", "speed_std"):
        assert city[std] == before["road_types"]["city"][std]
    assert city["S0_mean"] != before["road_types"]["city"]["S0_mean"]

    audit = client.get("/api/v1/audit", params={"limit": 200}, headers=admin.headers).json()
    actions = {(e["action"], e["object_id"]) for e in audit["items"]}
    assert ("estimation.accept", ids[0]) in actions and ("estimation.accept", ids[1]) in actions
    assert ("dataset_version.from_estimations", version["id"]) in actions

    # Deleting a recording keeps the statistics estimated (and accepted) from it.
    measurement_id = got["measurement_id"]
    deleted = client.delete(f"/api/v1/measurements/{measurement_id}", headers=admin.headers)
    assert deleted.status_code == 204
    kept = client.get(f"{ESTIMATIONS}/{ids[0]}", headers=viewer.headers).json()
    assert kept["measurement_id"] is None and kept["accepted"] and kept["s0_m3"] == s0[0]


def test_nothing_accepted_is_422_and_a_failed_estimation_cannot_be_accepted(
    client: StrictClient, engineer: Actor, admin: Actor, region: dict[str, Any], run: Any
) -> None:
    build = f"/api/v1/regions/{region['id']}/versions/from-estimations"
    response = client.post(build, json={"reason": "nothing yet"}, headers=admin.headers)
    assert_problem(response, 422, "no accepted estimation")
    missing = "/api/v1/regions/999999/versions/from-estimations"
    assert_problem(client.post(missing, json={"reason": "r"}, headers=admin.headers), 404)
    # 300 m driven: readable, but too short for S0 and θ; the job fails with the core's line.
    short = _measurement(client, engineer, _recording(13, 50.0, 300.0), region["name"], "city")
    est = _start(client, engineer, short["id"])
    run(est["id"])
    got = client.get(f"{ESTIMATIONS}/{est['id']}", headers=engineer.headers).json()
    assert got["status"] == "failed" and "too short" in got["error"], got
    accept = client.post(f"{ESTIMATIONS}/{est['id']}/accept", headers=engineer.headers)
    assert_problem(accept, 409, "has not succeeded")
    assert_problem(
        client.get(f"{ESTIMATIONS}/{est['id']}/plots/psd", headers=engineer.headers), 409
    )
    # A succeeded estimation of a measurement without a region cannot become evidence.
    loose = _measurement(client, engineer, _recording(11, 40.0), None, "city")
    est = _start(client, engineer, loose["id"])
    run(est["id"])
    accept = client.post(f"{ESTIMATIONS}/{est['id']}/accept", headers=engineer.headers)
    assert_problem(accept, 422, "no region or road type")


def test_start_checks_the_measurement_vehicle_and_body(
    client: StrictClient, engineer: Actor, admin: Actor
) -> None:
    assert_problem(
        client.post(ESTIMATIONS, json={"measurement_id": 999999}, headers=engineer.headers),
        422,
        "no measurement 999999",
    )
    # No channel map and none of the default names: the estimation cannot start.
    plain = upload(
        client, engineer, b"t,a\ns,g\n" + b"".join(f"{k / 100},1\n".encode() for k in range(40))
    ).json()
    response = client.post(
        ESTIMATIONS, json={"measurement_id": plain["id"]}, headers=engineer.headers
    )
    assert_problem(response, 422, "channel map")
    rec = _recording(11, 40.0)
    m = upload(client, engineer, rec.content, metadata={"channel_map": CHANNEL_MAP}).json()
    for body, status, text in [
        ({"measurement_id": m["id"], "vehicle_id": 999999}, 422, "no vehicle"),
        ({"measurement_id": m["id"], "payload": "70%"}, 422, "payload"),
        ({"measurement_id": m["id"], "surprise": 1}, 422, "surprise"),
    ]:
        assert_problem(client.post(ESTIMATIONS, json=body, headers=engineer.headers), status, text)
    assert_problem(client.get(f"{ESTIMATIONS}/999999", headers=engineer.headers), 404)
    started = _start(client, engineer, m["id"])
    cancelled = client.post(f"{ESTIMATIONS}/{started['id']}/cancel", headers=admin.headers)
    assert cancelled.json()["status"] == "cancelled"
    again = client.post(f"{ESTIMATIONS}/{started['id']}/cancel", headers=admin.headers)
    assert_problem(again, 409)


def _job(session: Session, estimation_id: int) -> Job:
    row = session.get(Estimation, estimation_id)
    assert row is not None and row.job_id is not None
    job = session.get(Job, row.job_id)
    assert job is not None
    return job


def test_reaper_sends_the_never_sent_reruns_the_stale_and_fails_the_exhausted(
    app: FastAPI, settings: Settings, client: StrictClient, engineer: Actor
) -> None:
    factory = app.state.sessionmaker
    rec = _recording(11, 40.0)
    m = upload(client, engineer, rec.content, metadata={"channel_map": CHANNEL_MAP}).json()
    with factory() as session:
        row = service.create_estimation(
            session, settings, owner_id=engineer.id, measurement_id=m["id"], enqueue=False
        )
        never_sent = row.id
    with factory() as session:
        assert _job(session, never_sent).sent_at is None
    campaigns_before = campaign_kind.reap(factory, settings, stale_after_s=0.0)
    report = estimation_kind.reap(factory, settings, stale_after_s=0.0)
    assert report["estimations_sent"] >= 1
    with factory() as session:
        job = _job(session, never_sent)
        unit = session.scalar(select(JobUnit).where(JobUnit.job_id == job.id))
        assert job.sent_at is not None and unit is not None and unit.celery_task_id is not None
    # The campaigns' reaper does not see estimation jobs: its report is unchanged by them.
    assert (
        campaign_kind.reap(factory, settings, stale_after_s=0.0)["campaigns"]
        == campaigns_before["campaigns"]
    )

    # An attempt whose worker died: running, heartbeat stale -> sent again, attempts kept.
    with factory() as session:
        job = _job(session, never_sent)
        session.execute(
            update(JobUnit)
            .where(JobUnit.job_id == job.id)
            .values(started_at=job.sent_at, heartbeat_at=job.sent_at, attempts=1)
        )
        session.execute(
            update(Job)
            .where(Job.id == job.id)
            .values(status="running", attempts=1, heartbeat_at=job.sent_at)
        )
        session.commit()
    estimation_kind.reap(factory, settings, stale_after_s=0.0)
    with factory() as session:
        job = _job(session, never_sent)
        assert job.status == "running" and job.attempts == 1
        # The re-sent message runs it to the end, counting a second attempt.
    flows.run_estimation(factory, settings, never_sent, stale_after_s=0.0, delivery_id="second")
    with factory() as session:
        job = _job(session, never_sent)
        assert job.status == "succeeded" and job.attempts == 2

    # Out of attempts: the reaper fails it with a readable error instead of sending it.
    with factory() as session:
        row = service.create_estimation(
            session, settings, owner_id=engineer.id, measurement_id=m["id"], enqueue=False
        )
        exhausted = row.id
        job = _job(session, exhausted)
        session.execute(update(Job).where(Job.id == job.id).values(attempts=job.max_attempts))
        session.execute(
            update(JobUnit).where(JobUnit.job_id == job.id).values(attempts=job.max_attempts)
        )
        session.commit()
    estimation_kind.reap(factory, settings, stale_after_s=0.0)
    got = client.get(f"{ESTIMATIONS}/{exhausted}", headers=engineer.headers).json()
    assert got["status"] == "failed" and "did not finish in 3 attempts" in got["error"]


def test_a_duplicate_message_is_dropped_while_the_first_attempt_is_alive(
    app: FastAPI, settings: Settings, client: StrictClient, engineer: Actor
) -> None:
    factory = app.state.sessionmaker
    rec = _recording(11, 40.0)
    m = upload(client, engineer, rec.content, metadata={"channel_map": CHANNEL_MAP}).json()
    est = _start(client, engineer, m["id"])
    start = flows.start(factory, est["id"], delivery_id="first", stale_after_s=60.0)
    assert start is not None
    # Another message while "first" beats: nothing runs, no attempt counted.
    flows.run_estimation(factory, settings, est["id"], stale_after_s=60.0, delivery_id="dup")
    with factory() as session:
        job = _job(session, est["id"])
        assert job.status == "running" and job.attempts == 1
        entries = session.scalars(select(AuditEntry).where(AuditEntry.object_type == "estimation"))
        assert all(e.object_id != est["id"] for e in entries)


def test_an_estimation_is_a_job_submission_under_the_active_job_limit(
    settings: Settings, engine: Any, engineer: Actor
) -> None:
    from roadload_service.app import create_app

    limited = create_app(settings.model_copy(update={"max_active_jobs_per_user": 1}), engine=engine)
    with StrictClient(limited) as client:
        rec = _recording(11, 40.0)
        m = upload(client, engineer, rec.content, metadata={"channel_map": CHANNEL_MAP}).json()
        first = client.post(ESTIMATIONS, json={"measurement_id": m["id"]}, headers=engineer.headers)
        assert first.status_code == 202, first.text
        # Nothing runs it here: it stays queued, so a second one is over the limit.
        second = client.post(
            ESTIMATIONS, json={"measurement_id": m["id"]}, headers=engineer.headers
        )
        assert_problem(second, 429)
        assert "retry-after" in second.headers
        client.post(f"{ESTIMATIONS}/{first.json()['id']}/cancel", headers=engineer.headers)
