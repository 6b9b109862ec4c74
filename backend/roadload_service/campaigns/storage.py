"""Campaign files under the data directory: one ``.npz`` per chunk and the ``result.json``.

Large arrays live in files, not rows (ARCHITECTURE.md); rows hold paths relative to the data
directory so the directory can move. Every file is written durably
(`roadload_service.jobs.files.write_durably`: a unique temporary name, fsync, rename, directory
fsync), so neither a crash nor a power loss leaves a half-written file under the final name.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from roadload import RangeBins, SimulationBlock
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
    """Write a chunk's block (indices, draws, damage and spectra per criterion) atomically.

    Every attempt writes the same bytes for the same chunk (the draws depend on the seed and
    the customer indices only), so a redelivered chunk overwriting the file is harmless. The
    spectra go in as ``spectra__<criterion>`` (float64, (n, 15, 3, nbins + 2)) with their bins
    as ``spectrum_bins__<criterion>``, ``[lower, upper, per_decade]``.
    """
    arrays = {
        "indices": block.indices,
        "s0": block.s0,
        "theta": block.theta,
        "speed_kmh": block.speed_kmh,
        "criteria": np.array(list(block.damage), dtype=np.str_),
    }
    arrays.update({f"damage__{c}": d for c, d in block.damage.items()})
    arrays.update({f"spectra__{c}": sp for c, sp in block.spectra.items()})
    arrays.update(
        {
            f"spectrum_bins__{c}": np.array([b.lower, b.upper, b.per_decade], dtype=np.float64)
            for c, b in block.spectrum_bins.items()
        }
    )
    write_durably(data_dir / relpath, lambda fh: np.savez(fh, **arrays))  # type: ignore[arg-type]


def read_chunk(data_dir: Path, relpath: str) -> SimulationBlock:
    """Read a chunk written by `write_chunk`.

    A chunk written before spectra were counted has no ``spectra__`` members: its block has
    none, and so has the campaign's result (`SimulationBlock.concatenate`).

    Raises
    ------
    OSError, KeyError, ValueError
        If the file is missing or damaged (also spectra of some criteria only, or bins that
        do not fit their spectra).
    """
    with np.load(data_dir / relpath) as npz:
        criteria = [str(c) for c in npz["criteria"]]
        spectra, bins = {}, {}
        for c in criteria:
            if f"spectra__{c}" not in npz.files:
                continue
            lower, upper, per_decade = np.asarray(npz[f"spectrum_bins__{c}"], dtype=np.float64)
            if per_decade != round(per_decade):
                raise ValueError(f"spectrum bins of {c}: per_decade {per_decade} is not whole")
            bins[c] = RangeBins(float(lower), float(upper), int(per_decade))
            spectra[c] = np.asarray(npz[f"spectra__{c}"], dtype=np.float64)
        return SimulationBlock(
            indices=np.asarray(npz["indices"], dtype=np.int64),
            damage={c: np.asarray(npz[f"damage__{c}"], dtype=np.float64) for c in criteria},
            s0=np.asarray(npz["s0"], dtype=np.float64),
            theta=np.asarray(npz["theta"], dtype=np.float64),
            speed_kmh=np.asarray(npz["speed_kmh"], dtype=np.float64),
            spectra=spectra,
            spectrum_bins=bins,
        )
