"""Durable job files: a chunk, a profile, a result survives a crash or a power loss whole.

Written as the uploads are (`roadload_service.measurements.storage`): a unique temporary name
in the target's directory (concurrent attempts never share one), fsync of the file, rename
over the final name, fsync of the directory so the rename itself is on disk. A reader finds the
old file, or the new one whole — never an empty or half-written one under the final name.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO


def fsync_directory(directory: Path) -> None:
    """Make the directory's entries (a rename into it) durable."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_durably(target: Path, write: Callable[[BinaryIO], object]) -> None:
    """Write ``target`` through ``write(file)`` under a unique temporary name, durably.

    Parameters
    ----------
    target : Path
        The final path; its directory is created.
    write : callable
        Writes the content to the binary file it is given.
    """
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    fsync_directory(target.parent)
