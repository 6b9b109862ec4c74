"""Hostile uploads against a real API process: refused fast, cheaply, and never half-stored.

A real ``roadload api`` (one process, so its memory is the one measured) on an embedded SQLite
setup receives the uploads issue 10 reproduced: an MDF4 file whose data group links to itself
(asammdf looped on it forever), a small DZ-compressed MDF4 file with 300 channels (6 s and
+363 MB before its 422), a CSV over the sample limit (22 M samples in 44 MB: 17.6 s and
+1.26 GB) and a 512 MB upload, streamed from a generator. Each must be answered with a 4xx
within `ANSWER_S`, while ``/healthz``, polled throughout, answers within `HEALTHZ_S`, the API
process's resident memory (``VmRSS`` sampled, ``VmHWM`` after a reset) grows by less than
`GROWTH_MB`, and nothing is stored (no row, no file). Finally the server is sent SIGTERM while
an upload is being parsed and must exit with status 0 within `STOP_S`, its parser gone too.

Figures: "peak API memory per hostile request" (MB above the baseline, the largest) and
"hostile uploads refused" (a count).
"""

from __future__ import annotations

import io
import signal
import struct
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from tests.e2e.conftest import (
    ADMIN_PASSWORD,
    Process,
    api_process,
    free_port,
    seeded_embedded_env,
    wait_api,
    wait_for,
)

from .figures import record

pytestmark = pytest.mark.slow

API = "/api/v1"
ANSWER_S = 20.0
HEALTHZ_S = 1.0
GROWTH_MB = 300.0
STOP_S = 10.0
UPLOAD_CAP = 512 * 1024 * 1024
"""The default ``max_upload_bytes``: the 512 MB upload is exactly at the cap, so it is received
in full and refused by what it holds, the most the API has to do for one."""


@dataclass
class Server:
    base: str
    headers: dict[str, str]
    api: Process
    data: Path

    @property
    def pid(self) -> int:
        return self.api.process.pid


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """``roadload api`` (one process, the default) on a fresh embedded database, as admin.

    Every ``ROADLOAD_*`` limit is left at its default: the defaults are what is tested.
    """
    root = tmp_path_factory.mktemp("hostile")
    env = seeded_embedded_env(
        root, ROADLOAD_LOGIN_RATE_PER_MINUTE="0", ROADLOAD_SUBMIT_RATE_PER_MINUTE="0"
    )
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    api = api_process(env, port, root / "api.log")
    try:
        wait_api(api, base)
        form = {"username": "admin", "password": ADMIN_PASSWORD}
        token = httpx.post(f"{base}{API}/auth/token", data=form, timeout=30)
        assert token.status_code == 200, token.text
        headers = {"Authorization": f"Bearer {token.json()['access_token']}"}
        yield Server(base, headers, api, Path(env["ROADLOAD_DATA_DIR"]))
    finally:
        api.stop()


# -- measuring ---------------------------------------------------------------------------------
def _status_kb(pid: int, key: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    raise AssertionError(f"no {key} for process {pid}")


@dataclass
class Watch:
    """Samples the API's memory and polls ``/healthz`` while a request runs."""

    server: Server
    baseline_kb: int = 0
    peak_kb: int = 0
    healthz_s: list[float] = field(default_factory=list)
    healthz_errors: list[str] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)

    def __enter__(self) -> Watch:
        pid = self.server.pid
        try:
            # "5" resets the peak resident set (VmHWM) of a process we own (proc(5)).
            Path(f"/proc/{pid}/clear_refs").write_text("5")
        except OSError:
            pass
        self.baseline_kb = _status_kb(pid, "VmRSS")
        self.peak_kb = self.baseline_kb
        self._threads = [
            threading.Thread(target=self._sample, daemon=True),
            threading.Thread(target=self._poll, daemon=True),
        ]
        for thread in self._threads:
            thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(10)
        self.peak_kb = max(self.peak_kb, _status_kb(self.server.pid, "VmHWM"))

    def _sample(self) -> None:
        while not self._stop.is_set():
            self.peak_kb = max(self.peak_kb, _status_kb(self.server.pid, "VmRSS"))
            time.sleep(0.01)

    def _poll(self) -> None:
        with httpx.Client(base_url=self.server.base, timeout=10) as http:
            while not self._stop.is_set():
                began = time.monotonic()
                try:
                    response = http.get("/healthz")
                    if response.status_code != 200:
                        self.healthz_errors.append(f"status {response.status_code}")
                except httpx.HTTPError as exc:
                    self.healthz_errors.append(repr(exc))
                self.healthz_s.append(time.monotonic() - began)
                time.sleep(0.1)

    @property
    def growth_mb(self) -> float:
        return (self.peak_kb - self.baseline_kb) / 1024


