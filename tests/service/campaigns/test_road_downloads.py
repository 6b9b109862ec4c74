"""Road downloads streamed in bounded memory, their refusals, and the bootstrap's numbers.

The drill-down's road files are made a chunk at a time as the client reads them; these tests
hold their bytes to the files the service wrote whole before (the same text, byte for byte),
bound the memory a long profile's text takes, and check the refusals: 409 for a campaign
that has not succeeded, 422 for profiles above ``max_profile_samples``. The bootstrap is
drawn in blocks now: a campaign's stored interval equals the one of the whole plan.
"""

from __future__ import annotations

import io
import shutil
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from sqlalchemy import update

import roadload
from roadload_service.app import create_app
from roadload_service.campaigns import results as campaign_results
from roadload_service.campaigns import service
from roadload_service.jobs.models import Job, JobStatus
from roadload_service.settings import Settings
from tests.service.api.conftest import Actor, StrictClient, assert_problem
from tests.service.campaigns.conftest import SMALL
from tests.service.campaigns.test_campaigns import API, results, run_campaign


def _profile_csv_as_written_whole(heights: np.ndarray, step: float) -> bytes:
    # What `write_profile_csv` wrote before the text was chunked: one join of every row.
    distance = np.arange(heights.size) * step
    lines = ["distance_m,height_m"]
    lines.extend(f"{x!r},{z!r}" for x, z in zip(distance.tolist(), heights.tolist(), strict=True))
    return ("\n".join(lines) + "\n").encode()


def test_road_files_are_the_same_bytes_streamed(
    client: StrictClient, engineer: Actor, run_inline: Callable[[int], None]
) -> None:
    campaign = run_campaign(client, engineer, run_inline)
    cid, seed = campaign["id"], campaign["seed"]
    config = roadload.CampaignSettings.from_dict(campaign["settings"])
    s, j = 2, 7
    s0, theta, speed, profile = roadload.regenerate_road(
        roadload.reference_region("A"), config, seed, s, j
    )
    url = f"{API}/campaigns/{cid}/simulations/{s}/situations/{j}"
    csv = client.get(f"{url}/road.csv", headers=engineer.headers)
    assert csv.status_code == 200
    assert csv.headers["content-type"] == "text/csv; charset=utf-8"
    assert csv.headers["content-disposition"] == (
        f'attachment; filename="campaign{cid}_s{s}_j{j}_{roadload.SITUATIONS[j].road_type}.csv"'
    )
    assert float(csv.headers["x-roadload-s0-m3"]) == s0
    assert csv.content == _profile_csv_as_written_whole(profile.heights, profile.spatial_step_m)
    crg = client.get(f"{url}/road.crg", headers=engineer.headers)
    assert crg.status_code == 200 and crg.headers["content-type"] == "text/plain; charset=utf-8"
    # write_opencrg's bytes are held to a golden file by tests/core/test_profile_io.py.
    sit = roadload.SITUATIONS[j]
    comment = (
        f"roadload campaign {cid}, simulated customer {s}, situation {j} "
        f"({sit.road_type}, payload {sit.payload}): S0 {s0:.6g} m3, theta {theta:.6g}, "
        f"speed {speed:.6g} km/h, seed {seed}"
    )
    whole = io.StringIO()
    roadload.write_opencrg(whole, profile.heights, profile.spatial_step_m, comment=comment)
    assert crg.content == whole.getvalue().encode()


def _stored(app: FastAPI, settings: Settings, owner_id: int, overrides: dict[str, Any]) -> int:
    with app.state.sessionmaker() as session:
        campaign = service.create_campaign(
            session,
            settings,
            owner_id=owner_id,
            region="A",
            settings_overrides=overrides,
            seed=3,
            enqueue=False,
        )
        return campaign.id


def _set_status(app: FastAPI, campaign_id: int, status: JobStatus) -> None:
    with app.state.sessionmaker() as session:
        job_id = campaign_results.get_campaign(session, campaign_id).job_id
        session.execute(update(Job).where(Job.id == job_id).values(status=status.value))
        session.commit()


def test_roads_of_a_campaign_that_did_not_succeed_are_409(
    client: StrictClient, app: FastAPI, settings: Settings, engineer: Actor, viewer: Actor
) -> None:
    # The drill-down lists a result's profiles (GET .../simulations needs the result); a
    # queued, running, failed or cancelled campaign has none to list, and may never have
    # driven the road asked for.
    cid = _stored(app, settings, engineer.id, SMALL)
    url = f"{API}/campaigns/{cid}/simulations/0/situations/0"
    for status in (JobStatus.QUEUED, JobStatus.RUNNING, JobStatus.CANCELLED, JobStatus.FAILED):
        _set_status(app, cid, status)
        for fmt in ("csv", "crg"):
            response = client.get(f"{url}/road.{fmt}", headers=viewer.headers)
            assert_problem(response, 409, f"is {status.value}; its roads can be downloaded once")


