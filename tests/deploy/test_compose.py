"""docker-compose.yml: valid Compose, and the production shape ARCHITECTURE.md describes.

The file is validated statically (YAML, the Compose JSON schema, structural checks) because no
Docker engine runs on these machines; `docker compose config` would be the live equivalent.

data/compose-spec.json: the Compose Specification JSON schema (compose-spec/compose-spec,
schema/compose-spec.json, commit 170098ba07d9f53c383a41bfd4c5166b0a4529a6), Apache-2.0 (LICENSE
beside it). For validating docker-compose.yml statically in tests, since no Docker engine runs on
the build machines.
"""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path
from typing import Any

import jsonschema
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker-compose.yml"
DOCKERFILE = ROOT / "Dockerfile"
SCHEMA = Path(__file__).with_name("data") / "compose-spec.json"
ROADLOAD_SERVICES = ("migrate", "api", "worker")
NEEDED_ENV = ("ROADLOAD_DATABASE_URL", "ROADLOAD_BROKER_URL", "ROADLOAD_DATA_DIR")


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    # safe_load resolves the anchors and `<<` merge keys, as Compose does.
    doc = yaml.safe_load(COMPOSE.read_text(encoding="utf-8"))
    assert isinstance(doc, dict)
    return doc


@pytest.fixture(scope="module")
def services(compose: dict[str, Any]) -> dict[str, dict[str, Any]]:
    svc: dict[str, dict[str, Any]] = compose["services"]
    return svc


def _env(service: dict[str, Any]) -> dict[str, str]:
    env = service.get("environment", {})
    if isinstance(env, list):  # the KEY=VALUE list form
        return dict(item.split("=", 1) for item in env)
    return {str(k): str(v) for k, v in env.items()}


def _depends(service: dict[str, Any]) -> dict[str, str]:
    dep = service.get("depends_on", {})
    if isinstance(dep, list):  # the short form means "started"
        return {name: "service_started" for name in dep}
    return {name: spec.get("condition", "service_started") for name, spec in dep.items()}


def _volume_sources(service: dict[str, Any]) -> dict[str, str]:
    out: dict[str, str] = {}
    for vol in service.get("volumes", []):
        if isinstance(vol, str):
            source, target = vol.split(":")[:2]
        else:
            source, target = vol["source"], vol["target"]
        out[source] = target
    return out


def test_schema_copy_is_the_declared_draft() -> None:
    schema = json.loads(SCHEMA.read_text(encoding="utf-8"))
    assert "draft-07" in schema["$schema"]
    jsonschema.Draft7Validator.check_schema(schema)
    assert (SCHEMA.parent / "LICENSE").read_text(encoding="utf-8").lstrip().startswith("Apache")


def _validator() -> jsonschema.protocols.Validator:
    schema = json.loads(SCHEMA.read_text(encoding="utf-8"))
    # The schema names draft 07 by a URL without the trailing "#", which jsonschema does not
    # recognise; the draft is chosen explicitly rather than left to a guess.
    return jsonschema.Draft7Validator(schema)


def test_compose_file_validates_against_the_compose_schema(compose: dict[str, Any]) -> None:
    errors = sorted(_validator().iter_errors(compose), key=lambda e: list(e.path))
    assert not errors, "\n".join(f"{list(e.path)}: {e.message}" for e in errors)


def test_the_schema_catches_mistakes(compose: dict[str, Any]) -> None:
    # Guards against a vacuous validation (e.g. a schema that accepts anything).
    broken = copy.deepcopy(compose)
    broken["services"]["api"]["depends_on"]["migrate"]["condition"] = "service_done"
    broken["services"]["worker"]["restart_policy"] = "always"
    errors = list(_validator().iter_errors(broken))
    assert len(errors) >= 2


def test_the_services_are_there(services: dict[str, dict[str, Any]]) -> None:
    assert set(services) == {"postgres", "redis", "migrate", "api", "worker"}


def test_worker_is_scalable(services: dict[str, dict[str, Any]]) -> None:
    worker = services["worker"]
    # A fixed name or host port makes `docker compose up --scale worker=N` fail for N > 1.
    assert "container_name" not in worker
    assert "ports" not in worker
    assert worker["command"][:2] == ["roadload", "worker"]


def test_no_roadload_service_has_a_container_name(services: dict[str, dict[str, Any]]) -> None:
    for name in ("api", "worker"):
        assert "container_name" not in services[name], name


