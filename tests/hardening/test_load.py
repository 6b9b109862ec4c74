"""Open-loop load on loopback: read latencies with the workers idle and while a campaign runs.

A real ``roadload api --processes 2`` and ``roadload worker --concurrency 2 --nice 10`` (the
embedded setup: SQLite app database, SQLite broker, the worker at the lower priority
``roadload serve`` gives it) serve a fixed mix of dataset, result and plot reads at a fixed
rate for a fixed window (``ROADLOAD_LOAD_SECONDS``, default 30): once with the workers idle,
once while a campaign sized from a measured small one keeps both pool processes busy for
longer than the window.

The rate is 100 requests/s (the issue's example), unless that is more than half the API's
capacity for this mix on this machine: the time of each read alone, times the API processes
that have a core each. ``ROADLOAD_LOAD_RATE`` fixes it instead. The machines this runs on
differ by a factor of two or three in the cost of a request (thread hand-offs in a VM); one
API process on a slow one runs at 70 % load and more at 100/s, where a burst no longer drains
and the window collapses into timeouts, which measures the machine, not the service. Two
processes (one per core) keep 100/s at about half load even there. The report says which
rate ran and why.

Open loop: request ``i`` is sent at ``t0 + i / rate`` whether or not earlier ones have been
answered, and its latency is counted from that scheduled moment, so a stalled server shows as
latency instead of silently lowering the offered rate (coordinated omission). Requests go
over keep-alive connections, as the API's clients send them, and one that finds no free
connection opens another rather than wait (see `Connections`). Between the windows the server
is given time to drain what an overloaded window left queued.

The tail has two parts, reported apart: the service's own time (its ``Server-Timing``
header) and everything around it. These machines are microVMs whose vCPUs stall for 10 to
70 ms every half second or so even with nothing running (a 1 ms sleep loop shows it); a stall
of the generator makes every request due in it late before it is sent, so the report counts
the requests the generator itself sent over 20 ms late.

The test fails on errors only (any non-200 answer, timeout or connection error, in either
window), on an answer without ``Server-Timing``, and on a busy window whose campaign did not
outlast it; the latencies are printed and recorded as figures, to be judged against the
issue's goals (p95 ≤ 100 ms idle, ≤ 3× that busy).
"""

from __future__ import annotations

import asyncio
import gc
import math
import os
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import httpx
import pytest

from roadload_cli.service_commands import WORKER_NICE
from tests.asyncio_support import run_coroutine
from tests.e2e.conftest import (
    ADMIN_PASSWORD,
    START_TIMEOUT_S,
    Process,
    free_port,
    roadload_exe,
    seeded_embedded_env,
    wait_for,
)

from .figures import record

API = "/api/v1"
FIXED_RATE = os.environ.get("ROADLOAD_LOAD_RATE")
MAX_RATE = 100.0
"""Requests/s at most (the issue's example rate)."""
LOAD_FRACTION = 0.5
"""The highest fraction of the estimated capacity offered; below `MAX_RATE` on a slow machine."""
API_PROCESSES = int(os.environ.get("ROADLOAD_LOAD_API_PROCESSES", "2"))
"""``roadload api --processes``: one per core of these machines."""
SECONDS = float(os.environ.get("ROADLOAD_LOAD_SECONDS", "30"))
REQUEST_TIMEOUT_S = 10.0
SITUATIONS = 15
# Small enough to finish in seconds, large enough that its time says how fast the workers are.
PROBE: dict[str, Any] = {
    "simulations_per_situation": 8,
    "profile_length_km": 2.0,
    "virtual_customers": 500,
    "bootstrap_replicates": 100,
}
BUSY_MARGIN = 25.0
"""The busy campaign is sized for this many times the window (plus start-up) at the probe's
throughput; it is cancelled when the window ends, so a generous size costs nothing."""
CHUNK_S = 4.0
"""The busy campaign's chunk time at the probe's throughput, s."""


