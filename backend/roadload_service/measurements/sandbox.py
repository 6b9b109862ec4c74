"""Parsing an upload in a bounded subprocess, so a hostile file costs the API nothing.

An uploaded file is untrusted input for two parsers this service does not control the cost of
(its own CSV reader, which builds Python objects for every cell, and asammdf). So the API never
parses one itself: each upload is read by a child process that

1. counts the samples and channels from the file's metadata (`roadload.measurement_extent`:
   the MDF4 block structure, a streaming CSV pass) and refuses a file over the limits before
   decoding anything, and only then
2. reads it with the core readers and sends back the summary the row stores,

under an address-space limit (``RLIMIT_AS``), a CPU-time limit (``RLIMIT_CPU``) and a
wall-clock timeout after which the API kills it.

Why a small pool of processes started ahead of time, not a fresh one per upload: a fresh
interpreter importing numpy, the core and asammdf takes about a second (several on a busy
machine), far more than parsing a small recording; and a forked copy of the API process
would inherit its threads, locks and address space (which would count against the memory
limit). So the pool keeps one child warm, waiting on its stdin. A child that answered
normally and is still about as small as it started is kept as the warm one for the next
upload; one that hit a limit, died, was killed or grew ends, and a new one is started in a
background thread. An upload pays a pipe round trip, not an interpreter start.

The API waits for the child on its event loop (``anyio.wait_readable`` on the child's stdout
pipe): no API thread is held, however long a parse takes, and at most
``parse_concurrency`` children run at once per API process (more uploads wait for a slot, up
to the timeout, then get a 503). A server stopping (uvicorn's ``should_exit`` after SIGTERM or
Ctrl-C) kills the running children, so shutdown never waits for a parse.
"""

from __future__ import annotations

import atexit
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Literal

import anyio

logger = logging.getLogger(__name__)

MAX_RESULT_BYTES: Final[int] = 16 * 1024 * 1024
"""Largest answer a child may send (a summary of 256 channels is a few tens of kilobytes)."""

RECYCLE_BYTES: Final[int] = 64 * 1024 * 1024
"""A child whose resident memory grew more than this in a parse ends instead of parsing again."""

_POLL_S: Final[float] = 0.2  # how often a wait looks at the deadline and at a stopping server
_SLOT_POLL_S: Final[float] = 0.02
_REAP_S: Final[float] = 2.0

# Numerical libraries start one thread per core by default; a parser needs one.
_CHILD_ENV: Final[dict[str, str]] = {
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
}


@dataclass(frozen=True)
class ParseLimits:
    """What one parse may use.

    Attributes
    ----------
    timeout_s : float
        Wall-clock time, from handing the file to the child to its answer, s; also its CPU
        budget (rounded up to whole seconds).
    memory_bytes : int
        Address space of the child (``RLIMIT_AS``), its imported libraries included.
    max_samples, max_channels : int
        The recording limits, checked on the file's metadata before decoding.
    concurrency : int
        Children parsing at once in this API process.
    """

    timeout_s: float
    memory_bytes: int
    max_samples: int
    max_channels: int
    concurrency: int = 2


class ParseRefusedError(Exception):
    """The child refused the file, ran out of a limit, or died (an HTTP problem to send).

    Attributes
    ----------
    status : int
        422 (unreadable, too many samples or channels, timeout, CPU limit, crash), 413 (the
        parse needed more memory than allowed) or 503 (no parser free, or the server is
        stopping).
    detail, title : str
    extra : dict
        Further members of the problem body (``limit``, ``samples``, ``channels``).
    headers : dict of str to str
    """

    def __init__(
        self,
        status: int,
        detail: str,
        title: str,
        headers: dict[str, str] | None = None,
        **extra: Any,
    ) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.title = title
        self.headers = headers or {}
        self.extra = extra


def _server_stopping() -> bool:
    """Return whether the uvicorn server running this process has been told to stop.

    While it serves, uvicorn's ``Server.handle_exit`` is the SIGTERM handler and sets
    ``should_exit``; reading it is how a request learns of the shutdown, which otherwise
    waits for every request in flight (and so for the parse).
    """
    handler = signal.getsignal(signal.SIGTERM)
    server = getattr(handler, "__self__", None)
    return bool(getattr(server, "should_exit", False))


