"""``X-Forwarded-For`` is trusted only from named proxies: serve, api and the compose file.

The sign-in limit counts attempts per client address. A client that may set its own address
(a spoofed ``X-Forwarded-For`` honoured from anyone) is never limited: each attempt a fresh
address. These tests run the real commands as subprocesses on SQLite in a temporary data
directory, with a small limit (3 a minute), and try a fresh spoofed address and a fresh user
name (so the user name's own bucket never fills) on every attempt. ``FORWARDED_ALLOW_IPS=*``
is set in the environment of every run: uvicorn would read it, and it must not lend trust.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import uuid
from pathlib import Path
from typing import Any

import httpx
import pytest
import yaml

from roadload_cli.main import build_parser
from roadload_cli.service_commands import proxy_options
from tests.cli.test_service_commands import (
    Procs,
    descendants,
    free_port,
    procs,
    roadload_exe,
    subprocess_env,
    wait_for,
)

__all__ = ["procs"]  # the fixture, found by pytest as a module global

COMPOSE = Path(__file__).resolve().parents[2] / "docker-compose.yml"
LIMIT = 3
TOKEN = "/api/v1/auth/token"


def _environment(data: Path, **extra: str) -> dict[str, str]:
    return subprocess_env(
        ROADLOAD_DATA_DIR=str(data),
        ROADLOAD_LOGIN_RATE_PER_MINUTE=str(LIMIT),
        ROADLOAD_ADMIN_PASSWORD="forwarded headers admin",
        NUMBA_CACHE_DIR=os.environ.get("NUMBA_CACHE_DIR") or str(data.parent / "numba"),
        FORWARDED_ALLOW_IPS="*",
        **extra,
    )


def _attempt(base: str, forwarded_for: str) -> httpx.Response:
    form = {"username": f"nobody-{uuid.uuid4().hex[:8]}", "password": "guess"}
    return httpx.post(
        base + TOKEN, data=form, headers={"X-Forwarded-For": forwarded_for}, timeout=30
    )


def _spoofed(index: int) -> str:
    return f"198.51.100.{index + 1}"


def _assert_not_trusted(base: str) -> None:
    """Attempts each from a spoofed fresh address are limited as the one peer they come from."""
    for index in range(LIMIT):
        assert _attempt(base, _spoofed(index)).status_code == 401
    refused = _attempt(base, _spoofed(LIMIT))
    assert refused.status_code == 429, refused.text
    detail = refused.json()["detail"]
    assert "too many sign-in attempts from 127.0.0.1" in detail, detail
    assert _spoofed(LIMIT) not in detail


def _start(procs: Procs, argv: list[str], env: dict[str, str], log: Path, base: str) -> Any:
    proc = procs.start(argv, env, log)

    def ready() -> bool:
        if proc.poll() is not None:
            return True
        try:
            return httpx.get(base + "/healthz", timeout=5).status_code == 200
        except httpx.HTTPError:
            return False

    wait_for("/healthz", ready, 120)
    assert proc.poll() is None, log.read_text()[-3000:]
    return proc


def _stop(procs: Procs, proc: Any, log: Path) -> None:
    procs.seen |= descendants(proc.pid)
    proc.terminate()
    assert proc.wait(60) == 0, log.read_text()[-3000:]


def test_the_option_names_proxies_and_refuses_a_wildcard() -> None:
    parser = build_parser()
    for command in ("api", "serve"):
        assert parser.parse_args([command]).forwarded_allow_ips == []
        args = parser.parse_args([command, "--forwarded-allow-ips", "10.0.0.5, 172.16.0.0/12"])
        assert args.forwarded_allow_ips == ["10.0.0.5", "172.16.0.0/12"]
        assert parser.parse_args([command, "--forwarded-allow-ips", ""]).forwarded_allow_ips == []
        for bad in ("*", "proxy.example", "10.0.0.5,*"):
            with pytest.raises(SystemExit):
                parser.parse_args([command, "--forwarded-allow-ips", bad])
    # None named: uvicorn's proxy-header middleware is not installed at all (its defaults
    # would trust 127.0.0.1 and the FORWARDED_ALLOW_IPS variable).
    assert proxy_options([]) == {"proxy_headers": False, "forwarded_allow_ips": []}
    assert proxy_options(["10.0.0.5"]) == {
        "proxy_headers": True,
        "forwarded_allow_ips": ["10.0.0.5"],
    }


def test_wildcard_is_refused_with_a_one_line_message(tmp_path: Path) -> None:
    done = subprocess.run(
        [*roadload_exe(), "serve", "--forwarded-allow-ips", "*", "--data-dir", str(tmp_path)],
        env=subprocess_env(),
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 2
    assert "would trust every client's X-Forwarded-For" in done.stderr.strip().splitlines()[-1]


@pytest.mark.slow
def test_serve_trusts_no_forwarded_header_unless_the_proxy_is_named(
    tmp_path: Path, procs: Procs
) -> None:
    argv = [*roadload_exe(), "serve", "--workers", "1"]
    # Default: no proxy; every local client is the peer 127.0.0.1, whatever it claims.
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    data = tmp_path / "untrusted"
    log = tmp_path / "serve-untrusted.log"
    cmd = [*argv, "--port", str(port), "--data-dir", str(data)]
    serve = _start(procs, cmd, _environment(data), log, base)
    _assert_not_trusted(base)
    _stop(procs, serve, log)

    # 127.0.0.1 named as the proxy: its X-Forwarded-For is the client address.
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    data = tmp_path / "trusted"
    log = tmp_path / "serve-trusted.log"
    cmd = [*argv, "--port", str(port), "--data-dir", str(data)]
    serve = _start(
        procs, [*cmd, "--forwarded-allow-ips", "127.0.0.1"], _environment(data), log, base
    )
    for index in range(LIMIT + 2):  # more than one address's bucket: each address has its own
        assert _attempt(base, _spoofed(index)).status_code == 401
    client = "203.0.113.5"
    for _ in range(LIMIT):
        assert _attempt(base, client).status_code == 401
    refused = _attempt(base, client)
    assert refused.status_code == 429
    assert f"too many sign-in attempts from {client}" in refused.json()["detail"]
    _stop(procs, serve, log)


def _interpolated(word: str) -> str:
    # Compose fills in ${NAME:-default} from the environment; here, the default.
    return re.sub(r"\$\{[A-Z0-9_]+:-([^}]*)\}", r"\1", word)


def _compose_command(service: str) -> list[str]:
    doc = yaml.safe_load(COMPOSE.read_text(encoding="utf-8"))
    return [_interpolated(str(word)) for word in doc["services"][service]["command"]]


@pytest.mark.slow
def test_the_compose_api_command_trusts_no_forwarded_header(tmp_path: Path, procs: Procs) -> None:
    migrate, api = _compose_command("migrate"), _compose_command("api")
    assert migrate[0] == api[0] == "roadload"
    args = build_parser().parse_args(api[1:])
    assert isinstance(args, argparse.Namespace) and args.forwarded_allow_ips == []
    # The compose file's own command lines, on SQLite and a free port instead of PostgreSQL
    # and 8000 (the only change: the --port value).
    port = free_port()
    api[api.index("--port") + 1] = str(port)
    data = tmp_path / "data"
    env = _environment(data)
    subprocess.run([*roadload_exe(), *migrate[1:]], env=env, check=True, timeout=120)
    log = tmp_path / "api.log"
    base = f"http://127.0.0.1:{port}"
    proc = _start(procs, [*roadload_exe(), *api[1:]], env, log, base)
    # The attempts land on either API process; the bucket is in the database, shared.
    _assert_not_trusted(base)
    _stop(procs, proc, log)