@dataclass
class Window:
    """What one load window measured."""

    name: str
    latencies_ms: list[float] = field(default_factory=list)
    by_path: dict[str, list[float]] = field(default_factory=dict)
    errors: Counter[str] = field(default_factory=Counter)
    sent: int = 0
    server_ms: list[float] = field(default_factory=list)
    """The service's own time of each answered request (``Server-Timing``), ms."""
    late_ms: list[float] = field(default_factory=list)
    connections: int = 0
    """Keep-alive connections the window opened (`Connections`)."""
    """How late the generator itself sent each request, ms: its own stalls (the VM's), which
    count as latency of the requests due in them."""

    def quantile(self, q: float, of: list[float] | None = None) -> float:
        ordered = sorted(self.latencies_ms if of is None else of)
        if not ordered:
            return math.nan
        return ordered[min(len(ordered) - 1, max(0, math.ceil(q * len(ordered)) - 1))]

    def slowest(self, count: int = 3) -> str:
        """The paths of the highest p95, to tell which read dominates the tail."""
        p95 = {
            path: sorted(values)[max(0, math.ceil(0.95 * len(values)) - 1)]
            for path, values in self.by_path.items()
        }
        worst = sorted(p95.items(), key=lambda item: -item[1])[:count]
        return ", ".join(f"{path.removeprefix(API)} {ms:.0f} ms" for path, ms in worst)

    def line(self) -> str:
        return (
            f"{self.name:>5}: {self.sent} requests, p50 {self.quantile(0.5):.1f} ms, "
            f"p95 {self.quantile(0.95):.1f} ms, p99 {self.quantile(0.99):.1f} ms, "
            f"max {max(self.latencies_ms, default=math.nan):.1f} ms, "
            f"errors {sum(self.errors.values())} {dict(self.errors)}\n"
            f"       in the service (Server-Timing): p50 {self.quantile(0.5, self.server_ms):.1f}"
            f" ms, p95 {self.quantile(0.95, self.server_ms):.1f} ms, p99 "
            f"{self.quantile(0.99, self.server_ms):.1f} ms; the generator sent "
            f"{sum(late > 20 for late in self.late_ms)} requests over 20 ms late, at worst "
            f"{max(self.late_ms, default=0.0):.0f} ms; {self.connections} connections opened"
        )


@dataclass
class Service:
    base_url: str
    headers: dict[str, str]
    api: Process
    worker: Process

    def logs(self) -> str:
        return f"{self.api.tail()}\n{self.worker.tail()}"


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    """The embedded setup as subprocesses, with the rate limits off (one client, one IP)."""
    root = tmp_path_factory.mktemp("load")
    env = seeded_embedded_env(
        root,
        ROADLOAD_LOGIN_RATE_PER_MINUTE="0",
        ROADLOAD_SUBMIT_RATE_PER_MINUTE="0",
        # The busy campaign is sized for many windows on a fast machine and then cancelled:
        # larger than the default cap on a campaign, which is not what this test is about.
        ROADLOAD_MAX_CAMPAIGN_SAMPLES=str(10**13),
    )
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    started: list[Process] = []
    try:
        api = Process(
            [
                *roadload_exe(),
                *("api", "--host", "127.0.0.1", "--port", str(port)),
                *("--processes", str(API_PROCESSES)),
            ],
            env,
            root / "api.log",
        )
        started.append(api)
        # At the embedded worker's lower CPU priority (what `roadload serve` gives it), so the
        # API keeps the cores it needs while a campaign runs.
        worker = Process(
            [*roadload_exe(), "worker", "--concurrency", "2", "--nice", str(WORKER_NICE)],
            env,
            root / "worker.log",
        )
        started.append(worker)

        def api_up() -> bool:
            assert api.running(), api.tail()
            try:
                return httpx.get(base + "/healthz", timeout=2).status_code == 200
            except httpx.HTTPError:
                return False

        wait_for("the API's /healthz", api_up, START_TIMEOUT_S)
        wait_for("the worker", lambda: " ready." in worker.text(), START_TIMEOUT_S)
        form = {"username": "admin", "password": ADMIN_PASSWORD}
        token = httpx.post(f"{base}{API}/auth/token", data=form, timeout=30)
        assert token.status_code == 200, token.text
        headers = {"Authorization": f"Bearer {token.json()['access_token']}"}
        yield Service(base, headers, api, worker)
    finally:
        for proc in reversed(started):
            proc.stop()


SUBMIT_TIMEOUT_S = 120.0
"""A submission commits its chunk rows and sends each chunk before it answers; on SQLite that
contends with the workers' commits once the first chunks run."""
submit_times_s: list[float] = []


def _campaign(http: httpx.Client, body: dict[str, Any]) -> int:
    began = time.monotonic()
    response = http.post(
        f"{API}/campaigns", json={"region": "A", "seed": 1, **body}, timeout=SUBMIT_TIMEOUT_S
    )
    submit_times_s.append(time.monotonic() - began)
    assert response.status_code == 202, response.text
    return int(response.json()["id"])


