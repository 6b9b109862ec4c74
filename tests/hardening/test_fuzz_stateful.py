"""Stateful fuzzing: sequences of API calls where later requests use what earlier ones created.

Schemathesis builds a state machine from links between operations. The app's schema declares
no OpenAPI links; schemathesis infers them ("dependency analysis", on by default in its
stateful phase): a response field that names a resource (``id`` of ``POST /vehicles``'s 201,
``number`` of ``POST /regions/{region_id}/versions``'s 201, ``items/*/id`` of a list) feeds the
path parameters and body fields of the operations on that resource. A scenario then starts at
a "root" (a create, or a list without path parameters) and follows the links: create a vehicle
→ GET, PATCH, DELETE it; create a region version → read, export, diff it; upload a measurement
→ PATCH its channel map → GET → DELETE; submit a campaign → GET → cancel, and so on.

Every step runs as an admin on a freshly migrated and seeded database of each backend (as in
``test_fuzz.py``) and gets the same checks: no 5xx, and the response matches the schema.
Scenarios and steps are bounded (``ROADLOAD_FUZZ_SCENARIOS``, ``ROADLOAD_FUZZ_STEPS``) and
derandomized, so CI runs the same sequences each time; raise them locally to search further.
"""

from __future__ import annotations

import itertools
import json
import os
import zlib
from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import HealthCheck, Phase, seed, settings
from hypothesis.errors import FlakyStrategyDefinition

from roadload import DEFAULT_VEHICLE

from .fuzzing import EXCLUDED_PATHS, FuzzApp, Tally, fuzz_app

schemathesis = pytest.importorskip("schemathesis", reason="schemathesis is in the test extra")

MAX_RESTARTS = 25
SEED = 20240601
"""Seed of the first run; a restart (see the test) takes the next one, so runs stay
reproducible without replaying the same scenarios."""
DEFAULT_SCENARIOS = 40
DEFAULT_STEPS = 10
SCENARIOS = int(os.environ.get("ROADLOAD_FUZZ_SCENARIOS", DEFAULT_SCENARIOS))
STEPS = int(os.environ.get("ROADLOAD_FUZZ_STEPS", DEFAULT_STEPS))
RECORDING = b"t,z\n" + b"".join(f"{k / 100:.2f},0.1\n".encode() for k in range(40))
"""A readable recording (uploads are parsed): two channels, time and a vertical acceleration."""
SMALL_CAMPAIGN: dict[str, Any] = {
    "region": "A",
    "seed": 7,
    "simulations_per_situation": 4,
    "profile_length_km": 0.4,
    "virtual_customers": 200,
}
_UNIQUE = itertools.count()
CHECKS = [
    schemathesis.checks.not_a_server_error,
    schemathesis.checks.response_schema_conformance,
]


@pytest.fixture(scope="module")
def fuzzed(
    backend: str, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[FuzzApp, Tally]]:
    """A seeded app on a fresh database of ``backend``, and the tally of its scenarios."""
    tally = Tally(context=f"{backend}, stateful")
    with fuzz_app(backend, tmp_path_factory.mktemp(f"fuzz-stateful-{backend}")) as fuzz:
        yield fuzz, tally
    tally.record()
    print(f"\n{tally.summary()}")


def _make_creatable(case: Any) -> dict[str, Any]:
    """Turn every other generated create of a vehicle, measurement or campaign into a valid one.

    Their schemas say little of what the views check (positive masses, a parseable recording
    named ``.csv``, campaign sizes within the limits), so generated bodies are all but always
    answered 422 and nothing gets created to chain on. Half of them (chosen by the generated
    body, so a replay makes the same choice) get valid values instead, keeping what a link
    filled in. Returns the keyword arguments of the call (an upload's own multipart body).
    """
    body = case.body
    if case.method != "POST" or not isinstance(body, dict):
        return {}
    if zlib.crc32(repr(sorted(body.items(), key=repr)).encode()) % 2:
        return {}
    if case.path == "/api/v1/vehicles":
        # Names are unique per owner: a fresh one, or the second create of a name gets 409.
        case.body = {"name": f"fuzz-{next(_UNIQUE)}", **DEFAULT_VEHICLE.to_dict()}
    elif case.path == "/api/v1/measurements":
        # Schemathesis names a file part after the format its bytes start with, and a CSV
        # has no signature: the upload is passed whole (it replaces the generated body).
        metadata = json.dumps({"region": "A", "road_type": "city"})
        return {
            "files": {"file": ("drive.csv", RECORDING, "text/csv")},
            "data": {"metadata": metadata},
        }
    elif case.path == "/api/v1/campaigns":
        # A vehicle of an earlier step (a link fills ``vehicle_id``) and the name stay.
        kept = {k: v for k, v in body.items() if k in ("name", "vehicle_id")}
        case.body = {**SMALL_CAMPAIGN, **kept}
    return {}


