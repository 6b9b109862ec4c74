"""A campaign's progress covers its population stage, weighted by its expected work."""

from __future__ import annotations

import pytest

from roadload import CampaignSettings
from roadload_service.campaigns.models import Campaign
from roadload_service.campaigns.status import _ChunkState, _fraction, population_weight


def _settings(n: int, length_km: float, m: int) -> dict[str, object]:
    return CampaignSettings(
        simulations_per_situation=n, profile_length_km=length_km, virtual_customers=m
    ).to_dict()


def test_the_population_weighs_little_in_a_paper_sized_campaign_and_most_at_a_million() -> None:
    paper = population_weight(_settings(50, 20.0, 2_000))
    million = population_weight(_settings(50, 2.0, 1_000_000))
    # 50 × 15 × 20 km at 0.75 ms/km ≈ 11 s of simulation against 2 000 × 2 × 2.5 µs = 10 ms.
    assert paper == pytest.approx(0.01 / (11.25 + 0.01), rel=1e-6)
    # 1.1 s of simulation against 5 s of population: about 82 %.
    assert million == pytest.approx(5.0 / (1.125 + 5.0), rel=1e-6)
    assert population_weight({"simulations_per_situation": 2}) == 0.0  # M not resolved: none


def test_progress_moves_through_the_population_stage() -> None:
    settings = _settings(4, 2.0, 1_000_000)
    campaign = Campaign(settings=settings)
    weight = population_weight(settings)
    chunks = [_ChunkState(0, 0, 1, 0.0), _ChunkState(1, 2, 3, 0.5)]
    # Chunk 0 stored, chunk 1 half way: 3 of 4 simulated customers, no population yet.
    assert _fraction(campaign, {0}, chunks, 0.0) == pytest.approx((1 - weight) * 0.75)
    # Every chunk stored: the bar stops at the simulations' share until the population moves.
    assert _fraction(campaign, {0, 1}, chunks, 0.0) == pytest.approx(1 - weight)
    assert _fraction(campaign, {0, 1}, chunks, 0.5) == pytest.approx(1 - weight / 2)
    assert _fraction(campaign, {0, 1}, chunks, 1.0) == pytest.approx(1.0)
