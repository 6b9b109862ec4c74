"""Small factories of rows the tests need as parents."""

from __future__ import annotations

import uuid
from pathlib import Path

from sqlalchemy.orm import Session

from roadload import DEFAULT_VEHICLE, reference_document
from roadload_service.auth.models import Role, User
from roadload_service.campaigns.models import Campaign
from roadload_service.datasets.models import DatasetVersion
from roadload_service.datasets.service import create_dataset_version, create_region


def make_user(session: Session, role: Role = Role.ENGINEER) -> User:
    user = User(username=f"user-{uuid.uuid4().hex[:8]}", password_hash="x", role=role.value)
    session.add(user)
    session.flush()
    return user


def make_version(session: Session, data_dir: Path) -> DatasetVersion:
    name = f"R-{uuid.uuid4().hex[:8]}"
    create_region(session, name)
    data = reference_document()["regions"]["A"]
    return create_dataset_version(
        session, name, data, author_id=None, reason="test", data_dir=data_dir
    )


def make_campaign(session: Session, data_dir: Path) -> Campaign:
    owner = make_user(session)
    version = make_version(session, data_dir)
    campaign = Campaign(
        owner_id=owner.id,
        dataset_version_id=version.id,
        vehicle_snapshot=DEFAULT_VEHICLE.to_dict(),
        settings={"simulations_per_situation": 50},
        seed=2**40,
        chunk_count=4,
    )
    session.add(campaign)
    session.flush()
    return campaign