def _state_machine(fuzz: FuzzApp, tally: Tally) -> Any:
    """Return the state machine of the app's schema, calling as the fuzzing admin."""
    config = schemathesis.Config.from_dict(
        {
            # Every request carries the admin's token only: a generated X-API-Key header (the
            # other security scheme) would take precedence and end the sequence at 401.
            "generation": {"with-security-parameters": False},
            "phases": {
                "stateful": {
                    "enabled": True,
                    # Valid requests, so that creates succeed and the chains get long.
                    "generation": {"mode": "positive"},
                    "inference": {"algorithms": ["dependency-analysis"]},
                },
            },
        }
    )
    loaded = schemathesis.openapi.from_asgi("/openapi.json", fuzz.app, config=config)
    base: Any = loaded.exclude(path_regex=EXCLUDED_PATHS).as_state_machine()

    class FuzzStateMachine(base):  # type: ignore[misc]
        scenarios = 0

        def setup(self) -> None:
            type(self).scenarios += 1
            fuzz.keep_admin()

        def before_call(self, case: Any) -> None:
            # A step may have disabled or demoted the admin (PATCH /users/{id}).
            fuzz.keep_admin()
            self._call_kwargs = {"headers": fuzz.headers, **_make_creatable(case)}

        def get_call_kwargs(self, case: Any) -> dict[str, Any]:
            return self._call_kwargs

        def call(self, case: Any, **kwargs: Any) -> Any:
            try:
                response = super().call(case, **kwargs)
            except Exception:
                tally.raised(case)
                raise
            tally.response(case, response.status_code)
            return response

        def validate_response(
            self, response: Any, case: Any, additional_checks: Any = None, **kwargs: Any
        ) -> None:
            try:
                case.validate_response(
                    response, checks=CHECKS, transport_kwargs=kwargs or None, recorder=self.recorder
                )
            except Exception:
                tally.mismatch(case, response.status_code)
                raise

    return FuzzStateMachine


def _inconsistent_replay(exc: BaseException) -> bool:
    from schemathesis.engine.errors import is_inconsistent_replay

    return isinstance(exc, FlakyStrategyDefinition) or is_inconsistent_replay(exc)


def test_api_sequences_conform_to_its_schema(fuzzed: tuple[FuzzApp, Tally]) -> None:
    fuzz, tally = fuzzed
    machine = _state_machine(fuzz, tally)
    restarts = 0
    while machine.scenarios < SCENARIOS:
        try:
            seed(SEED + restarts)(machine).run(
                settings=settings(
                    max_examples=SCENARIOS - machine.scenarios,
                    stateful_step_count=STEPS,
                    deadline=None,
                    derandomize=True,
                    database=None,
                    phases=[Phase.generate],
                    suppress_health_check=list(HealthCheck),
                )
            )
        except Exception as exc:
            # The database outlives a scenario, so a sequence Hypothesis replays may get other
            # answers than the first time (a name taken, a list grown) and draw differently;
            # Hypothesis calls that flaky data generation. Not a finding: go on with a new run
            # of another seed, as schemathesis's own runner goes on after one. Failed checks
            # are never swallowed.
            if not _inconsistent_replay(exc) or restarts >= MAX_RESTARTS:
                raise
            restarts += 1
            continue
        break
    print(f"\nstateful: {machine.scenarios} scenarios, {restarts} restarts on inconsistent replays")
