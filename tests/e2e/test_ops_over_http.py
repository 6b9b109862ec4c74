"""Operations against real processes, on the embedded and the production setup.

One stack per setup (``roadload api`` and a prefork ``roadload worker`` of two processes,
`tests.e2e.conftest.launch`) writes every kind of job file through the HTTP API: a survey
(``surveys/``), an upload (``measurements/``), an estimation's profile (``estimations/``), a
campaign's chunks and result (``campaigns/<id>/``), a study's variants and study.json
(``studies/<id>/``). Then:

* **metrics**: the API's ``/metrics`` (scrape token) and the worker's own listener report the
  attempts the pool processes counted (multiprocess mode), the job durations and empty queues;
* **backup and restore**: ``roadload backup`` while the stack runs, ``roadload restore`` into a
  fresh database and data directory, ``roadload api`` on the restored target: every row that
  names a file finds it with the same bytes, and the API reads each kind back unchanged.
"""

from __future__ import annotations

import json
import subprocess
import time
import uuid
from pathlib import Path
from typing import Any

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families
from sqlalchemy import create_engine, text

from roadload import reference_document
from roadload_service.backup import file_columns
from roadload_service.datasets.formats import SURVEY_COLUMNS
from tests.e2e.conftest import (
    ADMIN_PASSWORD,
    SETUPS,
    FreshPostgres,
    Launch,
    Stack,
    api_process,
    free_port,
    launch,
    roadload_exe,
    wait_api,
)
from tests.service.estimations.synthetic import CHANNEL_MAP, recording

API = "/api/v1"
TOKEN = "e2e-scrape-token-" + "s" * 32
SMALL_CAMPAIGN = {"simulations_per_situation": 2, "profile_length_km": 0.2, "virtual_customers": 20}
TIMEOUT_S = 120.0


def _ok(response: httpx.Response, status: int, stack: Stack) -> Any:
    assert response.status_code == status, (
        f"{response.request.method} {response.request.url}: {response.status_code} "
        f"{response.text}\n{stack.logs()}"
    )
    return response.json() if "json" in response.headers.get("content-type", "") else response


