"""Schedule routes: API = CLI, replay, refusals naming the field, roads of estimations, plots."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from sqlalchemy import func, select

import roadload
from roadload_cli.main import main as cli_main
from roadload_service.campaigns.models import Campaign
from roadload_service.datasets.models import Region
from roadload_service.estimations.models import Estimation
from roadload_service.jobs.models import Job
from roadload_service.schedules import flows
from roadload_service.schedules.models import Schedule
from roadload_service.schedules.storage import schedule_relpath
from roadload_service.settings import Settings
from tests.service.api.conftest import Actor, StrictClient, assert_problem
from tests.service.schedules.conftest import API, Succeeded, run_campaign

SCHEDULES = f"{API}/schedules"

# Two generated ISO 8608 roads (explicit seeds) at different speeds and payloads: enough for the
# solver to match two criteria at four slopes only approximately, so the laps are not trivial.
EVENTS: list[dict[str, Any]] = [
    {"name": "smooth", "road": "B:0.5:3", "speed_kmh": 80.0},
    {"name": "rough", "road": "D:0.5:4", "speed_kmh": 40.0, "payload": "100%", "lap_km": 2.0},
]
CLI_EVENTS = ["smooth=B:0.5:3@80", "rough=D:0.5:4@40,payload=100%,lap_km=2"]

# Provenance says who ran it: the CLI names its result file and digest, the service its
# campaign and schedule ids. Everything else is the same computation on the same inputs.
PROVENANCE = {"result_file", "result_sha256", "campaign_id", "schedule_id"}


def create(
    client: StrictClient, actor: Actor, campaign_id: int, status: int = 202, **body: Any
) -> dict[str, Any]:
    payload = {"campaign_id": campaign_id, "events": EVENTS, **body}
    response = client.post(SCHEDULES, json=payload, headers=actor.headers)
    assert response.status_code == status, response.text
    out: dict[str, Any] = response.json()
    if status == 202:
        assert response.headers["location"] == f"{SCHEDULES}/{out['id']}"
    return out


def run(
    client: StrictClient,
    actor: Actor,
    run_inline: Callable[[int], None],
    campaign_id: int,
    **body: Any,
) -> dict[str, Any]:
    made = create(client, actor, campaign_id, **body)
    assert made["status"] == "queued"
    run_inline(made["id"])
    got: dict[str, Any] = client.get(f"{SCHEDULES}/{made['id']}", headers=actor.headers).json()
    assert got["status"] == "succeeded", got
    return got


def _results(client: StrictClient, actor: Actor, schedule_id: int) -> dict[str, Any]:
    response = client.get(f"{SCHEDULES}/{schedule_id}/results", headers=actor.headers)
    assert response.status_code == 200, response.text
    doc: dict[str, Any] = response.json()
    return doc


def _without_provenance(doc: dict[str, Any]) -> dict[str, Any]:
    campaign = {k: v for k, v in doc["campaign"].items() if k not in PROVENANCE}
    return {**doc, "campaign": campaign}


def _cli(tmp_path: Path, result_path: Path, *extra: str) -> dict[str, Any]:
    out = tmp_path / "schedule.json"
    argv = ["schedule", "--result", str(result_path), "--out", str(out), "--quiet"]
    for event in CLI_EVENTS:
        argv += ["--event", event]
    assert cli_main([*argv, *extra]) == 0
    doc: dict[str, Any] = json.loads(out.read_text("utf-8"))
    return doc


def _stored(app: FastAPI, owner_id: int) -> int:
    with app.state.sessionmaker() as session:
        return int(
            session.scalar(
                select(func.count()).select_from(Schedule).where(Schedule.owner_id == owner_id)
            )
            or 0
        )


# -- API = CLI ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("body", "flags"),
    [
        ({}, ()),
        (
            {"target": "envelope", "quantile": 0.9, "slopes": [4.0, 8.0], "weights": {}},
            ("--target", "envelope", "--quantile", "0.9", "--slopes", "4,8"),
        ),
    ],
    ids=["defaults", "envelope-q0.9-slopes"],
)
def test_the_api_schedule_equals_the_cli_schedule(
    client: StrictClient,
    engineer: Actor,
    run_inline: Callable[[int], None],
    campaign: Succeeded,
    tmp_path: Path,
    body: dict[str, Any],
    flags: tuple[str, ...],
) -> None:
    made = run(client, engineer, run_inline, campaign.id, **body)
    api_doc = _results(client, engineer, made["id"])
    # The CLI on the campaign's result as a user downloads it: result.json and, beside it,
    # the spectra sidecar its manifest names.
    result = client.get(f"{API}/campaigns/{campaign.id}/results", headers=engineer.headers)
    assert result.status_code == 200
    sidecar = result.json()["spectra"]["file"]
    spectra = client.get(f"{API}/campaigns/{campaign.id}/{sidecar}", headers=engineer.headers)
    assert spectra.status_code == 200, spectra.text
    downloaded = tmp_path / "download"
    downloaded.mkdir()
    (downloaded / "result.json").write_bytes(result.content)
    (downloaded / sidecar).write_bytes(spectra.content)
    cli_doc = _cli(tmp_path, downloaded / "result.json", *flags)
    assert _without_provenance(api_doc) == _without_provenance(cli_doc)
    assert api_doc["campaign"]["campaign_id"] == campaign.id
    assert api_doc["campaign"]["schedule_id"] == made["id"]
    # Not a vacuous equality: a real schedule, with laps and both spectra.
    assert sum(e["repetitions"] for e in api_doc["events"]) > 0
    assert api_doc["test_km"] > 0
    assert set(api_doc["spectra"]) == set(api_doc["criteria"])
    if body:
        assert api_doc["target_mode"] == "envelope" and api_doc["quantile"] == 0.9
        assert set(api_doc["slopes"]) == {"4", "8"}
    # The status body names the request as stored.
    assert made["events"][0] == {
        "name": "smooth",
        "road": "B:0.5:3",
        "speed_kmh": 80.0,
        "payload": "50%",
        "lap_km": None,
    }


def test_achieved_is_the_sum_of_laps_times_damage_per_lap(
    client: StrictClient,
    engineer: Actor,
    run_inline: Callable[[int], None],
    campaign: Succeeded,
) -> None:
    doc = _results(client, engineer, run(client, engineer, run_inline, campaign.id)["id"])
    for criterion in doc["criteria"]:
        total = 0.0
        for event in doc["events"]:
            total += event["repetitions"] * event["damage"][criterion]
        assert doc["achieved"][criterion] == total
    km = sum(e["repetitions"] * e["lap_km"] for e in doc["events"])
    assert doc["test_km"] == pytest.approx(km, rel=1e-12)
    assert doc["equivalence_ratio"] == pytest.approx(doc["mileage_km"] / km, rel=1e-12)


# -- Idempotency-Key ----------------------------------------------------------------------------
def test_idempotent_create(
    client: StrictClient, engineer: Actor, app: FastAPI, campaign: Succeeded
) -> None:
    headers = engineer.headers | {"Idempotency-Key": f"schedule-{engineer.id}"}
    body = {"campaign_id": campaign.id, "events": EVENTS}
    first = client.post(SCHEDULES, json=body, headers=headers)
    again = client.post(SCHEDULES, json=body, headers=headers)
    assert first.status_code == again.status_code == 202
    assert first.json()["id"] == again.json()["id"]
    assert again.headers["location"] == first.headers["location"]
    assert _stored(app, engineer.id) == 1
    # The same key with another body is refused, and stores nothing.
    other = client.post(SCHEDULES, json={**body, "target": "envelope"}, headers=headers)
    assert_problem(other, 422, "Idempotency-Key")
    assert _stored(app, engineer.id) == 1


# -- refusals -----------------------------------------------------------------------------------
def _event(**changes: Any) -> dict[str, Any]:
    return {**EVENTS[0], **changes}


@pytest.mark.parametrize(
    ("body", "field", "words"),
    [
        ({"events": [_event(road="/etc/passwd")]}, "events[0].road", "reads no file"),
        ({"events": [EVENTS[0], _event(name="r", road="roads/track.csv")]}, "events[1].road", ""),
        ({"events": [_event(road="Z:1")]}, "events[0].road", "ISO 8608"),
        ({"events": [_event(road="C:abc")]}, "events[0].road", "not a number"),
        ({"events": [_event(road="C:-1")]}, "events[0].road", "positive"),
        ({"events": [_event(road="C:1:-3")]}, "events[0].road", "seed"),
        # 10⁶ km at the campaign's step: far above the profile limit of the service.
        ({"events": [_event(road="C:1000000")]}, "events[0].road", "too long"),
        ({"events": [_event(road="C:1e308")]}, "events[0].road", "too long"),
        # Shorter than one wavelength of the band's lower edge.
        ({"events": [_event(road="C:0.001")]}, "events[0].road", "too short"),
        ({"events": [_event(road="estimation:999999")]}, "events[0].road", "no estimation"),
        ({"events": [_event(name="bad name")]}, "events[0].name", "letters"),
        ({"events": [EVENTS[0], _event()]}, "events[1].name", "twice"),
        ({"weights": {"no_such_criterion": 1.0}}, "weights", "no_such_criterion"),
        ({"campaign_id": 999_999}, "campaign_id", "no campaign"),
        # Checked by the body's schema: the field is the body's member.
        ({"quantile": 1.0}, "quantile", ""),
        ({"slopes": [25.0]}, "slopes", ""),
        ({"weights": {"sprung_acceleration": 0}}, "weights", ""),
        ({"target": "median"}, "target", ""),
        ({"events": []}, "events", ""),
        ({"events": [_event(name=f"e{i}") for i in range(51)]}, "events", ""),
        ({"events": [_event(speed_kmh="80")]}, "events", ""),
        ({"events": [_event(payload="75%")]}, "events", ""),
        ({"events": [{**EVENTS[0], "path": "x.csv"}]}, "events", ""),
    ],
)
def test_invalid_requests_are_422_naming_the_field_and_store_nothing(
    client: StrictClient,
    engineer: Actor,
    app: FastAPI,
    campaign: Succeeded,
    body: dict[str, Any],
    field: str,
    words: str,
) -> None:
    before = _stored(app, engineer.id)
    response = client.post(
        SCHEDULES,
        json={"campaign_id": campaign.id, "events": EVENTS, **body},
        headers=engineer.headers,
    )
    problem = assert_problem(response, 422, words)
    assert field in [e["field"] for e in problem["errors"]], problem
    if "." in field:  # the service's own checks name the event's member
        assert problem["errors"][0]["field"] == field
    assert _stored(app, engineer.id) == before


def test_a_campaign_without_a_result_is_409_and_stores_nothing(
    client: StrictClient, engineer: Actor, app: FastAPI
) -> None:
    made = client.post(
        f"{API}/campaigns",
        json={"region": "A", "seed": 5, "simulations_per_situation": 2, "profile_length_km": 0.5},
        headers=engineer.headers,
    )
    assert made.status_code == 202
    response = client.post(
        SCHEDULES,
        json={"campaign_id": made.json()["id"], "events": EVENTS},
        headers=engineer.headers,
    )
    assert_problem(response, 409, "succeeded campaign")
    assert _stored(app, engineer.id) == 0


def test_a_campaign_without_spectra_is_409(
    client: StrictClient, engineer: Actor, app: FastAPI, settings: Settings
) -> None:
    # A result written before spectra were counted: no ``spectra`` member, no sidecar.
    cid = run_campaign(app, settings, client, engineer)
    with app.state.sessionmaker() as session:
        row = session.get(Campaign, cid)
        assert row is not None and row.result_path is not None
        path = settings.data_dir / row.result_path
    doc = json.loads(path.read_text("utf-8"))
    sidecar = path.parent / doc.pop("spectra")["file"]
    sidecar.unlink()
    path.write_text(json.dumps(doc), encoding="utf-8")
    response = client.post(
        SCHEDULES, json={"campaign_id": cid, "events": EVENTS}, headers=engineer.headers
    )
    assert_problem(response, 409, "no load spectra")
    assert _stored(app, engineer.id) == 0


def test_viewers_cannot_create_and_others_cannot_cancel_or_delete(
    client: StrictClient,
    viewer: Actor,
    engineer: Actor,
    other_engineer: Actor,
    campaign: Succeeded,
) -> None:
    assert_problem(
        client.post(
            SCHEDULES, json={"campaign_id": campaign.id, "events": EVENTS}, headers=viewer.headers
        ),
        403,
    )
    made = create(client, engineer, campaign.id)
    # Anyone signed in reads it (as campaigns and studies); only its owner or an admin acts.
    assert client.get(f"{SCHEDULES}/{made['id']}", headers=viewer.headers).status_code == 200
    url = f"{SCHEDULES}/{made['id']}"
    assert_problem(client.post(f"{url}/cancel", headers=other_engineer.headers), 403)
    assert_problem(client.delete(url, headers=other_engineer.headers), 403)


# -- life of a schedule -------------------------------------------------------------------------
def test_results_and_plot_are_409_until_done_then_cancel_and_delete(
    client: StrictClient, engineer: Actor, app: FastAPI, settings: Settings, campaign: Succeeded
) -> None:
    made = create(client, engineer, campaign.id)
    url = f"{SCHEDULES}/{made['id']}"
    assert_problem(client.get(f"{url}/results", headers=engineer.headers), 409, "no result yet")
    assert_problem(client.get(f"{url}/plots/spectra", headers=engineer.headers), 409)
    assert_problem(client.delete(url, headers=engineer.headers), 409, "cancel it")
    cancelled = client.post(f"{url}/cancel", headers=engineer.headers)
    assert cancelled.status_code == 200 and cancelled.json()["status"] == "cancelled"
    assert client.delete(url, headers=engineer.headers).status_code == 204
    assert_problem(client.get(url, headers=engineer.headers), 404)
    with app.state.sessionmaker() as session:
        assert session.get(Job, made["job_id"]) is None


def test_a_cancel_while_running_stops_between_events_and_stores_nothing(
    client: StrictClient,
    engineer: Actor,
    run_inline: Callable[[int], None],
    settings: Settings,
    campaign: Succeeded,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    made = create(client, engineer, campaign.id)
    url = f"{SCHEDULES}/{made['id']}"
    real = flows.plan_schedule
    seen: list[float] = []

    def planning(*args: Any, progress: Callable[[float], None], **kwargs: Any) -> Any:
        def watched(fraction: float) -> None:
            seen.append(fraction)
            if len(seen) == 2:  # the first event simulated: the engineer cancels now
                asked = client.post(f"{url}/cancel", headers=engineer.headers)
                assert asked.status_code == 200, asked.text
                time.sleep(0.6)  # past the reporter's half-second between cancel reads
            progress(fraction)

        return real(*args, progress=watched, **kwargs)

    monkeypatch.setattr(flows, "plan_schedule", planning)
    run_inline(made["id"])
    got = client.get(url, headers=engineer.headers).json()
    assert got["status"] == "cancelled", got
    assert len(seen) == 2 and seen[0] < seen[1] < 1.0  # stopped after the first event
    assert not (settings.data_dir / schedule_relpath(made["id"])).exists()


def test_deleting_a_finished_schedule_removes_its_file(
    client: StrictClient,
    engineer: Actor,
    run_inline: Callable[[int], None],
    settings: Settings,
    campaign: Succeeded,
) -> None:
    made = run(client, engineer, run_inline, campaign.id)
    path = settings.data_dir / schedule_relpath(made["id"])
    assert path.is_file()
    assert client.delete(f"{SCHEDULES}/{made['id']}", headers=engineer.headers).status_code == 204
    assert not path.exists()


def test_a_schedule_whose_campaign_was_deleted_fails_saying_so(
    client: StrictClient,
    engineer: Actor,
    run_inline: Callable[[int], None],
    app: FastAPI,
    settings: Settings,
) -> None:
    cid = run_campaign(app, settings, client, engineer)
    made = create(client, engineer, cid)
    assert client.delete(f"{API}/campaigns/{cid}", headers=engineer.headers).status_code == 204
    run_inline(made["id"])
    got = client.get(f"{SCHEDULES}/{made['id']}", headers=engineer.headers).json()
    assert got["status"] == "failed" and "campaign was deleted" in got["error"]
    assert got["campaign_id"] is None


def test_running_twice_is_a_no_op(
    client: StrictClient,
    engineer: Actor,
    run_inline: Callable[[int], None],
    settings: Settings,
    campaign: Succeeded,
) -> None:
    made = run(client, engineer, run_inline, campaign.id)
    path = settings.data_dir / schedule_relpath(made["id"])
    before = path.stat().st_mtime_ns
    run_inline(made["id"])  # a redelivered message
    assert path.stat().st_mtime_ns == before
    got = client.get(f"{SCHEDULES}/{made['id']}", headers=engineer.headers).json()
    assert got["status"] == "succeeded" and got["attempts"] == 1


def test_spectra_plot(
    client: StrictClient,
    engineer: Actor,
    run_inline: Callable[[int], None],
    campaign: Succeeded,
) -> None:
    made = run(client, engineer, run_inline, campaign.id)
    doc = _results(client, engineer, made["id"])
    figure = client.get(f"{SCHEDULES}/{made['id']}/plots/spectra", headers=engineer.headers)
    assert figure.status_code == 200
    fig = figure.json()
    criteria = doc["criteria"]
    # A target and a schedule line per criterion, each on its criterion's own log-log axes.
    assert [t["name"] for t in fig["data"]] == [
        f"{who}: {c}" for c in criteria for who in ("target", "schedule")
    ]
    for k, criterion in enumerate(criteria):
        suffix = "" if k == 0 else str(k + 1)
        assert fig["layout"][f"xaxis{suffix}"]["type"] == "log"
        assert fig["layout"][f"yaxis{suffix}"]["type"] == "log"
        target, schedule = fig["data"][2 * k], fig["data"][2 * k + 1]
        assert target["yaxis"] == schedule["yaxis"] == f"y{suffix}"
        spectrum = doc["spectra"][criterion]
        # The plotted points are the document's, zero counts left out (no logarithm).
        kept = [
            (float(n), float(r))
            for n, r in zip(spectrum["target_exceedance"], spectrum["edges"], strict=True)
            if n > 0 and r > 0
        ]
        assert list(zip(target["x"], target["y"], strict=True)) == kept
        assert kept and all(n > 0 for n in schedule["x"])


def test_list_filters_and_audit_and_job_subject(
    client: StrictClient, engineer: Actor, admin: Actor, campaign: Succeeded
) -> None:
    made = create(client, engineer, campaign.id, name="track week")
    listed = client.get(
        SCHEDULES,
        params={"owner": engineer.id, "campaign_id": campaign.id},
        headers=engineer.headers,
    ).json()
    assert [s["id"] for s in listed["items"]] == [made["id"]] and listed["total"] == 1
    assert listed["items"][0]["name"] == "track week"
    entries = client.get(
        f"{API}/audit",
        params={"object_type": "schedule", "object_id": made["id"]},
        headers=admin.headers,
    ).json()["items"]
    assert [e["action"] for e in entries] == ["schedule.create"]
    assert entries[0]["detail"]["events"] == ["smooth", "rough"]
    assert entries[0]["detail"]["campaign_id"] == campaign.id
    job = client.get(f"{API}/jobs/{made['job_id']}", headers=admin.headers).json()
    assert job["kind"] == "schedule" and job["status"] == "queued"
    assert job["subject"] == {"collection": "schedules", "id": made["id"]}


# -- roads of accepted estimations --------------------------------------------------------------
def _accepted_estimation(
    app: FastAPI, settings: Settings, owner: Actor, heights: np.ndarray, step: float
) -> int:
    """Store an accepted estimation's row and profile as the estimation flow writes them."""
    with app.state.sessionmaker() as session:
        region_id = session.scalar(select(Region.id).where(Region.name == "A"))
        row = Estimation(
            owner_id=owner.id,
            vehicle_snapshot=roadload.DEFAULT_VEHICLE.to_dict(),
            payload="50%",
            accepted_at=datetime.now(UTC),
            accepted_by=owner.id,
            region_id=region_id,
            road_type="country",
        )
        session.add(row)
        session.flush()
        relpath = f"estimations/{row.id}.npz"
        (settings.data_dir / "estimations").mkdir(parents=True, exist_ok=True)
        np.savez(settings.data_dir / relpath, heights=heights, spatial_step_m=step)
        row.profile_path = relpath
        session.commit()
        return int(row.id)


