"""Measure a campaign through real Celery workers against the in-process run (not a test).

Run: ``python -m tests.worker.bench_campaign_worker [--n 50] [--length-km 20]``. Prints, for the
embedded setup (SQLite + kombu sqla) and, when PostgreSQL is reachable, the production setup
(PostgreSQL + a private redis-server), the wall time from `create_campaign` to succeeded with a
2-process worker, next to `roadload.run_campaign` with 1 and 2 processes, and checks that the
numbers are identical.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

from sqlalchemy import select

import roadload
from roadload_service.auth.models import User
from roadload_service.campaigns import service
from roadload_service.campaigns.models import Campaign
from roadload_service.db import create_db_engine, session_factory
from roadload_service.migrations import upgrade
from roadload_service.seed import ADMIN_USERNAME, seed
from roadload_service.settings import Settings
from tests.service.conftest import FreshDatabase, _postgres_problem
from tests.worker.conftest import Worker, _free_port


def through_worker(settings: Settings, over: dict[str, Any], seed_: int, log: Path) -> float:
    upgrade(settings)
    engine = create_db_engine(settings)
    sessions = session_factory(engine)
    with sessions() as session:
        seed(session, settings)
        owner = session.scalar(select(User.id).where(User.username == ADMIN_USERNAME))
    worker = Worker(settings, 2, log, {})
    try:
        worker.wait_ready()
        t0 = time.perf_counter()
        with sessions() as session:
            c = service.create_campaign(
                session,
                settings,
                owner_id=owner,
                region="A",
                seed=seed_,
                settings_overrides=over,
            )
        while True:
            with sessions() as session:
                st = service.campaign_status(session, c.id)
            if st["status"] in ("succeeded", "failed", "cancelled"):
                break
            if time.perf_counter() - t0 > 900:
                raise RuntimeError("timeout")
            time.sleep(0.02)
        elapsed = time.perf_counter() - t0
        assert st["status"] == "succeeded", st
        with sessions() as session:
            doc = service.load_result(settings, session.get(Campaign, c.id))  # type: ignore[arg-type]
        print(f"  chunks: {c.chunk_count}")
        return elapsed, doc  # type: ignore[return-value]
    finally:
        worker.stop()
        engine.dispose()


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--n", type=int, default=50)
    parser.add_argument("--length-km", type=float, default=20.0)
    args = parser.parse_args()
    over = {"simulations_per_situation": args.n, "profile_length_km": args.length_km}
    seed_ = 7
    ref = {}
    for workers in (1, 2):
        t0 = time.perf_counter()
        result = roadload.run_campaign(
            roadload.reference_region("A"),
            roadload.DEFAULT_VEHICLE,
            roadload.CampaignSettings(**over),
            seed_,
            workers=workers,  # type: ignore[arg-type]
        )
        ref[workers] = time.perf_counter() - t0
        print(f"in-process run_campaign, {workers} process(es): {ref[workers]:.2f} s")
    expected = result.to_dict()
    root = Path(tempfile.mkdtemp(prefix="rl-bench-"))
    try:
        t, doc = through_worker(Settings(data_dir=root / "emb"), over, seed_, root / "emb.log")
        same = all(doc[k] == expected[k] for k in ("simulations", "customers", "quantiles"))
        print(f"embedded (SQLite + sqla), worker --concurrency 2: {t:.2f} s, identical: {same}")
        if _postgres_problem() is None:
            port = _free_port()
            redis = subprocess.Popen(
                ["redis-server", "--port", str(port), "--save", "", "--appendonly", "no"],
                stdout=subprocess.DEVNULL,
            )
            fresh = FreshDatabase("postgresql", root)
            try:
                time.sleep(0.5)
                s = fresh.settings().model_copy(
                    update={"broker_url": f"redis://127.0.0.1:{port}/0"}
                )
                t, doc = through_worker(s, over, seed_, root / "prod.log")
                same = all(doc[k] == expected[k] for k in ("simulations", "customers", "quantiles"))
                print(
                    f"production (PostgreSQL + Redis), worker --concurrency 2: {t:.2f} s, "
                    f"identical: {same}"
                )
            finally:
                fresh.cleanup()
                redis.terminate()
                redis.wait(timeout=10)
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