def _login(http: httpx.Client) -> None:
    got = http.post(f"{API}/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD})
    assert got.status_code == 200, got.text
    http.headers["Authorization"] = f"Bearer {got.json()['access_token']}"


def _wait(stack: Stack, http: httpx.Client, path: str) -> dict[str, Any]:
    deadline = time.monotonic() + TIMEOUT_S
    while True:
        got: dict[str, Any] = _ok(http.get(API + path), 200, stack)
        if got["status"] in ("succeeded", "failed", "cancelled"):
            assert got["status"] == "succeeded", f"{got}\n{stack.logs()}"
            return got
        assert time.monotonic() < deadline, f"{path} not done: {got}\n{stack.logs()}"
        time.sleep(0.2)


def _samples(body: str) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    return {
        (s.name, tuple(sorted(s.labels.items()))): s.value
        for family in text_string_to_metric_families(body)
        for s in family.samples
    }


def _value(
    samples: dict[tuple[str, tuple[tuple[str, str], ...]], float], name: str, **labels: str
) -> float:
    return samples.get((name, tuple(sorted(labels.items()))), 0.0)


def _cli(argv: list[str], env: dict[str, str]) -> str:
    done = subprocess.run(
        [*roadload_exe(), *argv], env=env, capture_output=True, text=True, timeout=300, check=False
    )
    assert done.returncode == 0, done.stdout + done.stderr
    return done.stdout


def _named_files(database_url: str) -> dict[str, str]:
    """Every data file the rows of ``database_url`` name: relative path → the table naming it."""
    engine = create_engine(database_url)
    named: dict[str, str] = {}
    with engine.connect() as conn:
        for table, column in file_columns():
            for (value,) in conn.execute(text(f'SELECT "{column}" FROM "{table}"')):
                if value:
                    named[str(value)] = table
    engine.dispose()
    return named


def _write_every_kind(stack: Stack, http: httpx.Client) -> dict[str, Any]:
    """Create one of each kind of job file over HTTP; return what to read back."""
    dataset = reference_document()["regions"]["A"]
    dataset.pop("virtual_customers", None)
    region = _ok(
        http.post(
            f"{API}/regions",
            json={"name": f"O{uuid.uuid4().hex[:6]}", "dataset": dataset, "reason": "ops e2e"},
        ),
        201,
        stack,
    )
    rows = [[100 / 15] * 15, [10.0] * 10 + [0.0] * 5]
    survey_csv = ",".join(SURVEY_COLUMNS) + "\n" + "\n".join(",".join(map(repr, r)) for r in rows)
    version = _ok(
        http.post(
            f"{API}/regions/{region['id']}/survey",
            params={"reason": "survey"},
            content=survey_csv,
            headers={"Content-Type": "text/csv"},
        ),
        201,
        stack,
    )
    rec = recording(31, speed_kmh=50.0)
    meta = {"region": region["name"], "road_type": "city", "channel_map": CHANNEL_MAP}
    measurement = _ok(
        http.post(
            f"{API}/measurements",
            files={"file": ("drive.csv", rec.content, "text/csv")},
            data={"metadata": json.dumps(meta)},
        ),
        201,
        stack,
    )
    estimation = _ok(
        http.post(
            f"{API}/estimations", json={"measurement_id": measurement["id"], "payload": "0%"}
        ),
        202,
        stack,
    )
    campaign = _ok(
        http.post(f"{API}/campaigns", json={"region": "A", "seed": 3, **SMALL_CAMPAIGN}), 202, stack
    )
    study = _ok(
        http.post(
            f"{API}/studies",
            json={
                "region": "A",
                "seed": 3,
                **SMALL_CAMPAIGN,
                "factors": [{"name": "tyre_stiffness_factor", "levels": [1.25]}],
            },
        ),
        202,
        stack,
    )
    done_campaign = _wait(stack, http, f"/campaigns/{campaign['id']}")
    _wait(stack, http, f"/estimations/{estimation['id']}")
    _wait(stack, http, f"/studies/{study['id']}")
    return {
        "study": f"{API}/studies/{study['id']}/results",
        "variant": f"{API}/studies/{study['id']}/variants/1/results",
        "survey": f"{API}/regions/{region['id']}/versions/{version['number']}/survey",
        "profile": f"{API}/estimations/{estimation['id']}/profile",
        "result": f"{API}/campaigns/{campaign['id']}/results",
        "measurement": f"{API}/measurements/{measurement['id']}",
        "chunks": done_campaign["chunks_total"],
    }


def _check_metrics(stack: Stack, http: httpx.Client, worker_port: int, chunks: int) -> None:
    assert httpx.get(stack.base_url + "/metrics").status_code == 401  # not public
    scraped = httpx.get(stack.base_url + "/metrics", headers={"Authorization": f"Bearer {TOKEN}"})
    assert scraped.status_code == 200, scraped.text
    api = _samples(scraped.text)
    # Counted in the pool processes, summed through the shared directory.
    assert _value(api, "roadload_attempts_total", kind="campaign", unit="chunk") == chunks
    assert _value(api, "roadload_attempts_total", kind="campaign", unit="aggregate") == 1
    assert _value(api, "roadload_attempts_total", kind="estimation", unit="run") == 1
    ok_chunk = {"kind": "campaign", "unit": "chunk", "outcome": "succeeded"}
    assert _value(api, "roadload_unit_duration_seconds_count", **ok_chunk) == chunks
    assert _value(api, "roadload_unit_duration_seconds_sum", **ok_chunk) > 0
    for kind in ("campaign", "estimation"):
        finished = {"kind": kind, "status": "succeeded"}
        assert _value(api, "roadload_job_duration_seconds_count", **finished) == 1
    # Everything done: nothing queued or running; a healthy run needs no resend.
    for name in ("roadload_queued_units", "roadload_running_units"):
        assert _value(api, name, kind="campaign", unit="chunk") == 0
    assert not [k for k, v in api.items() if k[0] == "roadload_reaper_resends_total" and v]
    # The worker's own listener serves the same counters.
    worker = _samples(httpx.get(f"http://127.0.0.1:{worker_port}/metrics", timeout=5).text)
    assert _value(worker, "roadload_attempts_total", kind="campaign", unit="chunk") == chunks
    assert _value(worker, "roadload_unit_duration_seconds_count", **ok_chunk) == chunks


@pytest.mark.slow
@pytest.mark.parametrize("setup", SETUPS)
def test_metrics_and_an_online_backup_restored_elsewhere(setup: str, tmp_path: Path) -> None:
    launched = Launch()
    (tmp_path / "source").mkdir()  # launch() writes its logs there
    worker_port = free_port()
    shared = {"ROADLOAD_METRICS_DIR": str(tmp_path / "metrics"), "ROADLOAD_METRICS_TOKEN": TOKEN}
    try:
        stack = launch(
            setup,
            tmp_path / "source",
            launched,
            api_env=shared,
            worker_env={**shared, "ROADLOAD_WORKER_METRICS_PORT": str(worker_port)},
        )
        with stack.client() as http:
            _login(http)
            reads = _write_every_kind(stack, http)
            _check_metrics(stack, http, worker_port, reads["chunks"])
            before = {k: http.get(url).content for k, url in reads.items() if isinstance(url, str)}

        # Online: the stack keeps running while the backup reads it.
        archive = tmp_path / "backup.tar.gz"
        _cli(["backup", "--out", str(archive)], stack.env)
        source_dir = Path(stack.env["ROADLOAD_DATA_DIR"])
        named = _named_files(stack.env["ROADLOAD_DATABASE_URL"])
        kinds = {rel.split("/")[0] for rel in named}
        assert kinds == {"surveys", "measurements", "estimations", "campaigns", "studies"}, named
        assert any(rel.endswith("result.json") for rel in named)
        assert sum("/chunks/" in rel for rel in named) == reads["chunks"]

        target_dir = tmp_path / "target" / "data"
        target = {**stack.env, "ROADLOAD_DATA_DIR": str(target_dir)}
        if setup == "embedded":
            target["ROADLOAD_DATABASE_URL"] = f"sqlite:///{target_dir / 'roadload.db'}"
            target["ROADLOAD_BROKER_URL"] = f"sqla+sqlite:///{tmp_path / 'target' / 'broker.db'}"
        else:
            database = FreshPostgres()
            launched.cleanups.append(database.drop)
            target["ROADLOAD_DATABASE_URL"] = database.url
        _cli(["restore", str(archive)], target)

        # Every file a restored row names is there, byte for byte.
        restored = _named_files(target["ROADLOAD_DATABASE_URL"])
        assert restored == named
        for rel in restored:
            assert (target_dir / rel).read_bytes() == (source_dir / rel).read_bytes(), rel
        assert (target_dir / "secret_key").read_bytes() == (source_dir / "secret_key").read_bytes()
        assert not (target_dir / "metrics").exists()

        # And the API on the restored target reads every kind back unchanged.
        port = free_port()
        api = api_process(target, port, tmp_path / "restored-api.log")
        launched.started.append(api)
        base = f"http://127.0.0.1:{port}"
        wait_api(api, base)
        with httpx.Client(base_url=base, timeout=30.0) as http:
            _login(http)
            for key, url in reads.items():
                if isinstance(url, str):
                    got = http.get(url)
                    assert got.status_code == 200, f"{key}: {got.text}"
                    assert got.content == before[key], key
    finally:
        launched.close()
