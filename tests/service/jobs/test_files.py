"""Durable job files: unique temporary names, fsync of the file and of its directory."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import numpy as np
import pytest

from roadload_service.jobs.files import write_durably


def test_concurrent_writers_never_share_a_temporary_file(tmp_path: Path) -> None:
    target = tmp_path / "campaigns" / "1" / "result.json"
    contents = [bytes([65 + i]) * 200_000 for i in range(8)]
    barrier = threading.Barrier(len(contents))

    def write(data: bytes) -> None:
        barrier.wait()
        write_durably(target, lambda fh: fh.write(data))

    threads = [threading.Thread(target=write, args=(c,)) for c in contents]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    # Whichever won, the file is one writer's content whole (a shared ".part" would mix them).
    assert target.read_bytes() in contents
    assert [p.name for p in target.parent.iterdir()] == ["result.json"]  # no temporary left


def test_the_file_and_its_directory_are_fsynced(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    synced: list[str] = []
    real = os.fsync

    def fsync(fd: int) -> None:
        synced.append(os.readlink(f"/proc/self/fd/{fd}"))
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    target = tmp_path / "chunks" / "00001.npz"
    write_durably(target, lambda fh: np.savez(fh, x=np.arange(3.0)))
    assert len(synced) == 2
    assert Path(synced[0]).parent == target.parent and synced[0] != str(target)  # the temp file
    assert synced[1] == str(target.parent)  # then the directory, after the rename
    with np.load(target) as npz:
        assert npz["x"].tolist() == [0.0, 1.0, 2.0]


def test_a_failing_writer_leaves_no_file(tmp_path: Path) -> None:
    target = tmp_path / "estimations" / "3.npz"

    def broken(fh: object) -> None:
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_durably(target, broken)
    assert list(target.parent.iterdir()) == []
