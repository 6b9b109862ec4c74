"""Fixtures of the campaign API tests: the API tests' app and users, and an inline runner.

The embedded broker (``sqla+sqlite`` in the data directory) is real: creating a campaign sends
its chunks there. Nothing consumes them here; `run_inline` executes the chunks and the
aggregation in the test process, through the same service functions the worker calls.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
from fastapi import FastAPI
from sqlalchemy import select

from roadload_service.campaigns import flows
from roadload_service.campaigns.models import Campaign
from roadload_service.settings import Settings
from tests.service.api import conftest as api

# The API tests' fixtures, shared with this package (pytest finds fixtures by module globals):
# their own database (the app commits, which the data-layer tests' database must not see),
# the app on it and users of every role.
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
    "simulations_per_situation": 4,
    "profile_length_km": 0.4,
    "virtual_customers": 200,
    "bootstrap_replicates": 50,
}
"""Settings of a campaign that runs in a fraction of a second."""


@pytest.fixture
def run_inline(app: FastAPI, settings: Settings) -> Callable[[int], None]:
    """Return a function running every chunk of a campaign, then its aggregation, inline."""
    factory = app.state.sessionmaker

    def run(campaign_id: int) -> None:
        with factory() as session:
            chunks = session.scalar(select(Campaign.chunk_count).where(Campaign.id == campaign_id))
        assert chunks is not None
        for index in range(chunks):
            flows.run_chunk(factory, settings, campaign_id, index)
        flows.aggregate(factory, settings, campaign_id)

    return run
