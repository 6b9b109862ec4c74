"""Results stored by the schema-1 release, read, shown, compared and drilled down by this one.

The fixtures under ``tests/core/data/schema1`` were written by the last schema-1 release
(edd8a49). Stored as a succeeded campaign's result.json, byte for byte, one must answer every
result route as before; its roads must be rebuilt with the streams it was drawn from (the
drawn S0, θ and speed of the stored result, exactly); and it must compare with a schema-2
result of the same settings, without claiming common random numbers.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI

import roadload
from roadload_service.campaigns.storage import result_relpath
from roadload_service.jobs import service as jobs
from roadload_service.jobs.models import Job, JobKind, JobStatus
from roadload_service.settings import Settings
from tests.service.api.conftest import Actor, StrictClient
from tests.service.factories import make_campaign

V1 = "/api/v1"
FIXTURES = Path(__file__).resolve().parents[2] / "core" / "data" / "schema1"


def _store_file(app: FastAPI, settings: Settings, source: Path, doc: dict[str, Any]) -> int:
    """Store result file ``source`` as it is, as a succeeded campaign of its seed and settings."""
    with app.state.sessionmaker() as session:
        campaign = make_campaign(session, settings.data_dir)  # region A's reference data
        campaign.settings = doc["settings"]
        campaign.seed = int(doc["seed"])
        job = Job(
            kind=JobKind.CAMPAIGN.value, status=JobStatus.RUNNING.value, owner_id=campaign.owner_id
        )
        session.add(job)
        session.flush()
        campaign.job_id = job.id
        relpath = result_relpath(campaign.id)
        target = settings.data_dir / relpath
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source, target)
        assert jobs.mark_succeeded(session, job.id)
        campaign.result_path = relpath
        session.commit()
        return int(campaign.id)


@pytest.fixture
def schema1(app: FastAPI, settings: Settings) -> Callable[[int], tuple[int, dict[str, Any]]]:
    def store(seed: int) -> tuple[int, dict[str, Any]]:
        path = FIXTURES / f"region_A_seed{seed}.json"
        doc = json.loads(path.read_text(encoding="utf-8"))
        assert doc["schema_version"] == 1 and "random_streams" not in doc
        return _store_file(app, settings, path, doc), doc

    return store


def test_a_schema1_result_is_shown_as_stored(
    schema1: Callable[[int], tuple[int, dict[str, Any]]], client: StrictClient, engineer: Actor
) -> None:
    cid, doc = schema1(1)
    stored = client.get(f"{V1}/campaigns/{cid}/results", headers=engineer.headers)
    assert stored.status_code == 200 and json.loads(stored.content) == doc
    shown = client.get(f"{V1}/campaigns/{cid}/summary", headers=engineer.headers)
    assert shown.status_code == 200, shown.text
    body = shown.json()
    assert json.dumps(body["quantiles"], sort_keys=True) == json.dumps(
        doc["quantiles"], sort_keys=True
    )
    for plot in ("quantile", "contributions", "convergence"):
        fig = client.get(f"{V1}/campaigns/{cid}/plots/{plot}", headers=engineer.headers)
        assert fig.status_code == 200, (plot, fig.text)
    page = client.get(f"{V1}/campaigns/{cid}/customers?limit=5", headers=engineer.headers)
    assert page.status_code == 200, page.text
    first = page.json()["items"][0]
    criterion = doc["settings"]["criteria"][0]
    assert first["damage"][criterion] == doc["customers"][criterion][0]
    assert first["simulated_customer"] == doc["customer_simulation"][0]


def test_a_schema1_road_is_rebuilt_from_the_streams_it_was_drawn_from(
    schema1: Callable[[int], tuple[int, dict[str, Any]]], client: StrictClient, engineer: Actor
) -> None:
    cid, doc = schema1(2)
    draws = doc["draws"]
    for s, j in ((0, 0), (7, 4), (19, 14)):
        url = f"{V1}/campaigns/{cid}/simulations/{s}/situations/{j}/road.csv"
        road = client.get(url, headers=engineer.headers)
        assert road.status_code == 200, road.text
        # The release's own draws behind the stored damage, to the last bit: the very road.
        assert float(road.headers["x-roadload-s0-m3"]) == draws["S0"][s][j]
        assert float(road.headers["x-roadload-theta"]) == draws["theta"][s][j]
        assert float(road.headers["x-roadload-speed-kmh"]) == draws["speed_kmh"][s][j]
    # The new streams would give another road: the test above can tell the two apart.
    config = roadload.CampaignSettings.from_dict(doc["settings"])
    s0_new = roadload.regenerate_road(roadload.reference_region("A"), config, 2, 7, 4)[0]
    assert s0_new != draws["S0"][7][4]


def test_a_schema1_result_compares_with_a_schema2_one(
    schema1: Callable[[int], tuple[int, dict[str, Any]]],
    app: FastAPI,
    settings: Settings,
    client: StrictClient,
    engineer: Actor,
    tmp_path: Path,
) -> None:
    old_id, doc = schema1(3)
    config = roadload.CampaignSettings.from_dict(doc["settings"])
    new = roadload.run_campaign(
        roadload.reference_region("A"), roadload.DEFAULT_VEHICLE, config, int(doc["seed"])
    )
    path = tmp_path / "result.json"
    new.save(path)
    new_doc = json.loads(path.read_text(encoding="utf-8"))
    assert new_doc["schema_version"] == 2 and new_doc["random_streams"] == 2
    new_id = _store_file(app, settings, path, new_doc)
    criterion = config.criteria[0]
    body = {
        "campaign_ids": [old_id, new_id],
        "reference_campaign_id": old_id,
        "criterion": criterion,
    }
    created = client.post(f"{V1}/comparisons", json=body, headers=engineer.headers)
    assert created.status_code == 201, created.text
    tables = {row["name"]: row for row in created.json()["result"]["tables"]}
    assert len(tables) == 2
    # Same seed and sizes, but other streams: no common random numbers to claim.
    assert not any(row["paired"] for name, row in tables.items() if name == str(new_id))
