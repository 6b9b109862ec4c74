"""The new random streams move the numbers within Monte-Carlo spread only.

The fixtures under ``tests/core/data/schema1`` are results of the schema-1 release (old
streams) at three seeds. Rerun with the same settings and seeds on the new streams, every
campaign draws other roads, so its design quantile differs by sampling error alone: the two
95 % bootstrap intervals of each seed and criterion overlap (two estimates of one quantity
with independent errors fail that in about 0.6 % of cases when the intervals are right).

N = 20 simulated customers make the intervals wide (a factor of 2 to 9) and, for a 99 %
quantile driven by a few simulated customers, short of their nominal cover: a pooled z-test
on these three seeds (new/old ×2.1, ×1.3, ×2.0 for the sprung, ×3.6, ×1.4, ×2.7 for the
unsprung criterion) would read more into them than they hold. At N = 200 (seeds 1 and 2,
M = 4 000) the ratios were ×1.43 and ×0.88 (sprung), ×1.34 and ×0.84 (unsprung): no shift.
The finer check is the paper-findings benchmark at the reference size.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

import roadload

# Three campaigns (about 2 s): the full suite runs them, the quick loop does not.
pytestmark = pytest.mark.slow

FIXTURES = Path(__file__).resolve().parent / "data" / "schema1"
SEEDS = (1, 2, 3)


def _old(seed: int) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(
        (FIXTURES / f"region_A_seed{seed}.json").read_text(encoding="utf-8")
    )
    assert doc["schema_version"] == 1
    return doc


@pytest.fixture(scope="module")
def pairs() -> list[tuple[dict[str, Any], roadload.CampaignResult]]:
    out = []
    for seed in SEEDS:
        doc = _old(seed)
        settings = roadload.CampaignSettings.from_dict(doc["settings"])
        new = roadload.run_campaign(
            roadload.reference_region("A"), roadload.DEFAULT_VEHICLE, settings, seed, workers=2
        )
        assert new.random_streams == 2
        out.append((doc, new))
    return out


def test_design_quantile_intervals_of_old_and_new_streams_overlap(
    pairs: list[tuple[dict[str, Any], roadload.CampaignResult]],
) -> None:
    for doc, new in pairs:
        # Same settings and seed, so the population draws and bootstrap plans are the same:
        # only the roads differ.
        assert (
            new.settings.to_dict() == roadload.CampaignSettings.from_dict(doc["settings"]).to_dict()
        )
        for criterion, iv in new.design_quantile_interval.items():
            old = doc["design_quantile_interval"][criterion]
            assert iv.low <= old["high"] and old["low"] <= iv.high, (doc["seed"], criterion)