class ParserPool:
    """One-shot parser processes, one kept warm (see the module's docstring).

    Thread- and event-loop-agnostic: the warm child is a plain `subprocess.Popen`, so the pool
    serves every app and event loop of the process (tests make many).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._spare: subprocess.Popen[bytes] | None = None
        self._starting = False
        self._active = 0
        self._closed = False

    # --- children ------------------------------------------------------------------------
    @staticmethod
    def _spawn() -> subprocess.Popen[bytes]:
        return subprocess.Popen(
            [sys.executable, "-m", "roadload_service.measurements.sandbox"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            env={**os.environ, **_CHILD_ENV},
            close_fds=True,
        )

    def prestart(self) -> None:
        """Start the warm child in a background thread, unless there is one."""
        with self._lock:
            if (
                self._closed
                or self._starting
                or (self._spare is not None and self._spare.poll() is None)
            ):
                return
            self._starting = True
        threading.Thread(target=self._refill, name="roadload-parser-spawn", daemon=True).start()

    def _refill(self) -> None:
        try:
            child = self._spawn()
        except OSError:
            logger.exception("could not start a parser process")
            with self._lock:
                self._starting = False
            return
        with self._lock:
            self._starting = False
            if self._closed or (self._spare is not None and self._spare.poll() is None):
                surplus = child
            else:
                self._spare, surplus = child, None
        if surplus is not None:
            _discard(surplus)

    def _take(self) -> subprocess.Popen[bytes]:
        with self._lock:
            child, self._spare = self._spare, None
        if child is None or child.poll() is not None:
            if child is not None:
                _discard(child)
            child = self._spawn()  # none warm (first use, or a burst): start one now
        return child

    def _release(self, child: subprocess.Popen[bytes], reusable: bool) -> None:
        """Keep a child that may parse again as the warm one; end any other."""
        if reusable and child.poll() is None:
            with self._lock:
                kept = self._spare is None and not self._closed
                if kept:
                    self._spare = child
            if kept:
                return
        threading.Thread(target=_discard, args=(child,), daemon=True).start()
        self.prestart()

    def close(self) -> None:
        """Stop the warm child (at exit); running parses end with their requests."""
        with self._lock:
            self._closed = True
            child, self._spare = self._spare, None
        if child is not None:
            _discard(child)

    # --- one parse -----------------------------------------------------------------------
    async def _acquire(self, deadline: float, concurrency: int) -> None:
        while True:
            with self._lock:
                if self._active < concurrency:
                    self._active += 1
                    return
            if _server_stopping():
                raise _stopping()
            if time.monotonic() >= deadline:
                raise ParseRefusedError(
                    503,
                    "every upload parser of this server is busy; retry in a moment",
                    "Parser busy",
                    headers={"Retry-After": "5"},
                )
            await anyio.sleep(_SLOT_POLL_S)

    async def parse(
        self,
        path: Path,
        file_format: str,
        options: dict[str, Any],
        limits: ParseLimits,
        preview_buckets: int | None = None,
    ) -> dict[str, Any]:
        """Parse one stored upload in a child process and return its summary.

        Parameters
        ----------
        path : pathlib.Path
            The received file (the child opens it; nothing is sent through the pipe).
        file_format : {"csv", "mdf"}
        options : dict
            The reader options (`roadload_service.measurements.parsing.read_options`).
        limits : ParseLimits
        preview_buckets : int, optional
            Also send the raw channels thinned to a min/max envelope of this many buckets
            (`roadload_service.measurements.parsing.preview`), under the summary's
            ``"preview"``.

        Returns
        -------
        dict
            `roadload.Measurement.summary` of the recording.

        Raises
        ------
        ParseRefusedError
            Unreadable, over a limit, out of time, CPU or memory, crashed, no parser free, or
            the server stopping. The child is dead when this returns or raises.
        """
        await self._acquire(time.monotonic() + limits.timeout_s, limits.concurrency)
        try:
            return await self._run(path, file_format, options, limits, preview_buckets)
        finally:
            with self._lock:
                self._active -= 1

    async def _run(
        self,
        path: Path,
        file_format: str,
        options: dict[str, Any],
        limits: ParseLimits,
        preview_buckets: int | None = None,
    ) -> dict[str, Any]:
        request = {
            "preview_buckets": preview_buckets,
            "path": str(path),
            "format": file_format,
            "options": options,
            "memory_bytes": limits.memory_bytes,
            "cpu_s": max(1, int(-(-limits.timeout_s // 1))),
            "max_samples": limits.max_samples,
            "max_channels": limits.max_channels,
        }
        try:
            child = self._take()
        except OSError as exc:  # out of processes or memory: the machine is overloaded
            logger.error("could not start a parser process: %s", exc)
            raise ParseRefusedError(
                503,
                "no upload parser could be started; retry in a moment",
                "Parser unavailable",
                headers={"Retry-After": "30"},
            ) from exc
        assert child.stdin is not None and child.stdout is not None
        deadline = time.monotonic() + limits.timeout_s
        answer = bytearray()
        reusable = False
        try:
            try:
                child.stdin.write(json.dumps(request).encode() + b"\n")
                child.stdin.flush()
            except OSError:
                pass  # the child died before reading: reported below from its exit status
            fd = child.stdout.fileno()
            os.set_blocking(fd, False)
            while True:
                try:
                    data = os.read(fd, 65536)
                except BlockingIOError:
                    data = None
                if data == b"":
                    break  # the child ended (its answer, if any, is complete)
                if data:
                    answer += data
                    if len(answer) > MAX_RESULT_BYTES:
                        raise _failed("sent an answer larger than allowed")
                    if answer.endswith(b"\n"):
                        break  # one answer per line: the child may be waiting for the next
                    continue
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise ParseRefusedError(
                        422,
                        f"reading the file took longer than {limits.timeout_s:g} s, the "
                        "limit of this service (ROADLOAD_PARSE_TIMEOUT_S); it was stopped",
                        "Measurement too slow to read",
                        limit=limits.timeout_s,
                    )
                if _server_stopping():
                    raise _stopping()
                with anyio.move_on_after(min(_POLL_S, remaining)):
                    await anyio.wait_readable(fd)
            result = _answer(bytes(answer))
            reusable = bool(result is not None and result.get("reusable"))
            returncode = 0 if reusable else await _reap(child)
        finally:
            self._release(child, reusable)
        return _outcome(result, returncode, limits)


def _stopping() -> ParseRefusedError:
    return ParseRefusedError(
        503,
        "the server is stopping; upload the file again in a moment",
        "Server stopping",
        headers={"Retry-After": "10"},
    )


def _failed(why: str) -> ParseRefusedError:
    return ParseRefusedError(
        422, f"the file could not be read: its parser {why}", "Unreadable measurement"
    )


async def _reap(child: subprocess.Popen[bytes]) -> int:
    # A child that will not parse again exits right after its answer (or has died); waiting
    # is polled so no thread blocks on it.
    deadline = time.monotonic() + _REAP_S
    while (code := child.poll()) is None:
        if time.monotonic() >= deadline:
            child.kill()
        await anyio.sleep(0.005)
    return code


def _discard(child: subprocess.Popen[bytes]) -> None:
    if child.poll() is None:
        child.kill()
    try:
        child.wait(timeout=10)
    except subprocess.TimeoutExpired:  # pragma: no cover - SIGKILL is not refused
        logger.warning("parser process %s did not end after SIGKILL", child.pid)
    for pipe in (child.stdin, child.stdout):
        if pipe is not None:
            pipe.close()


def _answer(answer: bytes) -> dict[str, Any] | None:
    try:
        result = json.loads(answer) if answer.endswith(b"\n") else None
    except ValueError:
        return None
    return result if isinstance(result, dict) else None


def _outcome(result: dict[str, Any] | None, returncode: int, limits: ParseLimits) -> dict[str, Any]:
    if result is None:
        if returncode == -signal.SIGXCPU:
            raise ParseRefusedError(
                422,
                f"reading the file used more than {limits.timeout_s:g} s of CPU time, the "
                "limit of this service (ROADLOAD_PARSE_TIMEOUT_S); it was stopped",
                "Measurement too slow to read",
                limit=limits.timeout_s,
            )
        if returncode < 0:
            raise _failed(f"was stopped by signal {signal.Signals(-returncode).name}")
        raise _failed(f"ended with exit status {returncode} and no answer")
    status = result.get("status")
    if status == "ok":
        summary = result["summary"]
        assert isinstance(summary, dict)
        return summary
    if status == "unreadable":
        raise ParseRefusedError(422, str(result["message"]), "Unreadable measurement")
    if status == "memory":
        raise ParseRefusedError(
            413,
            f"reading the file needs more than {limits.memory_bytes} bytes of memory, the "
            "limit of this service (ROADLOAD_PARSE_MEMORY_BYTES)",
            "Measurement too large",
            limit=limits.memory_bytes,
        )
    if status == "too_large":
        what, count, limit = str(result["what"]), int(result["count"]), int(result["limit"])
        complete = bool(result.get("complete", True))
        # Counting stops past a limit: then only "more than" is known, not the number.
        amount = f"{count}" if complete else f"more than {limit}"
        extra: dict[str, Any] = {"limit": limit, **({what: count} if complete else {})}
        raise ParseRefusedError(
            422,
            f"the recording has {amount} {what} (counted from the file before decoding it); "
            f"this service takes at most {limit} per measurement",
            "Measurement too large",
            **extra,
        )
    raise _failed(f"answered {status!r}")


_pool: ParserPool | None = None
_pool_lock = threading.Lock()


def get_pool() -> ParserPool:
    """Return this process's parser pool (created on first use, its child stopped at exit)."""
    global _pool
    with _pool_lock:
        if _pool is None:
            _pool = ParserPool()
            atexit.register(_pool.close)
        return _pool


