"""Fixtures of the estimation tests: the API tests' app and users, helpers to upload and run.

The embedded broker (``sqla+sqlite`` in the data directory) is real: starting an estimation
sends its task there. Nothing consumes it here; tests run the task body in-process with
`roadload_service.estimations.flows.run_estimation`, the function the worker calls.
"""

from __future__ import annotations

import json
import uuid
from typing import Any

import httpx
import pytest
from fastapi import FastAPI

from roadload import reference_document
from roadload_service.estimations import flows
from roadload_service.settings import Settings
from tests.service.api import conftest as api
from tests.service.api.conftest import Actor, StrictClient

# The API tests' fixtures (pytest finds fixtures by module globals): their own database, the
# app on it and users of every role.
migrated_settings = api.migrated_settings
engine = api.engine
app = api.app
settings = api.settings
client = api.client
viewer = api.viewer
engineer = api.engineer
other_engineer = api.other_engineer
admin = api.admin

MEASUREMENTS = "/api/v1/measurements"
ESTIMATIONS = "/api/v1/estimations"


def upload(
    client: StrictClient,
    actor: Actor,
    content: bytes,
    *,
    name: str = "drive.csv",
    metadata: dict[str, Any] | None = None,
) -> httpx.Response:
    """POST one file with its JSON metadata."""
    return client.post(
        MEASUREMENTS,
        files={"file": (name, content, "application/octet-stream")},
        data={"metadata": json.dumps(metadata or {})},
        headers=actor.headers,
    )


@pytest.fixture
def region(client: StrictClient, admin: Actor) -> dict[str, Any]:
    """A region of its own (region A's reference data as version 1), so tests do not change
    the data other tests' campaigns run on."""
    name = f"est-{uuid.uuid4().hex[:8]}"
    dataset = reference_document()["regions"]["A"]
    dataset.pop("virtual_customers", None)
    response = client.post(
        "/api/v1/regions",
        json={"name": name, "dataset": dataset, "reason": "test region"},
        headers=admin.headers,
    )
    assert response.status_code == 201, response.text
    body: dict[str, Any] = response.json()
    return body


@pytest.fixture
def run(app: FastAPI, settings: Settings) -> Any:
    """Return a function running an estimation's task body in-process."""

    def run_one(estimation_id: int) -> None:
        flows.run_estimation(app.state.sessionmaker, settings, estimation_id)

    return run_one
