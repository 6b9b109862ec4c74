"""Chunk files carry the range spectra; a chunk written before them still reads."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from roadload import (
    DEFAULT_VEHICLE,
    CampaignSettings,
    SimulationBlock,
    reference_region,
    simulate_customers,
)
from roadload_service.campaigns.storage import read_chunk, write_chunk

SETTINGS = CampaignSettings(simulations_per_situation=3, profile_length_km=0.2)
A = reference_region("A")


def test_chunk_round_trip_keeps_spectra_and_bins(tmp_path: Path) -> None:
    block = simulate_customers(A, DEFAULT_VEHICLE, SETTINGS, 4, [0, 1])
    write_chunk(tmp_path, "chunks/00000.npz", block)
    back = read_chunk(tmp_path, "chunks/00000.npz")
    assert back.spectrum_bins == block.spectrum_bins
    for c in SETTINGS.criteria:
        np.testing.assert_array_equal(back.spectra[c], block.spectra[c], strict=True)
        np.testing.assert_array_equal(back.damage[c], block.damage[c], strict=True)


def test_a_chunk_without_spectra_reads_and_the_campaign_has_none(tmp_path: Path) -> None:
    new = simulate_customers(A, DEFAULT_VEHICLE, SETTINGS, 4, [0, 1])
    old = simulate_customers(A, DEFAULT_VEHICLE, SETTINGS, 4, [2])
    # As the writer of the previous release wrote it: no spectra members at all.
    arrays = {
        "indices": old.indices,
        "s0": old.s0,
        "theta": old.theta,
        "speed_kmh": old.speed_kmh,
        "criteria": np.array(list(old.damage), dtype=np.str_),
    } | {f"damage__{c}": d for c, d in old.damage.items()}
    np.savez(tmp_path / "old.npz", **arrays)  # type: ignore[arg-type]
    write_chunk(tmp_path, "new.npz", new)
    blocks = [read_chunk(tmp_path, "new.npz"), read_chunk(tmp_path, "old.npz")]
    assert blocks[0].has_spectra and not blocks[1].has_spectra
    merged = SimulationBlock.concatenate(blocks)
    assert not merged.has_spectra
    np.testing.assert_array_equal(
        merged.damage["sprung_acceleration"],
        np.concatenate([new.damage["sprung_acceleration"], old.damage["sprung_acceleration"]]),
    )
