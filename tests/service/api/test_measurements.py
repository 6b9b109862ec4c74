from __future__ import annotations

import asyncio
import hashlib
import io
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from sqlalchemy import Engine, func, select
from sqlalchemy.orm import Session

from roadload_service.app import create_app
from roadload_service.measurements.models import Measurement
from roadload_service.settings import Settings
from tests.asyncio_support import run_coroutine

from .conftest import Actor, StrictClient, assert_problem

BASE = "/api/v1/measurements"
LIMIT = 4096


def _csv(rows: int = 40, size: int | None = None, column: str = "z") -> bytes:
    """A readable recording (uploads are parsed), padded with a comment line to ``size``."""
    body = f"t,{column}\n".encode() + b"".join(f"{k / 100:.2f},0.1\n".encode() for k in range(rows))
    if size is not None:
        assert size >= len(body) + 2
        body += b"#" + b"p" * (size - len(body) - 2) + b"\n"
    return body


def _mdf4() -> bytes:
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    t = np.arange(0.0, 1.0, 0.01)
    mdf.append([Signal(np.sin(t), t, name="acc_body", unit="m/s^2")])
    buf = io.BytesIO()
    mdf.save(buf)
    return buf.getvalue()


@pytest.fixture(scope="module")
def small_app(settings: Settings, engine: Engine) -> FastAPI:
    # Same database and data directory, a small upload cap.
    return create_app(settings.model_copy(update={"max_upload_bytes": LIMIT}), engine=engine)


@pytest.fixture
def small(small_app: FastAPI) -> Iterator[StrictClient]:
    with StrictClient(small_app) as client:
        yield client


def _files(settings: Settings) -> set[Path]:
    directory = settings.data_dir / "measurements"
    return set(directory.iterdir()) if directory.exists() else set()


def _rows(engine: Engine) -> int:
    with Session(engine) as session:
        return session.scalar(select(func.count()).select_from(Measurement)) or 0


def _upload(
    client: StrictClient,
    actor: Actor,
    content: bytes | None = None,
    name: str = "drive.csv",
    metadata: dict[str, Any] | None = None,
    **kwargs: Any,
) -> Any:
    meta = json.dumps(metadata if metadata is not None else {"region": "A", "road_type": "city"})
    return client.post(
        BASE,
        files={"file": (name, _csv() if content is None else content, "application/octet-stream")},
        data={"metadata": meta},
        **{"headers": actor.headers, **kwargs},
    )


def test_upload_list_get_delete(
    client: StrictClient, engine: Engine, settings: Settings, engineer: Actor, viewer: Actor
) -> None:
    content = _csv(100)
    response = _upload(client, engineer, content, metadata={"region": "A", "notes": "test"})
    assert response.status_code == 201, response.text
    body = response.json()
    assert response.headers["location"] == f"{BASE}/{body['id']}"
    assert body["sha256"] == hashlib.sha256(content).hexdigest()
    assert body["size_bytes"] == len(content) and body["format"] == "csv"
    assert body["notes"] == "test" and body["owner_id"] == engineer.id
    assert "stored_path" not in body
    with Session(engine) as session:
        row = session.get(Measurement, body["id"])
        assert row is not None
        stored = settings.data_dir / row.stored_path
    assert stored.read_bytes() == content
    assert client.get(f"{BASE}/{body['id']}", headers=viewer.headers).json() == body
    listing = client.get(f"{BASE}?owner_id={engineer.id}", headers=viewer.headers).json()
    assert [m["id"] for m in listing["items"]] == [body["id"]]
    assert client.delete(f"{BASE}/{body['id']}", headers=engineer.headers).status_code == 204
    assert not stored.exists()
    assert_problem(client.get(f"{BASE}/{body['id']}", headers=viewer.headers), 404)


def test_mdf_extension_and_format(client: StrictClient, engineer: Actor) -> None:
    response = _upload(client, engineer, _mdf4(), name="run.MF4", metadata={})
    assert response.status_code == 201, response.text
    assert response.json()["format"] == "mdf" and response.json()["region_id"] is None


