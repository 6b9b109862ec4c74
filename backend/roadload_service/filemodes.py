"""Private files: the data directory holds password and key hashes, uploads and results.

Everything the service writes is for its own user only: files 0600, directories 0700. Two
layers do it. The ``roadload`` service commands set the process umask to `UMASK` before
anything is created, so every file and directory of the API, the workers (they inherit it) and
the libraries they use (SQLite's database, WAL and shared-memory files, kombu's broker file,
numba's cache) comes out private. And the places that matter most create with explicit modes,
so they stay private when the service runs under another entry point (tests, an embedding
program): the data directory itself, the SQLite database files (`create_private` before SQLite
opens them; SQLite gives its -wal and -shm files the database's mode) and upload files.
`tighten` takes back what an older version left readable.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import BinaryIO

PRIVATE_FILE = 0o600
PRIVATE_DIR = 0o700
UMASK = 0o077
"""The process umask of the service commands: no group or other bits on anything created."""


def restrict_process() -> int:
    """Set the process umask to `UMASK`; return the previous one."""
    return os.umask(UMASK)


def private_dir(path: Path) -> Path:
    """Create ``path`` (and missing parents) as 0700 directories; return it.

    An existing directory keeps its mode (it may be shared on purpose, e.g. ``/tmp``); only
    the ones created here are private, whatever the umask.
    """
    missing = []
    current = path
    while not current.exists():
        missing.append(current)
        current = current.parent
    for directory in reversed(missing):
        with contextlib.suppress(FileExistsError):  # created meanwhile by another process
            directory.mkdir(mode=PRIVATE_DIR)
            os.chmod(directory, PRIVATE_DIR)  # mkdir's mode is filtered by the umask
    return path


def create_private(path: Path) -> bool:
    """Create an empty 0600 file at ``path`` unless something is there; return if it was created."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, PRIVATE_FILE)
    except FileExistsError:
        return False
    os.fchmod(fd, PRIVATE_FILE)
    os.close(fd)
    return True


def open_private(path: Path) -> BinaryIO:
    """Open a new file at ``path`` for writing, created 0600 (fails if it exists, like "xb")."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, PRIVATE_FILE)
    os.fchmod(fd, PRIVATE_FILE)
    return os.fdopen(fd, "wb")


def tighten(data_dir: Path, names: tuple[str, ...] = ()) -> None:
    """Make ``data_dir`` 0700 and the named files in it (with SQLite's -wal/-shm) 0600.

    For data directories written before files were private: the directory's mode alone keeps
    other users out of everything below it.
    """
    if data_dir.is_dir():
        os.chmod(data_dir, PRIVATE_DIR)
    for name in names:
        for suffix in ("", "-wal", "-shm", "-journal"):
            with contextlib.suppress(FileNotFoundError):
                os.chmod(data_dir / f"{name}{suffix}", PRIVATE_FILE)