def test_healthchecks(services: dict[str, dict[str, Any]]) -> None:
    pg = services["postgres"]["healthcheck"]["test"]
    assert "pg_isready" in " ".join(pg)
    redis = services["redis"]["healthcheck"]["test"]
    assert "redis-cli" in redis and "ping" in redis
    api = " ".join(services["api"]["healthcheck"]["test"])
    assert "/healthz" in api
    assert re.search(r"127\.0\.0\.1:8000", api)


def test_migrate_is_one_shot_and_gates_the_rest(services: dict[str, dict[str, Any]]) -> None:
    migrate = services["migrate"]
    assert migrate["command"][:3] == ["roadload", "db", "upgrade"]
    assert "--seed" in migrate["command"]
    # One-shot: never restarted after it exits, and it must wait for a healthy database.
    assert migrate.get("restart", "no") == "no"
    assert _depends(migrate)["postgres"] == "service_healthy"
    for name in ("api", "worker"):
        deps = _depends(services[name])
        assert deps.get("migrate") == "service_completed_successfully", name
        assert deps.get("redis") == "service_healthy", name


def test_api_command_listens_on_all_interfaces(services: dict[str, dict[str, Any]]) -> None:
    command = services["api"]["command"]
    assert command[:2] == ["roadload", "api"]
    assert command[command.index("--host") + 1] == "0.0.0.0"
    assert "--migrate" not in command  # the migrate service does that, once


def _interpolated(word: str) -> str:
    # Compose replaces ${NAME:-default} from the environment; here, with the default.
    return re.sub(r"\$\{[A-Z0-9_]+:-([^}]*)\}", r"\1", word)


def test_every_roadload_command_parses(services: dict[str, dict[str, Any]]) -> None:
    # The commands are run by roadload's own parser, so a misspelt flag or a bad value (which
    # the container would only show by exiting) fails here; values as Compose fills them in.
    from roadload_cli.main import build_parser

    parser = build_parser()
    for name in ROADLOAD_SERVICES:
        command = [_interpolated(str(word)) for word in services[name]["command"]]
        assert command[0] == "roadload", name
        args = parser.parse_args(command[1:])
        assert callable(args.func), name
    api = parser.parse_args([_interpolated(str(w)) for w in services["api"]["command"][1:]])
    assert api.processes >= 2 and api.port == 8000


def test_every_roadload_service_has_its_urls(services: dict[str, dict[str, Any]]) -> None:
    for name in ROADLOAD_SERVICES:
        env = _env(services[name])
        for var in NEEDED_ENV:
            assert env.get(var), f"{name}: {var} missing"
        assert env["ROADLOAD_DATABASE_URL"].startswith("postgresql+psycopg://"), name
        assert "@postgres:5432/" in env["ROADLOAD_DATABASE_URL"], name
        assert env["ROADLOAD_BROKER_URL"] == "redis://redis:6379/0", name
        # The password comes from the environment or .env, never from this file.
        assert env["ROADLOAD_ADMIN_PASSWORD"].startswith("${ROADLOAD_ADMIN_PASSWORD"), name
        assert re.search(r":\$\{POSTGRES_PASSWORD[:?}]", env["ROADLOAD_DATABASE_URL"]), name


def test_the_data_volume_is_shared(
    compose: dict[str, Any], services: dict[str, dict[str, Any]]
) -> None:
    mounts = {name: _volume_sources(services[name]) for name in ROADLOAD_SERVICES}
    data_dirs = {name: _env(services[name])["ROADLOAD_DATA_DIR"] for name in ROADLOAD_SERVICES}
    shared = set.intersection(*(set(m) for m in mounts.values()))
    assert shared, mounts
    volume = shared.pop()
    assert volume in compose["volumes"], "a named volume, not a host path"
    for name in ROADLOAD_SERVICES:
        # Mounted where the settings look for files (the seed writes survey arrays there).
        assert mounts[name][volume] == data_dirs[name], name


def test_postgres_and_secrets(services: dict[str, dict[str, Any]]) -> None:
    env = _env(services["postgres"])
    assert env["POSTGRES_PASSWORD"].startswith("${POSTGRES_PASSWORD")
    for name, service in services.items():
        for var, value in _env(service).items():
            if "PASSWORD" in var or "SECRET" in var:
                assert value.startswith("${"), f"{name}: {var} is written in the file"


def test_dockerfile_installs_the_package() -> None:
    text = DOCKERFILE.read_text(encoding="utf-8")
    assert re.search(r"^FROM python:3\.11-slim", text, re.MULTILINE)
    assert re.search(r"pip install \.", text)
    assert "USER " in text  # not root
    # The services build it from the repository root.
    assert all(
        yaml.safe_load(COMPOSE.read_text(encoding="utf-8"))["services"][n]["build"] == "."
        for n in ROADLOAD_SERVICES
    )
