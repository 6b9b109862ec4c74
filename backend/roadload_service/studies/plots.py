"""Plotly figures of a study: the tornado of its factors, its variants' quantile curves.

Pure functions, as `roadload_service.campaigns.plots`: documents in (study.json, the variants'
result.json), a JSON-ready ``{"data": [...], "layout": {...}}`` out.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from roadload_service.campaigns.plots import Figure, quantile_figure

RATIO_TICKS: tuple[float, ...] = (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100)
"""Ratios labelled on the tornado's log-ratio axis (placed at ln of the ratio)."""


def _ln(value: Any) -> float | None:
    """Return ln(value), or None when it has none (a zero or missing ratio bound)."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return math.log(x) if x > 0 and math.isfinite(x) else None


def tornado_figure(doc: Mapping[str, Any], criterion: str) -> Figure:
    """Return the tornado of a study: each factor level's log ratio to the baseline.

    Parameters
    ----------
    doc : mapping
        A study.json document (`roadload.study_document`).
    criterion : str
        One of its criteria.

    Returns
    -------
    dict
        Plotly figure: one horizontal bar per factor level, of length ln(D_q variant /
        D_q baseline) (D_q the design quantile's pseudo-damage), with whiskers at the ratio's
        bootstrap interval; the factors in the order of ``ranking[criterion]`` (largest
        |log ratio| at the top), a factor's levels together. The x axis is labelled in ratios
        (×0.5, ×1, ×2 ...). A ratio with no logarithm (zero damage) is left out.
    """
    rows_by_factor: dict[str, list[Mapping[str, Any]]] = {}
    for row in doc["factors"]:
        rows_by_factor.setdefault(str(row["name"]), []).append(row)
    order = [n for n in doc["ranking"].get(criterion, []) if n in rows_by_factor]
    order += [n for n in rows_by_factor if n not in order]
    labels: list[str] = []
    x: list[float] = []
    plus: list[float] = []
    minus: list[float] = []
    text: list[str] = []
    for name in order:
        for row in rows_by_factor[name]:
            ratio = row["ratio"][criterion]
            value, low, high = _ln(ratio["value"]), _ln(ratio["low"]), _ln(ratio["high"])
            if value is None:
                continue
            labels.append(str(row.get("label") or f"{name}={row['level']}"))
            x.append(value)
            plus.append(max(0.0, high - value) if high is not None else 0.0)
            minus.append(max(0.0, value - low) if low is not None else 0.0)
            text.append(
                f"×{float(ratio['value']):.3g} [{float(ratio['low']):.3g}, "
                f"{float(ratio['high']):.3g}]"
            )
    level = float(doc["settings"]["confidence_level"])
    q = float(doc["design_quantile"])
    ticks = [t for t in RATIO_TICKS if x and _within(math.log(t), x, plus, minus)]
    return {
        "data": [
            {
                "type": "bar",
                "orientation": "h",
                "name": f"D({q:g}) / baseline",
                "y": labels,
                "x": x,
                "text": text,
                "hovertemplate": "%{y}: %{text}<extra></extra>",
                "error_x": {
                    "type": "data",
                    "symmetric": False,
                    "array": plus,
                    "arrayminus": minus,
                },
            }
        ],
        "layout": {
            "title": {"text": f"Sensitivity of D({q:g}) of {criterion} to each assumption"},
            "xaxis": {
                "title": {
                    "text": f"ratio to the baseline (log scale), {100 * level:g} % paired "
                    "bootstrap interval"
                },
                "tickmode": "array",
                "tickvals": [math.log(t) for t in ticks],
                "ticktext": [f"×{t:g}" for t in ticks],
                "zeroline": True,
            },
            # The first factor of the ranking at the top.
            "yaxis": {"autorange": "reversed", "automargin": True},
            "showlegend": False,
        },
    }


def _within(tick: float, x: Sequence[float], plus: Sequence[float], minus: Sequence[float]) -> bool:
    """Whether a tick lies within the bars' range, widened to include ×1 and one step."""
    low = min(0.0, *(v - m for v, m in zip(x, minus, strict=True)))
    high = max(0.0, *(v + p for v, p in zip(x, plus, strict=True)))
    margin = math.log(2.5)  # one tick step beyond the data, so the outer bars have a label
    return low - margin <= tick <= high + margin


def quantile_curves_figure(
    curves: Sequence[tuple[str, Mapping[str, Any]]], criterion: str
) -> Figure:
    """Return the baseline's and the variants' population quantile curves overlaid.

    ``curves`` are (label, result.json document) pairs, the baseline first; the curves are
    those of `roadload_service.campaigns.plots.quantile_figure`, with each design quantile's
    interval.
    """
    figure = quantile_figure(curves, criterion)
    figure["layout"]["title"] = {"text": f"Population quantiles of {criterion}: study variants"}
    return figure
