"""The sweeper deletes exactly the old files that no row names, on both databases."""

from __future__ import annotations

import os
import time
from pathlib import Path

from sqlalchemy.orm import Session

from roadload import DEFAULT_VEHICLE
from roadload_service.campaigns.models import CampaignChunk
from roadload_service.db import create_db_engine, session_factory
from roadload_service.jobs.models import Job, JobKind
from roadload_service.measurements.models import Measurement
from roadload_service.settings import Settings
from roadload_service.studies.models import Study
from roadload_service.sweeper import sweep_orphans
from tests.service.factories import make_campaign, make_user, make_version

HOUR = 3600.0


def _file(path: Path, age_s: float = 2 * HOUR) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"x")
    then = time.time() - age_s
    os.utime(path, (then, then))
    return path


def _campaign(session: Session, data_dir: Path, status: str) -> tuple[int, int]:
    campaign = make_campaign(session, data_dir)
    job = Job(kind=JobKind.CAMPAIGN.value, status=status, owner_id=campaign.owner_id)
    session.add(job)
    session.flush()
    campaign.job_id = job.id
    session.add(
        CampaignChunk(
            campaign_id=campaign.id,
            chunk_index=0,
            first_customer=0,
            last_customer=0,
            result_path=f"campaigns/{campaign.id}/chunks/00000.npz",
        )
    )
    session.flush()
    return campaign.id, campaign.owner_id


def test_sweep_removes_old_unreferenced_files_only(migrated_settings: Settings) -> None:
    settings = migrated_settings
    data = settings.data_dir
    engine = create_db_engine(settings)
    factory = session_factory(engine)
    with factory() as session:
        done, user_id = _campaign(session, data, "cancelled")
        running, _ = _campaign(session, data, "running")
        session.add(
            Measurement(
                owner_id=user_id,
                original_filename="kept.csv",
                stored_path="measurements/kept.csv",
                sha256="0" * 64,
                size_bytes=1,
                format="csv",
            )
        )
        session.commit()

    kept = [
        _file(data / "measurements/kept.csv"),  # its row exists
        _file(data / "measurements/young-orphan.csv", age_s=60),  # row may be committing now
        _file(data / ".upload-young.tmp", age_s=60),  # not under measurements/: not ours
        _file(data / f"campaigns/{done}/chunks/00000.npz"),  # its row exists
        _file(data / f"campaigns/{done}/result.json"),
        _file(data / f"campaigns/{running}/chunks/00001.npz"),  # running: row comes next
    ]
    removed = [
        _file(data / "measurements/.upload-abc.tmp"),  # an upload killed mid-stream
        _file(data / "measurements/old-orphan.csv"),  # renamed, row never committed
        _file(data / f"campaigns/{done}/chunks/00001.npz"),  # stored after the cancel
        _file(data / f"campaigns/{done}/chunks/tmpxyz.tmp"),  # an atomic write cut short
        _file(data / f"campaigns/{running}/result.json.part"),
    ]
    ghost = _file(data / "campaigns/987654321/chunks/00000.npz").parent.parent
    then = time.time() - 2 * HOUR
    os.utime(ghost, (then, then))

    report = sweep_orphans(factory, settings, min_age_s=HOUR)

    assert report == {
        "temporary": 3,
        "measurements": 1,
        "chunks": 1,
        "campaign_dirs": 1,
        "study_dirs": 0,
        "schedule_dirs": 0,
    }
    assert all(p.exists() for p in kept), [p for p in kept if not p.exists()]
    assert not any(p.exists() for p in removed), [p for p in removed if p.exists()]
    assert not ghost.exists()
    # Nothing left to do: a second run removes nothing.
    assert sum(sweep_orphans(factory, settings, min_age_s=HOUR).values()) == 0
    engine.dispose()


def test_sweep_removes_deleted_studies_directories_and_cut_short_writes(
    migrated_settings: Settings,
) -> None:
    settings = migrated_settings
    data = settings.data_dir
    engine = create_db_engine(settings)
    factory = session_factory(engine)
    with factory() as session:
        owner = make_user(session)
        version = make_version(session, data)
        study = Study(
            owner_id=owner.id,
            dataset_version_id=version.id,
            vehicle_snapshot=DEFAULT_VEHICLE.to_dict(),
            settings={"simulations_per_situation": 2},
            seed=7,
            factors=[],
            plan={},
            chunk_size=1,
        )
        session.add(study)
        session.commit()
        sid = study.id
    kept = [
        _file(data / f"studies/{sid}/variants/0/chunks/00000.npz"),  # its study exists
        _file(data / f"studies/{sid}/study.json"),
        _file(data / f"studies/{sid}/variants/1/result.json.tmp", age_s=60),  # being written
    ]
    cut_short = _file(data / f"studies/{sid}/variants/0/result.json.tmp")
    young_ghost = _file(data / "studies/987654320/study.json", age_s=60).parent
    schedule_ghost = _file(data / "schedules/987654322/schedule.json").parent
    os.utime(schedule_ghost, (time.time() - 2 * HOUR,) * 2)
    ghost = _file(data / "studies/987654321/variants/0/chunks/00000.npz").parents[3]
    then = time.time() - 2 * HOUR
    os.utime(ghost, (then, then))

    report = sweep_orphans(factory, settings, min_age_s=HOUR)

    assert report["study_dirs"] == 1 and report["temporary"] == 1, report
    assert report["schedule_dirs"] == 1 and not schedule_ghost.exists()
    assert all(p.exists() for p in kept), [p for p in kept if not p.exists()]
    assert not cut_short.exists() and not ghost.exists()
    assert young_ghost.exists()  # a study whose row may be committing right now
    assert sum(sweep_orphans(factory, settings, min_age_s=HOUR).values()) == 0
    engine.dispose()