def test_an_accepted_estimation_is_an_event_road(
    client: StrictClient,
    engineer: Actor,
    run_inline: Callable[[int], None],
    app: FastAPI,
    settings: Settings,
    campaign: Succeeded,
) -> None:
    # A road on a step of its own (0.1 m), so the event is driven on the estimation's step.
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(42)))
    profile = roadload.generate_profile(
        256e-6, 1.0, 600.0, rng, spatial_step_m=0.1, band_per_m=(0.01, 4.0), stationary=True
    )
    heights = np.asarray(profile.heights, dtype=np.float64)
    eid = _accepted_estimation(app, settings, engineer, heights, 0.1)
    events = [EVENTS[0], {"name": "measured", "road": f"estimation:{eid}", "speed_kmh": 50.0}]
    made = run(client, engineer, run_inline, campaign.id, events=events)
    doc = _results(client, engineer, made["id"])
    measured = doc["events"][1]
    assert measured["road"] == f"estimation:{eid}"
    assert measured["spatial_step_m"] == 0.1
    assert measured["lap_km"] == pytest.approx(heights.size * 0.1 / 1000.0, rel=1e-12)
    # The core given that road directly: the same schedule.
    result = roadload.CampaignResult.load(campaign.result_path)
    expected = roadload.plan_schedule(
        result,
        [roadload.parse_event("smooth=B:0.5:3@80"), roadload.parse_event("measured=x.csv@50")],
        roads={"measured": roadload.EventRoad(heights, 0.1, f"accepted estimation {eid}")},
    ).to_dict()
    assert doc["events"][1]["damage"] == expected["events"][1]["damage"]
    assert doc["events"][1]["repetitions"] == expected["events"][1]["repetitions"]
    assert doc["achieved"] == expected["achieved"]


def test_an_unaccepted_estimation_is_refused(
    client: StrictClient, engineer: Actor, app: FastAPI, settings: Settings, campaign: Succeeded
) -> None:
    eid = _accepted_estimation(app, settings, engineer, np.zeros(100), 0.1)
    with app.state.sessionmaker() as session:
        row = session.get(Estimation, eid)
        assert row is not None
        row.accepted_at = None
        session.commit()
    events = [{"name": "measured", "road": f"estimation:{eid}", "speed_kmh": 50.0}]
    response = client.post(
        SCHEDULES, json={"campaign_id": campaign.id, "events": events}, headers=engineer.headers
    )
    problem = assert_problem(response, 422, "not accepted")
    assert problem["errors"][0]["field"] == "events[0].road"