BOUNDARY = "hostile" + uuid.uuid4().hex


def _multipart(name: str, chunks: Iterable[bytes], metadata: str = "{}") -> Iterator[bytes]:
    """A multipart body streamed from ``chunks``: nothing but the current chunk in memory."""
    yield (
        f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="metadata"\r\n\r\n{metadata}\r\n'
        f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="file"; filename="{name}"\r\n'
        "Content-Type: application/octet-stream\r\n\r\n"
    ).encode()
    yield from chunks
    yield f"\r\n--{BOUNDARY}--\r\n".encode()


def _length(name: str, size: int, metadata: str = "{}") -> int:
    return sum(len(part) for part in _multipart(name, [], metadata)) + size


def _stored(server: Server) -> tuple[int, list[str]]:
    listing = httpx.get(f"{server.base}{API}/measurements", headers=server.headers, timeout=30)
    assert listing.status_code == 200, listing.text
    directory = server.data / "measurements"
    files = sorted(p.name for p in directory.iterdir()) if directory.is_dir() else []
    return int(listing.json()["total"]), files


def _hostile(
    server: Server,
    case: str,
    name: str,
    chunks: Callable[[], Iterable[bytes]],
    size: int,
    *,
    expected: tuple[int, ...],
    detail: str,
    metadata: str = "{}",
) -> None:
    before = _stored(server)
    headers = {
        **server.headers,
        "Content-Type": f"multipart/form-data; boundary={BOUNDARY}",
        "Content-Length": str(_length(name, size, metadata)),
    }
    with Watch(server) as watch:
        began = time.monotonic()
        response = httpx.post(
            f"{server.base}{API}/measurements",
            content=_multipart(name, chunks(), metadata),
            headers=headers,
            timeout=httpx.Timeout(ANSWER_S * 3, connect=10),
        )
        elapsed = time.monotonic() - began
        time.sleep(0.3)  # a last healthz poll and memory sample after the answer
    print(
        f"{case}: {response.status_code} in {elapsed:.2f} s, API +{watch.growth_mb:.1f} MB, "
        f"healthz max {max(watch.healthz_s, default=0) * 1000:.0f} ms"
    )
    record(
        "peak API memory per hostile request",
        round(watch.growth_mb, 1),
        unit="MB",
        context=case,
        combine="max",
    )
    assert response.status_code in expected, (response.status_code, response.text[:500])
    assert response.headers["content-type"].startswith("application/problem+json")
    assert detail in response.json()["detail"], response.json()
    record("hostile uploads refused", 1, context=case)
    assert elapsed < ANSWER_S, f"{case}: answered after {elapsed:.1f} s"
    assert not watch.healthz_errors, watch.healthz_errors
    assert watch.healthz_s and max(watch.healthz_s) < HEALTHZ_S, max(watch.healthz_s)
    assert watch.growth_mb < GROWTH_MB, f"{case}: the API grew by {watch.growth_mb:.0f} MB"
    assert _stored(server) == before, "a refused upload left a row or a file"


# -- the files -------------------------------------------------------------------------------
def _mdf_bytes(channels: int, samples: int, compression: int) -> bytes:
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    t = np.arange(samples) / 100.0
    mdf.append([Signal(np.zeros(samples), t, name=f"c{k}", unit="m") for k in range(channels)])
    buf = io.BytesIO()
    mdf.save(buf, compression=compression)
    return buf.getvalue()


def self_linked_mdf4() -> bytes:
    """A valid small MDF4 file whose (only) data group names itself as the next one."""
    data = bytearray(_mdf_bytes(4, 1000, 0))
    dg = struct.unpack_from("<Q", data, 64 + 24)[0]  # hd_dg_first
    assert data[dg : dg + 4] == b"##DG"
    struct.pack_into("<Q", data, dg + 24, dg)  # dg_dg_next -> itself
    return bytes(data)


def test_self_linked_mdf4_is_refused(server: Server) -> None:
    content = self_linked_mdf4()
    assert len(content) < 64 * 1024
    _hostile(
        server,
        "self-linked MDF4",
        "loop.mf4",
        lambda: [content],
        len(content),
        expected=(422,),
        detail="links back to the ##DG block",
    )


def test_dz_bomb_is_refused(server: Server) -> None:
    content = _mdf_bytes(300, 20_000, compression=2)  # 48 MB of samples, DZ-compressed
    assert len(content) < 1024 * 1024, len(content)
    _hostile(
        server,
        "DZ-compressed MDF4, 300 channels",
        "bomb.mf4",
        lambda: [content],
        len(content),
        expected=(422,),
        detail="300 channels",
    )


