"""Campaign files under the data directory: one ``.npz`` per chunk and the ``result.json``.

Large arrays live in files, not rows (ARCHITECTURE.md); rows hold paths relative to the data
directory so the directory can move. Every file is written durably
(`roadload_service.jobs.files.write_durably`: a unique temporary name, fsync, rename, directory
fsync), so neither a crash nor a power loss leaves a half-written file under the final name.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from roadload import SimulationBlock
from roadload_service.jobs.files import write_durably

CAMPAIGN_DIR = "campaigns"


def campaign_dir(campaign_id: int) -> str:
    """Return the campaign's directory, relative to the data directory."""
    return f"{CAMPAIGN_DIR}/{campaign_id}"


def chunk_relpath(campaign_id: int, chunk_index: int) -> str:
    """Return the relative path of a chunk's arrays."""
    return f"{campaign_dir(campaign_id)}/chunks/{chunk_index:05d}.npz"


def result_relpath(campaign_id: int) -> str:
    """Return the relative path of a campaign's result.json."""
    return f"{campaign_dir(campaign_id)}/result.json"


def write_chunk(data_dir: Path, relpath: str, block: SimulationBlock) -> None:
    """Write a chunk's block (indices, draws and damage per criterion, float64) atomically.

    Every attempt writes the same bytes for the same chunk (the draws depend on the seed and
    the customer indices only), so a redelivered chunk overwriting the file is harmless.
    """
    arrays = {
        "indices": block.indices,
        "s0": block.s0,
        "theta": block.theta,
        "speed_kmh": block.speed_kmh,
        "criteria": np.array(list(block.damage), dtype=np.str_),
    }
    arrays.update({f"damage__{c}": d for c, d in block.damage.items()})
    write_durably(data_dir / relpath, lambda fh: np.savez(fh, **arrays))  # type: ignore[arg-type]


def read_chunk(data_dir: Path, relpath: str) -> SimulationBlock:
    """Read a chunk written by `write_chunk`.

    Raises
    ------
    OSError, KeyError, ValueError
        If the file is missing or damaged.
    """
    with np.load(data_dir / relpath) as npz:
        criteria = [str(c) for c in npz["criteria"]]
        return SimulationBlock(
            indices=np.asarray(npz["indices"], dtype=np.int64),
            damage={c: np.asarray(npz[f"damage__{c}"], dtype=np.float64) for c in criteria},
            s0=np.asarray(npz["s0"], dtype=np.float64),
            theta=np.asarray(npz["theta"], dtype=np.float64),
            speed_kmh=np.asarray(npz["speed_kmh"], dtype=np.float64),
        )