# ------------------------------------------------------------------------------------------
# the child
# ------------------------------------------------------------------------------------------


def _apply_limits(memory_bytes: int, cpu_s: int) -> None:
    import resource

    # Soft limits, set for each parse (a child may parse again, with the limits of another
    # app's settings): the address space, which counts the interpreter with numpy, the core
    # and asammdf loaded too, and the CPU time from now. SIGXCPU at the soft CPU limit ends
    # the process (Python leaves its default action).
    hard_as = resource.getrlimit(resource.RLIMIT_AS)[1]
    soft_as = memory_bytes if hard_as == resource.RLIM_INFINITY else min(memory_bytes, hard_as)
    resource.setrlimit(resource.RLIMIT_AS, (soft_as, hard_as))
    used = resource.getrusage(resource.RUSAGE_SELF)
    spent = int(used.ru_utime + used.ru_stime) + 1
    hard_cpu = resource.getrlimit(resource.RLIMIT_CPU)[1]
    soft_cpu = spent + cpu_s
    if hard_cpu != resource.RLIM_INFINITY:
        soft_cpu = min(soft_cpu, hard_cpu)
    resource.setrlimit(resource.RLIMIT_CPU, (soft_cpu, hard_cpu))


def _rss_bytes() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    return 0  # pragma: no cover - Linux has it


