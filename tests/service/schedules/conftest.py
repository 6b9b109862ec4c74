"""Fixtures of the schedule tests: the API tests' app and users, a succeeded campaign, a runner.

The embedded broker (``sqla+sqlite`` in the data directory) is real: creating a schedule sends
its unit there. Nothing consumes it here; `run_inline` executes it in the test process through
the flow the worker calls, as the study tests do.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI
from sqlalchemy import Engine

from roadload_service.auth.models import Role
from roadload_service.campaigns import flows as campaign_flows
from roadload_service.campaigns.models import Campaign
from roadload_service.schedules import flows
from roadload_service.settings import Settings
from tests.service.api import conftest as api
from tests.service.api.conftest import Actor, StrictClient, make_actor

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

API = "/api/v1"

SMALL: dict[str, Any] = {
    "simulations_per_situation": 2,
    "profile_length_km": 0.5,
    "virtual_customers": 100,
    "bootstrap_replicates": 20,
}
"""A campaign that runs in about a second: two simulated customers of 0.5 km profiles."""


@dataclass(frozen=True)
class Succeeded:
    """A succeeded campaign of the schedule tests, its owner and its stored result.json."""

    id: int
    owner: Actor
    result_path: Path


def run_campaign(app: FastAPI, settings: Settings, client: StrictClient, actor: Actor) -> int:
    """Create a small campaign and run its one chunk and its aggregation inline."""
    made = client.post(
        f"{API}/campaigns",
        json={"region": "A", "seed": 11, **SMALL, "chunk_size": 2},
        headers=actor.headers,
    )
    assert made.status_code == 202, made.text
    cid = int(made.json()["id"])
    campaign_flows.run_chunk(app.state.sessionmaker, settings, cid, 0)
    campaign_flows.aggregate(app.state.sessionmaker, settings, cid)
    got = client.get(f"{API}/campaigns/{cid}", headers=actor.headers).json()
    assert got["status"] == "succeeded", got
    return cid


@pytest.fixture(scope="session")
def campaign(app: FastAPI, settings: Settings, engine: Engine) -> Succeeded:
    """One succeeded campaign shared by the schedule tests (none of them changes it)."""
    owner = make_actor(engine, settings, Role.ENGINEER)
    with StrictClient(app) as client:
        cid = run_campaign(app, settings, client, owner)
    with app.state.sessionmaker() as session:
        row = session.get(Campaign, cid)
        assert row is not None and row.result_path is not None
        path = settings.data_dir / row.result_path
    return Succeeded(cid, owner, path)


@pytest.fixture
def run_inline(app: FastAPI, settings: Settings) -> Callable[[int], None]:
    """Return a function running a schedule's unit inline, as the worker's task does."""

    def run(schedule_id: int) -> None:
        flows.run_schedule(app.state.sessionmaker, settings, schedule_id)

    return run