def test_bad_extension_and_metadata_are_422_and_store_nothing(
    client: StrictClient, engine: Engine, settings: Settings, engineer: Actor
) -> None:
    files, rows = _files(settings), _rows(engine)
    assert_problem(_upload(client, engineer, name="drive.exe"), 422, "unknown extension")
    assert_problem(_upload(client, engineer, name="noext"), 422, "extension")
    response = _upload(client, engineer, metadata={"road_type": "moon"})
    assert_problem(response, 422, "metadata.road_type")
    assert_problem(_upload(client, engineer, metadata={"region": "nowhere"}), 422, "no region")
    response = client.post(
        BASE, data={"metadata": "{}"}, files={"other": ("a.csv", b"x")}, headers=engineer.headers
    )
    assert_problem(response, 422, "file is required")
    response = client.post(BASE, json={"file": "x"}, headers=engineer.headers)
    assert_problem(response, 415, "multipart")
    assert _files(settings) == files and _rows(engine) == rows


def test_upload_cap_with_content_length(
    small: StrictClient, engine: Engine, settings: Settings, engineer: Actor
) -> None:
    files, rows = _files(settings), _rows(engine)
    ok = _upload(small, engineer, _csv(size=LIMIT))
    assert ok.status_code == 201, ok.text
    files, rows = _files(settings), _rows(engine)
    assert_problem(_upload(small, engineer, b"x" * (LIMIT + 1)), 413, str(LIMIT))
    # Announced far too large: refused before reading.
    huge = _upload(
        small, engineer, b"x" * 10, headers={**engineer.headers, "Content-Length": str(10**9)}
    )
    assert_problem(huge, 413)
    assert _files(settings) == files and _rows(engine) == rows


def test_upload_cap_without_content_length(
    small: StrictClient, engine: Engine, settings: Settings, engineer: Actor
) -> None:
    files, rows = _files(settings), _rows(engine)
    boundary = "XBOUNDARYX"

    def chunked(size: int) -> Iterator[bytes]:
        yield (
            f'--{boundary}\r\nContent-Disposition: form-data; name="file"; '
            f'filename="big.csv"\r\n\r\n'
        ).encode()
        content = _csv(size=size)
        for a in range(0, size, 512):
            yield content[a : a + 512]
        yield f"\r\n--{boundary}--\r\n".encode()

    headers = {**engineer.headers, "Content-Type": f"multipart/form-data; boundary={boundary}"}
    response = small.post(BASE, content=chunked(LIMIT * 4), headers=headers)
    assert "content-length" not in {k.lower() for k in response.request.headers}
    assert response.request.headers.get("transfer-encoding") == "chunked"
    assert_problem(response, 413)
    assert _files(settings) == files and _rows(engine) == rows
    # The same chunked framing under the cap is stored.
    response = small.post(BASE, content=chunked(1024), headers=headers)
    assert response.status_code == 201, response.text
    assert response.json()["size_bytes"] == 1024


def test_truncated_body_stores_nothing(
    client: StrictClient, engine: Engine, settings: Settings, engineer: Actor
) -> None:
    files, rows = _files(settings), _rows(engine)
    boundary = "B0UND"
    body = (
        f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="a.csv"'
        "\r\n\r\n1,2,3\n4,5,6"
    ).encode()
    headers = {**engineer.headers, "Content-Type": f"multipart/form-data; boundary={boundary}"}
    assert_problem(client.post(BASE, content=body, headers=headers), 422, "ended before")
    assert _files(settings) == files and _rows(engine) == rows


