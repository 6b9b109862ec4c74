"""Streaming a multipart upload to the data directory, under a size cap, hashing as it goes.

The request body is parsed incrementally (``python-multipart``'s push parser), so a 500 MB
measurement never sits in memory or in a spool file outside the data directory. The file part
is written to a temporary file next to its destination, SHA-256 computed on the way, fsynced,
then renamed into place: only a complete, durable file ever gets its final name.
"""

from __future__ import annotations

import hashlib
import os
import uuid
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.concurrency import run_in_threadpool

from roadload_service.api.text import NUL, NUL_MESSAGE
from roadload_service.filemodes import open_private

MEASUREMENT_DIR = "measurements"
"""Sub-directory of the data directory holding the uploaded files."""

FORMATS = {".csv": "csv", ".mf4": "mdf", ".mdf": "mdf"}
"""Accepted file extensions and the format each one implies."""

MAX_FIELD_BYTES = 64 * 1024
"""Largest non-file form field (the JSON metadata)."""

FORM_OVERHEAD_BYTES = 1024 * 1024
"""Allowance on top of the file cap for boundaries, part headers and the metadata field."""


class UploadError(ValueError):
    """The body is not the expected form (status 422, or 415 when not multipart)."""

    def __init__(self, message: str, status: int = 422) -> None:
        super().__init__(message)
        self.status = status


class UploadTooLargeError(UploadError):
    """The file, or the whole body, is larger than allowed."""

    def __init__(self, limit: int) -> None:
        super().__init__(f"upload exceeds the limit of {limit} bytes", status=413)
        self.limit = limit


@dataclass
class StoredUpload:
    """A completely received file part and the other form fields.

    Attributes
    ----------
    path : pathlib.Path
        The temporary file (fsynced), to `commit_file` or `discard`.
    original_filename : str
        As the client named it (directory components removed).
    extension : str
        Lower-case, one of `FORMATS`.
    size_bytes : int
    sha256 : str
        Hex digest of the file's bytes.
    fields : dict of str to str
        The non-file form fields.
    """

    path: Path
    original_filename: str
    extension: str
    size_bytes: int
    sha256: str
    fields: dict[str, str] = field(default_factory=dict)


def boundary_of(content_type: str | None) -> bytes:
    """Return the multipart boundary of a ``Content-Type``; `UploadError` (415) otherwise."""
    if not content_type:
        raise UploadError("send the upload as multipart/form-data", status=415)
    media, params = parse_options_header(content_type)
    if media != b"multipart/form-data" or b"boundary" not in params:
        raise UploadError("send the upload as multipart/form-data with a boundary", status=415)
    return params[b"boundary"]


def _safe_name(filename: str) -> str:
    # Browsers may send a full path (old IE) and a client may send "../x"; keep the last part.
    name = filename.replace("\\", "/").rsplit("/", 1)[-1].strip()
    return name[:255]