def test_roads_longer_than_the_profile_limit_are_422_before_any_work(
    app: FastAPI, settings: Settings, engineer: Actor, viewer: Actor
) -> None:
    # A campaign accepted under a higher limit (or before there was one): its roads are not
    # regenerated once the limit is lowered, whatever its state.
    cid = _stored(app, settings, engineer.id, SMALL)
    samples = round(SMALL["profile_length_km"] * 1000 / 0.05)
    lowered = settings.model_copy(update={"max_profile_samples": samples - 1})
    with StrictClient(create_app(lowered, engine=app.state.engine)) as limited:
        url = f"{API}/campaigns/{cid}/simulations/0/situations/0/road.csv"
        problem = assert_problem(limited.get(url, headers=viewer.headers), 422, "too long")
        assert problem["samples"] == samples and problem["limit"] == samples - 1
        assert problem["setting"] == "ROADLOAD_MAX_PROFILE_SAMPLES"


@pytest.mark.slow  # seconds of one test: the full suite runs it, the quick loop not
def test_a_long_profile_is_streamed_holding_one_chunk_of_text(
    app: FastAPI, settings: Settings, engineer: Actor
) -> None:
    # 300 000 samples (15 km): 10 MB of CSV text, which the whole-file writer held (with its
    # list of row strings, several times that) before a byte was sent; a chunk is 16 384 rows.
    overrides = {**SMALL, "profile_length_km": 15.0}
    cid = _stored(app, settings, engineer.id, overrides)
    _set_status(app, cid, JobStatus.SUCCEEDED)
    with app.state.sessionmaker() as session:
        campaign = campaign_results.get_campaign(session, cid)
        # A road download reads of the result only which random streams drew it: any stored
        # result will do (a schema-1 one here: the old streams, a road as long as the new).
        campaign.result_path = "campaigns/some-result.json"
        fixture = Path(__file__).parents[2] / "core" / "data" / "schema1" / "region_A_seed1.json"
        shutil.copyfile(fixture, settings.data_dir / campaign.result_path)
        session.commit()
        road = campaign_results.road_file(session, settings, campaign, 1, 3, "csv")
    tracemalloc.start()
    try:
        total = 0
        for chunk in road.chunks:
            total += len(chunk.encode())
            del chunk
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert total > 9_000_000
    assert peak < 5_000_000, f"peak {peak / 1e6:.1f} MB while streaming {total / 1e6:.0f} MB"


def test_stored_intervals_are_those_of_the_whole_plan(
    client: StrictClient, engineer: Actor, run_inline: Callable[[int], None]
) -> None:
    # The worker and the comparisons draw the bootstrap plan block by block now
    # (roadload.StreamedBootstrapPlan). On the same arrays the replicates are the whole plan's
    # bit for bit; the stored interval is theirs up to the last bits that the matrix product
    # of arrays read back from JSON (other memory layout, other BLAS path) may differ in.
    campaign = run_campaign(client, engineer, run_inline)
    doc = results(client, engineer, campaign["id"])
    result = roadload.CampaignResult.from_dict(doc)
    n, m = result.settings.simulations_per_situation, result.population.usage.shape[0]
    b = result.settings.bootstrap_replicates
    whole = roadload.bootstrap_plan(result.seed, n, m, b)
    streamed = roadload.streamed_bootstrap_plan(result.seed, n, m, b)
    q = result.settings.design_quantile
    alpha = 1.0 - result.settings.confidence_level  # as roadload.percentile_interval takes it
    for criterion, damage in result.simulations.damage.items():
        args = (damage, result.customer_simulation, result.population.usage, result.scale, q)
        reps = roadload.bootstrap_quantile(*args, whole)
        assert roadload.bootstrap_quantile(*args, streamed).tobytes() == reps.tobytes()
        low, high = np.quantile(reps, [alpha / 2, 1 - alpha / 2])
        stored = doc["design_quantile_interval"][criterion]
        assert stored["low"] == pytest.approx(low, rel=1e-12), criterion
        assert stored["high"] == pytest.approx(high, rel=1e-12), criterion