def test_aborted_upload_stores_nothing(
    app: FastAPI, engine: Engine, settings: Settings, engineer: Actor
) -> None:
    files, rows = _files(settings), _rows(engine)
    boundary = "ABORT"
    head = (
        f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="a.csv"\r\n\r\n'
    ).encode()
    messages: list[dict[str, Any]] = [
        {"type": "http.request", "body": head, "more_body": True},
        {"type": "http.request", "body": b"z" * 10_000, "more_body": True},
        {"type": "http.disconnect"},
    ]
    sent: list[dict[str, Any]] = []
    seen_partial: list[bool] = []

    async def receive() -> dict[str, Any]:
        if len(messages) == 1:
            # Before the disconnect, the partial file exists only under a temporary name.
            partial = _files(settings) - files
            seen_partial.append(all(p.name.startswith(".upload-") for p in partial))
            await asyncio.sleep(0)
        return messages.pop(0) if messages else {"type": "http.disconnect"}

    async def send(message: dict[str, Any]) -> None:
        sent.append(message)

    token = engineer.headers["Authorization"].encode()
    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "POST",
        "scheme": "http",
        "path": BASE,
        "raw_path": BASE.encode(),
        "root_path": "",
        "query_string": b"",
        "headers": [
            (b"host", b"testserver"),
            (b"authorization", token),
            (b"content-type", f"multipart/form-data; boundary={boundary}".encode()),
        ],
        "client": ("127.0.0.1", 1234),
        "server": ("testserver", 80),
        "state": {},
    }
    run_coroutine(app(scope, receive, send))
    assert seen_partial == [True]
    assert _files(settings) == files and _rows(engine) == rows
    start = next(m for m in sent if m["type"] == "http.response.start")
    assert start["status"] == 400


def test_measurement_ownership(
    client: StrictClient, engineer: Actor, other_engineer: Actor, admin: Actor, viewer: Actor
) -> None:
    response = _upload(client, engineer)
    url = f"{BASE}/{response.json()['id']}"
    assert_problem(client.delete(url, headers=other_engineer.headers), 403, "owner")
    assert_problem(client.delete(url, headers=viewer.headers), 403)
    assert_problem(_upload(client, viewer), 403)
    assert client.delete(url, headers=admin.headers).status_code == 204


def test_idempotent_upload_replays_without_a_second_file(
    client: StrictClient, engine: Engine, settings: Settings, engineer: Actor
) -> None:
    headers = {**engineer.headers, "Idempotency-Key": "upload-1"}
    first = _upload(client, engineer, _csv(), headers=headers)
    files, rows = _files(settings), _rows(engine)
    second = _upload(client, engineer, _csv(), headers=headers)
    assert second.status_code == 201 and second.json() == first.json()
    assert second.headers["location"] == first.headers["location"]
    assert _files(settings) == files and _rows(engine) == rows
    other = _upload(client, engineer, _csv(column="other"), headers=headers)
    assert_problem(other, 422, "different")
    assert _files(settings) == files


def _limited(settings: Settings, engine: Engine, **update: Any) -> StrictClient:
    return StrictClient(create_app(settings.model_copy(update=update), engine=engine))


def test_a_parser_over_its_limits_is_refused_and_stores_nothing(
    settings: Settings, engine: Engine, engineer: Actor
) -> None:
    files, rows = _files(settings), _rows(engine)
    slow = _csv(300_000)  # a second or more of the CSV reader, in the parser process
    with _limited(settings, engine, parse_timeout_s=0.2) as client:
        problem = assert_problem(_upload(client, engineer, slow), 422, "took longer than 0.2 s")
        assert problem["title"] == "Measurement too slow to read" and problem["limit"] == 0.2
    # Less address space than the parser's interpreter already maps: nothing more fits.
    with _limited(settings, engine, parse_memory_bytes=256 * 1024**2) as client:
        problem = assert_problem(_upload(client, engineer), 413, "ROADLOAD_PARSE_MEMORY_BYTES")
        assert problem["limit"] == 256 * 1024**2
    assert _files(settings) == files and _rows(engine) == rows


def test_self_linked_mdf4_is_422_naming_the_cycle(
    client: StrictClient, engine: Engine, settings: Settings, engineer: Actor
) -> None:
    import struct

    data = bytearray(_mdf4())
    dg = struct.unpack_from("<Q", data, 64 + 24)[0]
    struct.pack_into("<Q", data, dg + 24, dg)  # the data group is its own next one
    files, rows = _files(settings), _rows(engine)
    response = _upload(client, engineer, bytes(data), name="loop.mf4", metadata={})
    problem = assert_problem(response, 422, "loop.mf4: corrupt MDF4 file: the data group chain")
    assert "link cycle" in problem["detail"]
    assert _files(settings) == files and _rows(engine) == rows
