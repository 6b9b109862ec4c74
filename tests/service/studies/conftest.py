"""Fixtures of the study tests: the API tests' app and users, and an inline runner.

The embedded broker (``sqla+sqlite`` in the data directory) is real: creating a study sends its
chunk units there. Nothing consumes them here; `run_inline` executes the units and the
aggregation in the test process, through the flows the worker calls.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
from fastapi import FastAPI
from sqlalchemy import select

from roadload_service.jobs.models import JobUnit
from roadload_service.settings import Settings
from roadload_service.studies import flows
from roadload_service.studies.models import Study
from roadload_service.studies.scheduled import CHUNK
from tests.service.api import conftest as api

# The API tests' fixtures, shared with this package (pytest finds fixtures by module globals):
# their own database, the app on it and users of every role.
migrated_settings = api.migrated_settings
engine = api.engine
app = api.app
settings = api.settings
client = api.client
viewer = api.viewer
engineer = api.engineer
other_engineer = api.other_engineer
admin = api.admin

SMALL: dict[str, Any] = {
    "simulations_per_situation": 2,
    "profile_length_km": 0.5,
    "virtual_customers": 100,
    "bootstrap_replicates": 20,
}
"""The baseline of a study whose every variant runs in a fraction of a second."""


def chunk_indices(app: FastAPI, study_id: int) -> list[int]:
    """Return the indices of a study's chunk units."""
    with app.state.sessionmaker() as session:
        job_id = session.scalar(select(Study.job_id).where(Study.id == study_id))
        return list(
            session.scalars(
                select(JobUnit.index)
                .where(JobUnit.job_id == job_id, JobUnit.name == CHUNK)
                .order_by(JobUnit.index)
            )
        )


@pytest.fixture
def run_inline(app: FastAPI, settings: Settings) -> Callable[[int], None]:
    """Return a function running every chunk unit of a study, then its aggregation, inline."""
    factory = app.state.sessionmaker

    def run(study_id: int) -> None:
        for index in chunk_indices(app, study_id):
            flows.run_chunk(factory, settings, study_id, index)
        flows.aggregate(factory, settings, study_id)

    return run
