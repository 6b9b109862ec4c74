"""The figure builders alone: result documents in, valid Plotly figures of the right data out."""

from __future__ import annotations

from typing import Any

import numpy as np
import plotly.graph_objects as go
import pytest
from scipy.special import ndtri

import roadload
from roadload_service.campaigns import plots


@pytest.fixture(scope="module")
def doc() -> dict[str, Any]:
    settings = roadload.CampaignSettings(
        simulations_per_situation=3,
        profile_length_km=0.4,
        virtual_customers=150,
        bootstrap_replicates=20,
    )
    result = roadload.run_campaign(
        roadload.reference_region("B"), roadload.DEFAULT_VEHICLE, settings, 11
    )
    return result.to_dict()


def test_hazen_positions_have_finite_probits() -> None:
    p = plots.hazen_positions(4)
    assert list(p) == [0.125, 0.375, 0.625, 0.875]
    assert np.all(np.isfinite(ndtri(plots.hazen_positions(100_000))))


def test_quantile_figure_is_valid_plotly(doc: dict[str, Any]) -> None:
    fig = plots.quantile_figure([("B", doc)], "sprung_acceleration")
    go.Figure(fig)
    curve = fig["data"][0]
    assert curve["x"] == sorted(doc["customers"]["sprung_acceleration"])
    ticks = fig["layout"]["yaxis"]
    assert len(ticks["tickvals"]) == len(ticks["ticktext"]) == len(plots.PROBABILITY_TICKS)
    assert ticks["range"][0] < min(curve["y"]) and max(curve["y"]) < ticks["range"][1]


def test_large_populations_are_thinned_keeping_the_extremes(doc: dict[str, Any]) -> None:
    rng = np.random.default_rng(0)
    big = dict(doc)
    damage = rng.lognormal(size=3 * plots.MAX_CURVE_POINTS)
    big["customers"] = {"sprung_acceleration": damage.tolist()}
    curve = plots.quantile_figure([("big", big)], "sprung_acceleration", show_interval=False)[
        "data"
    ][0]
    assert len(curve["x"]) == plots.MAX_CURVE_POINTS
    assert curve["x"][0] == damage.min() and curve["x"][-1] == damage.max()
    assert curve["y"][-1] == pytest.approx(ndtri(1 - 0.5 / damage.size))


def test_life_figure_matches_the_library_life_table(doc: dict[str, Any]) -> None:
    result = roadload.CampaignResult.from_dict(doc)
    comparison = roadload.compare({"B": result}, "B", criterion="unsprung_acceleration").to_dict()
    fig = plots.life_figure(comparison, [("B", doc)])
    go.Figure(fig)
    curve, markers, target = fig["data"]
    assert markers["y"] == list(comparison["tables"][0]["life_km"].values())
    # The curve starts at the least severe customer: the longest life.
    damage = np.sort(doc["customers"]["unsprung_acceleration"])
    assert curve["y"][0] == pytest.approx(comparison["target_damage"] / damage[0] * 200_000)
    assert target["y"] == [200_000.0, 200_000.0]