def _status(http: httpx.Client, campaign_id: int) -> dict[str, Any]:
    response = http.get(f"{API}/campaigns/{campaign_id}")
    assert response.status_code == 200, response.text
    body: dict[str, Any] = response.json()
    return body


def _reads(http: httpx.Client, campaign_id: int) -> list[str]:
    """The mix: a third dataset reads, a third result reads, a third plots."""
    regions = http.get(f"{API}/regions").json()["items"]
    region = next(r for r in regions if r["name"] == "A")
    number = http.get(f"{API}/regions/{region['id']}/versions").json()["items"][0]["number"]
    version = f"{API}/regions/{region['id']}/versions/{number}"
    campaign = f"{API}/campaigns/{campaign_id}"
    paths = [
        f"{API}/regions",
        version,
        f"{version}/export",
        campaign,
        f"{campaign}/results",
        f"{campaign}/simulations?limit=20",
        f"{campaign}/plots/quantile",
        f"{campaign}/plots/contributions",
        f"{campaign}/plots/convergence",
    ]
    for path in paths:  # every read works before it is timed
        response = http.get(path)
        assert response.status_code == 200, (path, response.status_code, response.text)
    return paths


def _service_times(http: httpx.Client, paths: list[str], repeats: int = 5) -> dict[str, float]:
    """Median time of each read alone (closed loop, one at a time), ms: the API's capacity."""
    times = {}
    for path in paths:
        samples = []
        for _ in range(repeats):
            began = time.perf_counter()
            http.get(path)
            samples.append((time.perf_counter() - began) * 1000.0)
        times[path] = sorted(samples)[repeats // 2]
    return times


Connection = tuple[asyncio.StreamReader, asyncio.StreamWriter]


class Connections:
    """Keep-alive connections to the API, one request at a time on each.

    A request takes a free connection or, when none is free, opens another, so no request ever
    waits in the client for a connection: an HTTP client library's pool would queue hundreds
    of pending requests behind its limit (httpx's does so at a CPU cost that grows with the
    queue), turning a slow server into a slow client. Kept alive because the API's clients
    (other systems, the dashboard) keep theirs: a connection per request would add a TCP
    handshake and an accept to every read, which is not what they see. Plain asyncio streams:
    the generator must cost far less than the server.
    """

    def __init__(self, host: str, port: int) -> None:
        self.host, self.port = host, port
        self.free: list[Connection] = []
        self.opened = 0

    async def _open(self) -> Connection:
        self.opened += 1
        return await asyncio.open_connection(self.host, self.port)

    async def get(self, request: bytes) -> tuple[int, float | None]:
        """Send one prepared request; return its status and ``Server-Timing`` (ms), if sent."""
        reused = bool(self.free)
        connection = self.free.pop() if reused else await self._open()
        try:
            answer = await self._exchange(connection, request)
        except OSError:
            connection[1].close()
            if not reused:
                raise
            # The server closes a connection idle for its keep-alive timeout (uvicorn: 5 s);
            # a GET is safe to send again, once, on a new one.
            connection = await self._open()
            try:
                answer = await self._exchange(connection, request)
            except BaseException:
                connection[1].close()
                raise
        except BaseException:  # a timeout cancels mid-response: the connection is unusable
            connection[1].close()
            raise
        status, server_ms, keep = answer
        if keep:
            self.free.append(connection)
        else:
            connection[1].close()
        return status, server_ms

    @staticmethod
    async def _exchange(connection: Connection, request: bytes) -> tuple[int, float | None, bool]:
        try:
            return await Connections._read_answer(connection, request)
        except asyncio.IncompleteReadError as exc:
            raise ConnectionError(f"connection closed mid-response: {exc}") from exc

    @staticmethod
    async def _read_answer(
        connection: Connection, request: bytes
    ) -> tuple[int, float | None, bool]:
        reader, writer = connection
        writer.write(request)
        await writer.drain()
        status_line = await reader.readline()
        parts = status_line.split()
        if len(parts) < 2 or not parts[1].isdigit():
            raise ConnectionError(f"no HTTP status line: {status_line[:80]!r}")
        headers: dict[bytes, bytes] = {}
        while (line := await reader.readline()) not in (b"\r\n", b""):
            name, _, value = line.partition(b":")
            headers[name.strip().lower()] = value.strip()
        if b"content-length" in headers:
            await reader.readexactly(int(headers[b"content-length"]))
        elif headers.get(b"transfer-encoding", b"").lower() == b"chunked":
            while size := int((await reader.readline()).split(b";")[0], 16):
                await reader.readexactly(size + 2)  # the chunk and its CRLF
            while await reader.readline() not in (b"\r\n", b""):  # trailers
                pass
        else:  # delimited by the end of the connection
            while await reader.read(1 << 16):
                pass
            headers[b"connection"] = b"close"
        timing = headers.get(b"server-timing")
        server_ms = float(timing.removeprefix(b"app;dur=").decode()) if timing else None
        return int(parts[1]), server_ms, headers.get(b"connection", b"").lower() != b"close"

    def close(self) -> None:
        """Close the idle connections."""
        for _, writer in self.free:
            writer.close()
        self.free.clear()


async def _open_loop(service: Service, paths: list[str], name: str, rate: float) -> Window:
    window = Window(name)
    total = int(rate * SECONDS)
    url = httpx.URL(service.base_url)
    host, port = str(url.host), int(url.port or 80)
    auth = "".join(f"{k}: {v}\r\n" for k, v in service.headers.items())
    prepared = {
        path: (f"GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\n{auth}\r\n").encode()
        for path in paths
    }

    connections = Connections(host, port)

    async def one(path: str, due: float) -> None:
        try:
            status, server_ms = await asyncio.wait_for(
                connections.get(prepared[path]), REQUEST_TIMEOUT_S
            )
        except (OSError, TimeoutError) as exc:
            window.errors[type(exc).__name__] += 1
            return
        elapsed_ms = (time.perf_counter() - due) * 1000.0
        if status != 200:
            window.errors[f"{status} {path}"] += 1
        else:
            window.latencies_ms.append(elapsed_ms)
            window.by_path.setdefault(path, []).append(elapsed_ms)
            if server_ms is not None:
                window.server_ms.append(server_ms)

    tasks = []
    # This process holds every test module: a full collection of its objects takes ~100 ms
    # here, which would stall the generator. What exists now is kept out of collections for
    # the window; the window's own garbage is still collected as usual.
    gc.collect()
    gc.freeze()
    try:
        start = time.perf_counter() + 0.1
        for i in range(total):
            due = start + i / rate
            delay = due - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            window.late_ms.append((time.perf_counter() - due) * 1000.0)
            tasks.append(asyncio.create_task(one(paths[i % len(paths)], due)))
        window.sent = len(tasks)
        await asyncio.gather(*tasks)
    finally:
        gc.unfreeze()
        connections.close()
    window.connections = connections.opened
    return window


def _drain(http: httpx.Client, paths: list[str]) -> None:
    """Wait until a read is quick again: requests the client gave up on may still be queued in
    the server after an overloaded window, and would be counted against the next one."""

    def quick() -> bool:
        began = time.perf_counter()
        try:
            http.get(paths[0], timeout=REQUEST_TIMEOUT_S)
        except httpx.HTTPError:
            return False
        return time.perf_counter() - began < 0.5

    wait_for("the API to drain its queue", quick, 180, 1.0)


def _cores() -> int:
    return len(os.sched_getaffinity(0))


def _samples(body: dict[str, Any]) -> float:
    return float(
        body["simulations_per_situation"] * SITUATIONS * body["profile_length_km"] * 1000 / 0.05
    )


def test_reads_under_load_idle_and_busy(service: Service) -> None:
    with httpx.Client(base_url=service.base_url, headers=service.headers, timeout=30) as http:
        began = time.monotonic()
        probe = _campaign(http, PROBE)
        wait_for(
            "the probe campaign",
            lambda: _status(http, probe)["status"] in ("succeeded", "failed", "cancelled"),
            180,
            0.2,
        )
        probe_s = time.monotonic() - began
        assert _status(http, probe)["status"] == "succeeded", service.logs()
        paths = _reads(http, probe)
        alone = _service_times(http, paths)
        per_process = 1000.0 * len(alone) / sum(alone.values())
        capacity = per_process * min(API_PROCESSES, _cores())
        rate = float(FIXED_RATE) if FIXED_RATE else min(MAX_RATE, LOAD_FRACTION * capacity)
        rate = max(1.0, round(rate))
        why = (
            "set by ROADLOAD_LOAD_RATE"
            if FIXED_RATE
            else "the issue's example rate"
            if rate >= MAX_RATE
            else f"lowered to {LOAD_FRACTION:.0%} of the capacity on this machine"
        )

        idle = run_coroutine(_open_loop(service, paths, "idle", rate))
        print(idle.line(), flush=True)
        _drain(http, paths)

        # The busy campaign: many short chunks rather than a few long ones. Each chunk is sized
        # for about CHUNK_S at the probe's throughput, which underestimates the workers (the
        # probe is mostly fixed costs: one CI run finished a campaign sized for 6 windows
        # within one), so the cancel at the end takes effect within a chunk; the chunk count
        # covers BUSY_MARGIN windows (plus start-up) on both pool processes at that rate.
        per_s = _samples(PROBE) / probe_s
        n = 1000
        chunk = max(1, math.ceil(n / (2 * BUSY_MARGIN * (SECONDS + 10) / CHUNK_S)))
        per_km = _samples({"simulations_per_situation": chunk, "profile_length_km": 1.0})
        length_km = max(0.5, round(per_s * CHUNK_S / per_km, 1))
        body = {
            "simulations_per_situation": n,
            "profile_length_km": length_km,
            "virtual_customers": 500,
            "bootstrap_replicates": 100,
            "chunk_size": chunk,
        }
        busy_id = _campaign(http, body)
        wait_for(
            "the busy campaign to run",
            lambda: _status(http, busy_id)["status"] == "running",
            60,
            0.1,
        )
        busy = run_coroutine(_open_loop(service, paths, "busy", rate))
        after = _status(http, busy_id)
        http.post(f"{API}/campaigns/{busy_id}/cancel")

    ratio = busy.quantile(0.95) / idle.quantile(0.95)
    report = [
        f"open-loop load: {rate:g} requests/s ({why}) for {SECONDS:g} s, {len(paths)} read "
        f"paths, embedded setup, {API_PROCESSES} API processes, worker concurrency 2; probe "
        f"campaign {probe_s:.1f} s; busy "
        f"campaign N={n}, L={length_km:g} km, chunks of {chunk} ({after['status']} at "
        f"{after['progress']:.0%} when the window ended); submissions took "
        + ", ".join(f"{t:.1f} s" for t in submit_times_s),
        "alone: " + ", ".join(f"{p.removeprefix(API)} {ms:.1f} ms" for p, ms in alone.items()),
        f"mean service time alone {sum(alone.values()) / len(alone):.1f} ms: one API "
        f"process serves about {per_process:.0f} requests/s of this mix, "
        f"{min(API_PROCESSES, _cores())} on their own cores about {capacity:.0f}",
        idle.line(),
        f"       slowest p95: {idle.slowest()}",
        busy.line(),
        f"       slowest p95: {busy.slowest()}",
        f"p95 busy / idle: {ratio:.2f}",
    ]
    print("\n".join(report))
    context = (
        f"embedded, {API_PROCESSES} API processes, {rate:g}/s × {SECONDS:g} s "
        f"(capacity {capacity:.0f}/s)"
    )
    for window in (idle, busy):
        for q in (50, 95, 99):
            record(
                f"load p{q} {window.name}",
                round(window.quantile(q / 100), 1),
                unit="ms",
                context=context,
                combine="max",
            )
        record(f"load errors {window.name}", sum(window.errors.values()), context=context)
        # What of the tail is the service's own time, and how often the machine stalled the
        # generator itself (the requests due in a stall are late before they are sent).
        record(
            f"load service p95 {window.name}",
            round(window.quantile(0.95, window.server_ms), 1),
            unit="ms",
            context=context,
            combine="max",
        )
        record(
            f"load generator late > 20 ms {window.name}",
            sum(late > 20 for late in window.late_ms),
            context=context,
        )
    record("load p95 busy / idle", round(ratio, 2), context=context, combine="max")

    assert idle.sent == busy.sent == int(rate * SECONDS)
    assert not idle.errors and not busy.errors, "\n".join(report) + "\n" + service.logs()
    for window in (idle, busy):  # every answer said how long the service took
        assert len(window.server_ms) == len(window.latencies_ms), window.name
    # The busy window must have been busy throughout: the campaign outlasted it.
    assert after["status"] == "running" and after["progress"] < 1, (after, report)