class _Receiver:
    """State of one multipart body while its chunks arrive."""

    def __init__(self, directory: Path, file_field: str, limit: int) -> None:
        self.directory = directory
        self.file_field = file_field
        self.limit = limit
        self.fields: dict[str, str] = {}
        self.error: UploadError | None = None
        self.tmp_path: Path | None = None
        self.original_filename = ""
        self.extension = ""
        self.size = 0
        self.file_done = False
        self._digest = hashlib.sha256()
        self._fh: BinaryIO | None = None
        self._pending: list[bytes] = []
        self._headers: dict[str, bytes] = {}
        self._header_field = b""
        self._header_value = b""
        self._part_kind: str | None = None  # "file", "field" or "skip"
        self._part_name = ""
        self._field_data = bytearray()

    # --- parser callbacks (synchronous, called from parser.write) ---
    def on_part_begin(self) -> None:
        self._headers = {}
        self._part_kind = None
        self._field_data = bytearray()

    def on_header_field(self, data: bytes, start: int, end: int) -> None:
        self._header_field += data[start:end]

    def on_header_value(self, data: bytes, start: int, end: int) -> None:
        self._header_value += data[start:end]

    def on_header_end(self) -> None:
        self._headers[self._header_field.decode("latin-1").lower()] = self._header_value
        self._header_field = b""
        self._header_value = b""

    def on_headers_finished(self) -> None:
        _, params = parse_options_header(self._headers.get("content-disposition", b""))
        name = params.get(b"name", b"").decode("utf-8", "replace")
        filename = params.get(b"filename")
        self._part_name = name
        if name == self.file_field and filename is not None:
            if self.tmp_path is not None:
                self._fail(UploadError(f"form field {name!r}: send exactly one file"))
                return
            original = _safe_name(filename.decode("utf-8", "replace"))
            if NUL in original:
                # Stored as the row's original_filename: refused on every backend alike, as
                # PostgreSQL could not store it (roadload_service.api.text).
                self._fail(UploadError(f"file name: {NUL_MESSAGE}"))
                return
            extension = Path(original).suffix.lower()
            if extension not in FORMATS:
                allowed = ", ".join(sorted(FORMATS))
                self._fail(
                    UploadError(
                        f"file {original!r}: unknown extension {extension or '(none)'!r}; "
                        f"expected one of {allowed}"
                    )
                )
                return
            self.original_filename = original
            self.extension = extension
            self._part_kind = "file"
            self.tmp_path = self.directory / f".upload-{uuid.uuid4().hex}.tmp"
        elif filename is None:
            self._part_kind = "field"
        else:
            self._part_kind = "skip"  # another file field: ignored, never stored

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        if self.error is not None:
            return
        chunk = data[start:end]
        if self._part_kind == "file":
            self.size += len(chunk)
            if self.size > self.limit:
                self._fail(UploadTooLargeError(self.limit))
                return
            self._pending.append(chunk)
        elif self._part_kind == "field":
            self._field_data += chunk
            if len(self._field_data) > MAX_FIELD_BYTES:
                self._fail(UploadError(f"form field {self._part_name!r} is too long"))

    def on_part_end(self) -> None:
        if self.error is not None:
            return
        if self._part_kind == "file":
            self.file_done = True
        elif self._part_kind == "field":
            try:
                self.fields[self._part_name] = self._field_data.decode("utf-8")
            except UnicodeDecodeError:
                self._fail(UploadError(f"form field {self._part_name!r} is not UTF-8"))

    def _fail(self, error: UploadError) -> None:
        if self.error is None:
            self.error = error

    # --- file output (in a worker thread: disk writes must not block the event loop) ---
    def flush(self) -> None:
        if not self._pending or self.tmp_path is None:
            return
        if self._fh is None:
            self.directory.mkdir(parents=True, exist_ok=True)
            self._fh = open_private(self.tmp_path)  # 0600 whatever the umask
        for chunk in self._pending:
            self._digest.update(chunk)
            self._fh.write(chunk)
        self._pending.clear()

    def finish(self) -> None:
        self.flush()
        if self.tmp_path is not None and self._fh is None:
            # An empty file: still a file.
            self.directory.mkdir(parents=True, exist_ok=True)
            self._fh = open_private(self.tmp_path)  # 0600 whatever the umask
        if self._fh is not None:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
            self._fh = None

    def discard(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        if self.tmp_path is not None:
            self.tmp_path.unlink(missing_ok=True)

    @property
    def sha256(self) -> str:
        return self._digest.hexdigest()


async def receive_upload(
    chunks: AsyncIterator[bytes],
    content_type: str | None,
    *,
    directory: Path,
    limit: int,
    file_field: str = "file",
) -> StoredUpload:
    """Stream a multipart body into a temporary file in ``directory``.

    Parameters
    ----------
    chunks : async iterator of bytes
        The request body (``request.stream()``).
    content_type : str or None
        The request's ``Content-Type`` (carries the boundary).
    directory : pathlib.Path
        Where the temporary file is created (the destination's directory, so the final
        rename stays on one file system).
    limit : int
        Largest accepted file, bytes; the whole body may exceed it by `FORM_OVERHEAD_BYTES`.
    file_field : str, optional
        Name of the form field carrying the file.

    Returns
    -------
    StoredUpload
        With the fsynced temporary file; the caller must `commit_file` or `discard` it.

    Raises
    ------
    UploadError
        Not multipart (415), no or several files, unknown extension, truncated body (422).
    UploadTooLargeError
        Past the limit (413), whether or not a ``Content-Length`` announced it.
    BaseException
        Whatever reading the body raises (e.g. the client disconnecting). In every error case
        the temporary file has been removed.
    """
    boundary = boundary_of(content_type)
    receiver = _Receiver(directory, file_field, limit)
    parser = MultipartParser(
        boundary,
        callbacks={
            "on_part_begin": receiver.on_part_begin,
            "on_header_field": receiver.on_header_field,
            "on_header_value": receiver.on_header_value,
            "on_header_end": receiver.on_header_end,
            "on_headers_finished": receiver.on_headers_finished,
            "on_part_data": receiver.on_part_data,
            "on_part_end": receiver.on_part_end,
        },
    )
    total = 0
    body_limit = limit + FORM_OVERHEAD_BYTES
    try:
        async for chunk in chunks:
            total += len(chunk)
            if total > body_limit:
                raise UploadTooLargeError(limit)
            try:
                parser.write(chunk)
            except Exception as exc:  # the parser's errors are about the client's body
                raise UploadError(f"malformed multipart body ({exc})") from exc
            if receiver.error is not None:
                raise receiver.error
            await run_in_threadpool(receiver.flush)
        parser.finalize()
        if receiver.error is not None:
            raise receiver.error
        if receiver.tmp_path is None:
            raise UploadError(f"form field {file_field!r}: a file is required")
        if not receiver.file_done:
            raise UploadError("the multipart body ended before the file was complete")
        await run_in_threadpool(receiver.finish)
    except BaseException:
        await run_in_threadpool(receiver.discard)
        raise
    assert receiver.tmp_path is not None
    return StoredUpload(
        path=receiver.tmp_path,
        original_filename=receiver.original_filename,
        extension=receiver.extension,
        size_bytes=receiver.size,
        sha256=receiver.sha256,
        fields=receiver.fields,
    )


def commit_file(upload: StoredUpload, data_dir: Path) -> str:
    """Rename the temporary file to its final name and return it relative to ``data_dir``.

    The directory entry is fsynced too, so after a crash the file is either there under its
    final name or not at all.
    """
    relative = f"{MEASUREMENT_DIR}/{uuid.uuid4().hex}{upload.extension}"
    target = data_dir / relative
    os.replace(upload.path, target)
    fd = os.open(target.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    upload.path = target
    return relative


def discard(path: Path) -> None:
    """Remove a file if it exists (a failed upload's, or a deleted measurement's)."""
    path.unlink(missing_ok=True)
