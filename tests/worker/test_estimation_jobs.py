"""Road estimations through real Celery workers, on the embedded and the production setup.

The task ``roadload.estimation.run`` on a ``celery worker`` subprocess: it succeeds with the
numbers the library computes in-process; a job committed but never sent, and one whose message
a broker lost, are sent again by the estimations' reaper and then succeed, with one attempt
counted; the campaigns' reaper leaves them alone.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from functools import cache
from typing import Any

import pytest

from roadload import DEFAULT_VEHICLE, estimate_road, read_measurement
from roadload_service.campaigns import scheduled as campaign_kind
from roadload_service.estimations import scheduled as estimation_kind
from roadload_service.estimations import service
from roadload_service.estimations.models import Estimation
from roadload_service.measurements import parsing
from roadload_service.measurements.models import Measurement
from tests.service.estimations.synthetic import CHANNEL_MAP, Recording, recording
from tests.worker.conftest import Setup, Worker

TERMINAL = ("succeeded", "failed", "cancelled")


@cache
def _recording() -> Recording:
    return recording(31, speed_kmh=50.0)


@cache
def _in_process(calibrate: bool = False) -> dict[str, Any]:
    """What the library computes for the recording: the worker must give the same."""
    measurement = read_measurement(_recording().content)
    return estimate_road(measurement, CHANNEL_MAP, DEFAULT_VEHICLE, calibrate=calibrate).to_dict()


def _measurement(setup: Setup) -> int:
    """Store the recording as an upload would (file, then row with its parsed summary)."""
    relative = f"measurements/{uuid.uuid4().hex}.csv"
    path = setup.settings.data_dir / relative
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(_recording().content)
    options = {"delimiter": ",", "decimal": ".", "sample_rate_hz": None, "time_channel": None}
    summary = parsing.read_file(path, "csv", options).summary()
    with setup.sessions() as session:
        row = Measurement(
            owner_id=setup.owner_id,
            original_filename="drive.csv",
            stored_path=relative,
            sha256="0" * 64,
            size_bytes=path.stat().st_size,
            format="csv",
            summary=summary,
            read_options=options,
            channel_map=CHANNEL_MAP,
        )
        session.add(row)
        session.commit()
        return row.id


def _create(setup: Setup, settings: Any = None, **kw: Any) -> int:
    with setup.sessions() as session:
        row = service.create_estimation(
            session,
            settings or setup.settings,
            owner_id=setup.owner_id,
            measurement_id=_measurement(setup),
            **kw,
        )
        return row.id


def _wait(setup: Setup, estimation_id: int, worker: Worker, timeout_s: float = 60.0) -> Any:
    t0 = time.monotonic()
    while True:
        with setup.sessions() as session:
            got = service.status_of(session, estimation_id)
        if got["status"] in TERMINAL:
            return got
        assert time.monotonic() - t0 < timeout_s, f"{got}\n{worker.text()[-3000:]}"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def worker(setup: Setup, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Worker]:
    """A concurrency-2 worker on the setup's main broker, for the whole module."""
    w = Worker(setup.settings, 2, tmp_path_factory.mktemp("w") / "estimation.log", {})
    try:
        w.wait_ready()
        yield w
    finally:
        w.stop()


def test_estimation_on_the_worker_equals_the_in_process_one(setup: Setup, worker: Worker) -> None:
    estimation_id = _create(setup)
    got = _wait(setup, estimation_id, worker)
    assert got["status"] == "succeeded", got
    assert got["attempts"] == 1 and got["progress"] == 1.0
    assert got["result"] == _in_process()
    with setup.sessions() as session:
        row = session.get(Estimation, estimation_id)
        assert row is not None and row.profile_path is not None
    heights, step = service.load_profile(setup.settings, row)
    assert step == 0.05 and heights.size * step == pytest.approx(got["length_m"], abs=0.1)


def test_a_calibrating_estimation_on_the_worker_equals_the_in_process_one(
    setup: Setup, worker: Worker
) -> None:
    # 72 s of recording: enough to calibrate ks/ms and cs/ms (issue 16).
    estimation_id = _create(setup, calibrate=True)
    got = _wait(setup, estimation_id, worker)
    assert got["status"] == "succeeded", got
    assert got["calibrate"] is True and got["result"] == _in_process(True)
    assert got["calibration"] is not None and got["result"]["calibrated"] is True


def test_reaper_sends_an_estimation_committed_but_never_sent(setup: Setup, worker: Worker) -> None:
    estimation_id = _create(setup, enqueue=False)  # the crash between commit and send
    time.sleep(0.5)
    with setup.sessions() as session:
        assert service.status_of(session, estimation_id)["status"] == "queued"
    # The campaigns' reaper does not send estimation jobs.
    assert campaign_kind.reap(setup.sessions, setup.settings, stale_after_s=0.0)["chunks_sent"] == 0
    with setup.sessions() as session:
        assert service.status_of(session, estimation_id)["status"] == "queued"
    report = estimation_kind.reap(setup.sessions, setup.settings, stale_after_s=0.0)
    assert report["estimations_sent"] >= 1
    got = _wait(setup, estimation_id, worker)
    assert got["status"] == "succeeded" and got["attempts"] == 1, got


def test_reaper_resends_an_estimation_whose_message_was_lost(setup: Setup, worker: Worker) -> None:
    lost = setup.with_broker("lost-estimations")  # a broker no worker reads
    estimation_id = _create(setup, lost)
    time.sleep(0.5)
    with setup.sessions() as session:
        got = service.status_of(session, estimation_id)
    assert got["status"] == "queued" and got["attempts"] == 0
    # Sent, never started, the workers idle: at a threshold of 0 s the message counts as lost.
    report = estimation_kind.reap(setup.sessions, setup.settings, stale_after_s=0.0)
    assert report["estimations_sent"] >= 1
    got = _wait(setup, estimation_id, worker)
    assert got["status"] == "succeeded" and got["attempts"] == 1, got