def _work(request: dict[str, Any]) -> dict[str, Any]:
    from roadload import MeasurementError, measurement_extent
    from roadload_service.measurements import parsing

    path = Path(request["path"])
    file_format: Literal["csv", "mdf"] = "mdf" if request["format"] == "mdf" else "csv"
    options: dict[str, Any] = request["options"]
    dialect: dict[str, Any] | None = None
    try:
        if file_format == "csv":
            # Guessed here, in the bounded child: it reads the file's head.
            options, dialect = parsing.resolve_dialect(path, options)
        with open(path, "rb") as fh:
            extent = measurement_extent(
                fh,
                file_format,
                delimiter=options.get("delimiter") or ",",
                decimal=options.get("decimal") or ".",
                sample_rate=options.get("sample_rate_hz"),
                time_channel=options.get("time_channel"),
                max_samples=request["max_samples"],
                max_channels=request["max_channels"],
            )
        # Channels first: they are always counted (a CSV header over the limit stops the
        # pass before its rows are counted).
        for what, count, limit, complete in (
            ("channels", extent.channels, request["max_channels"], True),
            ("samples", extent.samples, request["max_samples"], extent.complete),
        ):
            if count > limit:
                return {
                    "status": "too_large",
                    "what": what,
                    "count": count,
                    "limit": limit,
                    "complete": complete,
                }
        measurement = parsing.read_file(path, file_format, options)
        summary = measurement.summary()
        if dialect is not None:
            summary["csv"] = dialect
        if request.get("preview_buckets"):
            summary["preview"] = parsing.preview(measurement, int(request["preview_buckets"]))
        return {"status": "ok", "summary": summary}
    except MemoryError:
        return {"status": "memory"}
    except MeasurementError as exc:
        # The MDF4 reader reports any exception of asammdf by its name, MemoryError included.
        if "MemoryError" in str(exc):
            return {"status": "memory"}
        return {"status": "unreadable", "message": str(exc)}


def _child_main() -> None:
    # Warm up before waiting: everything a parse needs is imported while nobody waits.
    import numpy  # noqa: F401

    import roadload  # noqa: F401
    from roadload_service.measurements import parsing  # noqa: F401

    try:
        import asammdf  # noqa: F401
    except ImportError:  # pragma: no cover - a dependency; the MDF4 reader says so
        pass
    import gc

    # The imports leave hundreds of thousands of objects that a full collection (the MDF4
    # reader runs some, and so does the check below) would walk every time: 0.3 s a parse.
    # Frozen, they are skipped.
    gc.collect()
    gc.freeze()
    baseline = _rss_bytes()
    while line := sys.stdin.buffer.readline():
        request = json.loads(line)
        _apply_limits(int(request["memory_bytes"]), int(request["cpu_s"]))
        try:
            result = _work(request)
        except MemoryError:
            result = {"status": "memory"}
        gc.collect()
        # Parse again only after a parse that ended normally and left the process about as
        # small as it started: a child is never reused after a limit was hit.
        result["reusable"] = (
            result["status"] in ("ok", "unreadable", "too_large")
            and _rss_bytes() < baseline + RECYCLE_BYTES
        )
        sys.stdout.buffer.write(json.dumps(result).encode() + b"\n")
        sys.stdout.buffer.flush()
        if not result["reusable"]:
            # No interpreter teardown: freeing a large parse's objects one by one would only
            # delay the exit the API waits for.
            os._exit(0)
    # EOF: the pool closed, or the API process ended


if __name__ == "__main__":
    _child_main()