def test_csv_over_the_sample_limit_is_refused(server: Server) -> None:
    rows = 22_000_000  # the 44 MB file of 22 M samples
    size = 2 * rows + len("z\n")

    def chunks() -> Iterator[bytes]:
        yield b"z\n"
        block = b"1\n" * (1 << 20)
        for _ in range(rows // (1 << 20)):
            yield block
        yield b"1\n" * (rows % (1 << 20))

    _hostile(
        server,
        "CSV of 22 M samples",
        "long.csv",
        chunks,
        size,
        expected=(422,),
        detail="more than 20000000 samples",
        metadata='{"sample_rate_hz": 100}',
    )


def test_512_mb_upload_is_refused(server: Server) -> None:
    head = b"time_s,a\n"
    block = b"1,2\n" * (1 << 18)  # 1 MiB, yielded again and again: never 512 MB in memory

    def chunks() -> Iterator[bytes]:
        yield head
        sent = len(head)
        while sent + len(block) <= UPLOAD_CAP:
            yield block
            sent += len(block)
        yield b"1" * (UPLOAD_CAP - sent)

    _hostile(
        server,
        "512 MB CSV",
        "huge.csv",
        chunks,
        UPLOAD_CAP,
        expected=(413, 422),
        detail="samples",
    )


def test_a_normal_upload_still_works(server: Server) -> None:
    body = b"time_s,speed_kmh,travel\ns,km/h,mm\n" + b"".join(
        b"%d.%03d,50,%d\n" % (k // 500, (k % 500) * 2, k % 7) for k in range(5000)
    )
    times = []
    for _ in range(5):
        began = time.monotonic()
        response = httpx.post(
            f"{server.base}{API}/measurements",
            files={"file": ("drive.csv", body, "text/csv")},
            data={"metadata": "{}"},
            headers=server.headers,
            timeout=60,
        )
        times.append(time.monotonic() - began)
        assert response.status_code == 201, response.text
        assert response.json()["detected"]["n_samples"] == 5000
        deleted = httpx.delete(
            f"{server.base}{API}/measurements/{response.json()['id']}",
            headers=server.headers,
            timeout=30,
        )
        assert deleted.status_code == 204
    print(f"small upload (5000 rows): {[round(t * 1000) for t in times]} ms")


def _parser_children(pid: int) -> list[int]:
    children: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            children += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue
    out = []
    for child in children:
        try:
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
        except OSError:
            continue
        if b"roadload_service.measurements.sandbox" in cmdline:
            out.append(child)
    return out


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_sigterm_during_a_parse_stops_the_server_cleanly(server: Server) -> None:
    # Passes every up-front check, then takes the CSV reader many seconds.
    rows = 3_000_000
    content = b"time_s,a,b,c\n" + b"".join(
        b"%d.%02d,0.5,1.5,2.5\n" % divmod(k, 100) for k in range(rows)
    )
    answer: dict[str, Any] = {}

    def upload() -> None:
        try:
            answer["response"] = httpx.post(
                f"{server.base}{API}/measurements",
                files={"file": ("slow.csv", content, "text/csv")},
                data={"metadata": "{}"},
                headers=server.headers,
                timeout=60,
            )
        except httpx.HTTPError as exc:
            answer["error"] = exc

    thread = threading.Thread(target=upload, daemon=True)
    thread.start()

    def received() -> bool:
        # The upload is complete on disk (under its temporary name): the parse is next.
        directory = server.data / "measurements"
        return directory.is_dir() and any(
            p.name.startswith(".upload-") and p.stat().st_size == len(content)
            for p in directory.iterdir()
        )

    wait_for("the upload to be received", received, 60, interval_s=0.02)
    time.sleep(0.5)  # well into the parse, which takes the reader seconds
    assert "response" not in answer, "the parse ended before the server was stopped"
    every_child = _parser_children(server.pid)
    began = time.monotonic()
    server.api.process.send_signal(signal.SIGTERM)
    code = server.api.process.wait(timeout=STOP_S * 3)
    stopped = time.monotonic() - began
    thread.join(30)
    print(f"SIGTERM during a parse: exit {code} after {stopped:.2f} s; upload: {answer}")
    assert code == 0, server.api.tail()
    assert stopped < STOP_S, f"stopping took {stopped:.1f} s"
    assert every_child
    for child in every_child:
        wait_for(f"parser {child} to end", lambda c=child: not _running(c), 10)
    response = answer.get("response")
    assert response is not None, answer
    assert response.status_code == 503, response.text
    assert "the server is stopping" in response.json()["detail"]
    assert not any((server.data / "measurements").iterdir()), "the upload was half-stored"
