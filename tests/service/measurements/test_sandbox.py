"""The bounded parser processes: answers, limits, deaths, a busy pool, a stopping server."""

from __future__ import annotations

import asyncio
import os
from pathlib import Path
from typing import Any

import pytest

from roadload_service.measurements import parsing, sandbox
from roadload_service.measurements.sandbox import ParseLimits, ParseRefusedError
from tests.asyncio_support import run_coroutine

OPTIONS: dict[str, Any] = {
    "delimiter": None,
    "decimal": None,
    "sample_rate_hz": None,
    "time_channel": None,
}
LIMITS = ParseLimits(
    timeout_s=60, memory_bytes=4 * 1024**3, max_samples=20_000_000, max_channels=256
)


def _csv(path: Path, rows: int) -> Path:
    with open(path, "w") as fh:
        fh.write("time_s,speed_kmh,travel\ns,km/h,mm\n")
        fh.writelines(f"{k / 500:.4f},50,{k % 7}\n" for k in range(rows))
    return path


def _parse(path: Path, limits: ParseLimits = LIMITS, file_format: str = "csv") -> dict[str, Any]:
    return run_coroutine(sandbox.get_pool().parse(path, file_format, OPTIONS, limits))


def _refused(path: Path, limits: ParseLimits, status: int, detail: str) -> ParseRefusedError:
    with pytest.raises(ParseRefusedError) as info:
        _parse(path, limits)
    assert info.value.status == status, info.value.detail
    assert detail in info.value.detail
    return info.value


def _children() -> list[tuple[int, str]]:
    """This process's parser children and their states (R, S, Z, ...)."""
    out = []
    for task in Path(f"/proc/{os.getpid()}/task").iterdir():
        try:
            pids = (task / "children").read_text().split()
        except OSError:
            continue
        for pid in pids:
            try:
                if b"measurements.sandbox" in Path(f"/proc/{pid}/cmdline").read_bytes():
                    state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
                    out.append((int(pid), state))
            except OSError:
                continue
    return out


def test_the_summary_is_the_in_process_readers(tmp_path: Path) -> None:
    path = _csv(tmp_path / "drive.csv", 2000)
    expected = parsing.read_file(path, "csv", OPTIONS).summary()
    # the child adds how it split the CSV (OPTIONS leave both to its guess)
    expected["csv"] = {"delimiter": ",", "decimal": ".", "guessed": ["delimiter", "decimal"]}
    assert _parse(path) == expected
    assert _parse(path) == expected  # the next warm child answers the same


def test_unreadable_file_is_the_readers_message(tmp_path: Path) -> None:
    path = tmp_path / "bad.csv"
    path.write_text("time_s,a\n0,1\n")
    _refused(path, LIMITS, 422, "upload: too short")


def test_counts_are_checked_before_decoding(tmp_path: Path) -> None:
    path = _csv(tmp_path / "drive.csv", 2000)
    few = ParseLimits(timeout_s=60, memory_bytes=4 * 1024**3, max_samples=100, max_channels=256)
    error = _refused(path, few, 422, "more than 100 samples (counted from the file before")
    assert error.extra == {"limit": 100}
    narrow = ParseLimits(timeout_s=60, memory_bytes=4 * 1024**3, max_samples=10**6, max_channels=1)
    error = _refused(path, narrow, 422, "has 2 channels")
    assert error.extra == {"limit": 1, "channels": 2}


def test_timeout_kills_the_parser(tmp_path: Path) -> None:
    path = _csv(tmp_path / "long.csv", 400_000)  # seconds of the CSV reader
    quick = ParseLimits(timeout_s=0.3, memory_bytes=4 * 1024**3, max_samples=10**7, max_channels=9)
    pool = sandbox.get_pool()
    _parse(_csv(tmp_path / "warm.csv", 100))  # leaves its child as the warm one
    warm = pool._spare
    assert warm is not None and warm.poll() is None
    _refused(path, quick, 422, "took longer than 0.3 s")
    # That child did the parse, and was killed and reaped.
    assert warm.wait(timeout=10) == -9
    assert warm.pid not in [pid for pid, _ in _children()]


def test_memory_limit_is_413(tmp_path: Path) -> None:
    path = _csv(tmp_path / "drive.csv", 50_000)
    # Less than the interpreter with numpy and asammdf already maps: every new allocation fails.
    small = ParseLimits(timeout_s=60, memory_bytes=256 * 1024**2, max_samples=10**7, max_channels=9)
    error = _refused(path, small, 413, "needs more than 268435456 bytes of memory")
    assert error.extra == {"limit": 256 * 1024**2}


def test_a_parser_that_dies_is_422(tmp_path: Path) -> None:
    _refused(tmp_path / "gone.csv", LIMITS, 422, "its parser ended with exit status 1")


@pytest.mark.slow  # a parse of seconds, on purpose
def test_a_busy_pool_answers_503(tmp_path: Path) -> None:
    slow = _csv(tmp_path / "long.csv", 400_000)
    fast = _csv(tmp_path / "drive.csv", 100)
    one = ParseLimits(timeout_s=5, memory_bytes=4 * 1024**3, max_samples=10**7, max_channels=9)
    impatient = ParseLimits(
        timeout_s=0.3, memory_bytes=4 * 1024**3, max_samples=10**7, max_channels=9, concurrency=1
    )
    pool = sandbox.get_pool()

    async def both() -> list[Any]:
        first = asyncio.ensure_future(pool.parse(slow, "csv", OPTIONS, one))
        await asyncio.sleep(0.1)  # the first holds the only slot
        second = pool.parse(fast, "csv", OPTIONS, impatient)
        return list(await asyncio.gather(first, second, return_exceptions=True))

    first, second = run_coroutine(both())
    assert isinstance(second, ParseRefusedError) and second.status == 503, second
    assert second.headers == {"Retry-After": "5"}
    assert isinstance(first, dict) or (isinstance(first, ParseRefusedError) and first.status == 422)


def test_a_stopping_server_ends_the_parse(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = _csv(tmp_path / "long.csv", 400_000)
    calls = {"n": 0}

    def stopping() -> bool:
        calls["n"] += 1
        return calls["n"] > 1  # told to stop once the parse is under way

    monkeypatch.setattr(sandbox, "_server_stopping", stopping)
    _refused(path, LIMITS, 503, "the server is stopping")
