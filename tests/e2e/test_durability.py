"""Kills at the points where a crash could lose or duplicate work, on both setups.

One service per setup, with fault injection (`roadload_service.faults`) armed once per point:

1. mid-upload: the test kills the API (SIGKILL of its process group) while a measurement is
   streaming in, its temporary file half written;
2. ``campaign.after_commit``: the API dies right after committing a new campaign, before
   sending any chunk (the client gets no answer);
3. ``campaign.before_aggregate_send``: the worker's pool process dies after storing the last
   chunk and claiming the aggregation, before sending it;
4. ``campaign.mid_aggregate``: the pool process running the aggregation dies;
5. ``estimation.mid_run``: the pool process running a road estimation dies.

Kills mid-chunk (pool process and worker main process) are in ``tests/worker/test_faults.py``.
After each API death the test starts the API again; the worker's pool replaces its processes
and its reaper (stale threshold 3 s here) resends what was lost. Then: the upload left no row
and, once swept, no file; exactly one campaign exists, it succeeded, every chunk is stored once
and its numbers equal an uninterrupted in-process run of the same seed; exactly one estimation
exists, it succeeded on its second attempt, and its S0 and θ equal the in-process filter's.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import create_engine, func, select

import roadload
from roadload_service.campaigns.models import CampaignChunk
from roadload_service.faults import CRASH_AT_ENV, CRASH_MARKERS_ENV
from tests.e2e.conftest import (
    ADMIN_PASSWORD,
    SETUPS,
    Launch,
    Stack,
    api_process,
    launch,
    roadload_exe,
    wait_api,
    wait_for,
)
from tests.hardening.figures import record
from tests.service.estimations.synthetic import CHANNEL_MAP, recording

API = "/api/v1"
SEED = 11
SETTINGS: dict[str, Any] = {
    "simulations_per_situation": 6,
    "profile_length_km": 1.0,
    "virtual_customers": 300,
    "bootstrap_replicates": 50,
}
WORKER_POINTS = ("campaign.before_aggregate_send", "campaign.mid_aggregate", "estimation.mid_run")
TIMEOUT_S = 120.0


def _restart_api(launched: Launch, stack: Stack) -> None:
    """Start the API again on the same port and database (after it died or was killed)."""
    assert not stack.api.running()
    port = int(stack.base_url.rsplit(":", 1)[1])
    log = stack.api.log
    api = api_process(stack.env, port, log)
    launched.started.append(api)
    stack.api = api
    wait_api(api, stack.base_url)


def _login(http: httpx.Client) -> None:
    token = http.post(
        f"{API}/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD}
    ).json()["access_token"]
    http.headers["Authorization"] = f"Bearer {token}"


def _kill_mid_upload(stack: Stack, data_dir: Path) -> None:
    """Stream an upload, kill the API once its temporary file exists, and let the client fail."""
    boundary = "durability-boundary"
    head = (
        f"--{boundary}\r\n"
        'Content-Disposition: form-data; name="metadata"\r\n\r\n'
        '{"region": "A", "road_type": "city"}\r\n'
        f"--{boundary}\r\n"
        'Content-Disposition: form-data; name="file"; filename="drive.csv"\r\n'
        "Content-Type: text/csv\r\n\r\n"
        "time_s,speed_kmh\r\n"
    ).encode()
    sent = threading.Event()
    release = threading.Event()
    outcome: list[BaseException | int] = []

    def body() -> Iterator[bytes]:
        yield head
        yield b"0.0,50.0\r\n" * 20_000  # ~200 kB of rows: written to the temporary file
        sent.set()
        release.wait(30)  # the rest never comes: the server is gone by then
        yield b"1.0,50.0\r\n"

    def upload() -> None:
        try:
            with httpx.Client(base_url=stack.base_url, timeout=30) as http:
                _login(http)
                response = http.post(
                    f"{API}/measurements",
                    content=body(),
                    headers={"Content-Type": f"multipart/form-data; boundary={boundary}"},
                )
                outcome.append(response.status_code)
        except httpx.HTTPError as exc:
            outcome.append(exc)

    thread = threading.Thread(target=upload)
    thread.start()
    assert sent.wait(30), "the upload did not start"
    temporary = wait_for(
        "the upload's temporary file",
        lambda: list((data_dir / "measurements").glob(".upload-*.tmp")),
        20,
        0.02,
    )
    assert temporary[0].stat().st_size > 0
    os.killpg(stack.api.process.pid, signal.SIGKILL)
    stack.api.process.wait(10)
    release.set()
    thread.join(30)
    assert outcome and isinstance(outcome[0], httpx.HTTPError), outcome


def _campaign_rows(database_url: str, campaign_id: int) -> tuple[int, int]:
    """Return (chunk rows, distinct chunk indices) of a campaign, read from the database."""
    engine = create_engine(database_url)
    try:
        with engine.connect() as conn:
            rows = conn.execute(
                select(func.count(), func.count(func.distinct(CampaignChunk.chunk_index))).where(
                    CampaignChunk.campaign_id == campaign_id
                )
            ).one()
        return int(rows[0]), int(rows[1])
    finally:
        engine.dispose()


def _until_final(
    http: httpx.Client, path: str, stack: Stack, *, worker_alive: bool = False
) -> dict[str, Any]:
    """Poll a job's ``path`` until its status is final; return the last body.

    ``worker_alive``: also fail at once if the worker process died meanwhile.
    """
    deadline = time.monotonic() + TIMEOUT_S
    while True:
        got: dict[str, Any] = http.get(path).json()
        if got["status"] in ("succeeded", "failed", "cancelled"):
            return got
        assert time.monotonic() < deadline, f"{got}\n{stack.logs()}"
        if worker_alive:
            assert stack.worker.running(), stack.logs()
        time.sleep(0.2)


def _estimate_through_a_kill(stack: Stack, markers: Path) -> None:
    drive = recording(5, speed_kmh=50.0)
    with httpx.Client(base_url=stack.base_url, timeout=30) as http:
        _login(http)
        meta = {"region": "A", "road_type": "city", "channel_map": CHANNEL_MAP}
        files = {"file": ("drive.csv", drive.content, "text/csv")}
        up = http.post(f"{API}/measurements", files=files, data={"metadata": json.dumps(meta)})
        assert up.status_code == 201, up.text
        made = http.post(f"{API}/estimations", json={"measurement_id": up.json()["id"]})
        assert made.status_code == 202, made.text
        got = _until_final(http, f"{API}/estimations/{made.json()['id']}", stack)
        assert got["status"] == "succeeded", f"{got}\n{stack.logs()}"
        assert (markers / "estimation.mid_run").exists(), stack.logs()
        assert got["attempts"] == 2, got  # the killed one and the one that finished
        assert http.get(f"{API}/estimations").json()["total"] == 1
    reference = roadload.estimate_road(
        roadload.read_measurement(drive.content, "csv"),
        roadload.ChannelMap.parse(CHANNEL_MAP),
        roadload.DEFAULT_VEHICLE,
        payload="0%",
    )
    assert got["s0_m3"] == reference.s0_m3 and got["theta"] == reference.theta


def _reference() -> dict[str, Any]:
    return roadload.run_campaign(
        roadload.reference_region("A"),
        roadload.DEFAULT_VEHICLE,
        roadload.CampaignSettings(**SETTINGS),
        SEED,
    ).to_dict()


@pytest.mark.parametrize("setup", SETUPS)
def test_kills_at_each_point_lose_and_duplicate_nothing(setup: str, tmp_path: Path) -> None:
    markers = tmp_path / "markers"
    markers.mkdir()
    armed = {CRASH_MARKERS_ENV: str(markers)}
    worker_env = {
        **armed,
        CRASH_AT_ENV: ",".join(WORKER_POINTS),
        "ROADLOAD_REAPER_INTERVAL_S": "0.5",
        "ROADLOAD_REAPER_STALE_S": "3",
    }
    api_env = {**armed, CRASH_AT_ENV: "campaign.after_commit"}
    launched = Launch()
    t0 = time.monotonic()
    try:
        stack = launch(setup, tmp_path, launched, api_env=api_env, worker_env=worker_env)
        data_dir = Path(stack.env["ROADLOAD_DATA_DIR"])
        # A restarted API keeps the crash variables: the markers stop a second crash.
        stack.env = {**stack.env, **api_env}

        # 1. Killed mid-upload: no measurement, and the sweeper removes the partial file.
        _kill_mid_upload(stack, data_dir)
        _restart_api(launched, stack)
        with httpx.Client(base_url=stack.base_url, timeout=30) as http:
            _login(http)
            assert http.get(f"{API}/measurements").json()["total"] == 0

            # 2. The API dies after committing the campaign: the client hears nothing.
            body = {"region": "A", "seed": SEED, "chunk_size": 2, **SETTINGS}
            with pytest.raises(httpx.HTTPError):
                http.post(f"{API}/campaigns", json=body)
            stack.api.process.wait(10)
            assert (markers / "campaign.after_commit").exists()
        _restart_api(launched, stack)
        with httpx.Client(base_url=stack.base_url, timeout=30) as http:
            _login(http)
            listing = http.get(f"{API}/campaigns").json()
            assert listing["total"] == 1, listing  # committed once, not lost
            campaign_id = listing["items"][0]["id"]

            # 3 and 4 happen in the worker on the way; the reaper sends what they lost.
            got = _until_final(http, f"{API}/campaigns/{campaign_id}", stack, worker_alive=True)
            assert got["status"] == "succeeded", f"{got}\n{stack.logs()}"
            for point in WORKER_POINTS[:2]:  # the campaign's; the estimation's comes later
                assert (markers / point).exists(), f"{point} never fired\n{stack.logs()}"
            doc = http.get(f"{API}/campaigns/{campaign_id}/results").json()

        rows, distinct = _campaign_rows(stack.env["ROADLOAD_DATABASE_URL"], campaign_id)
        assert rows == distinct == got["chunks_total"] == 3, (rows, distinct, got)
        ref = json.loads(json.dumps(_reference()))  # as the API sends it
        for key in ("simulations", "customers", "quantiles"):
            assert doc[key] == ref[key], key

        swept = subprocess.run(
            [*roadload_exe(), "db", "sweep", "--min-age-s", "0"],
            env=stack.env,
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        assert swept.returncode == 0, swept.stdout + swept.stderr
        assert "1 temporary" in swept.stdout, swept.stdout
        assert not any((data_dir / "measurements").iterdir())

        # 5. The pool process dies mid-estimation; the estimation is run again, once.
        _estimate_through_a_kill(stack, markers)
    finally:
        launched.close()
    # Recorded once every check above held: five kills, each survived.
    record("faults injected", 5, context=f"{setup}: kills at 5 points")
    record("faults survived", 5, context=f"{setup}: kills at 5 points")
    print(
        f"\n[{setup}] 5 kills, 1 campaign and 1 estimation stored once, equal to the reference, "
        f"{time.monotonic() - t0:.1f} s"
    )
