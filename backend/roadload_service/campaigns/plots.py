"""Plotly figures of campaign results and comparisons (METHOD.md §9, paper figures 6 and 7).

Pure functions: result.json documents (and comparison documents) in, a JSON-ready Plotly figure
``{"data": [...], "layout": {...}}`` out, for ``Plotly.newPlot(el, fig.data, fig.layout)``. No
database, no files, and no import of plotly itself: plain lists keep the JSON readable by any
client, where plotly's own serialiser would base64-encode numpy arrays.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.special import ndtri

from roadload import SITUATIONS, TABLE_QUANTILES

Figure = dict[str, Any]

PROBABILITY_TICKS: tuple[float, ...] = (
    0.0001,
    0.001,
    0.01,
    0.05,
    0.1,
    0.25,
    0.5,
    0.75,
    0.9,
    0.95,
    0.99,
    0.999,
    0.9999,
)
"""Tick labels of the normal-probability axis (placed at their probits Φ⁻¹(p))."""

MAX_CURVE_POINTS = 5000
"""Most points of an empirical curve sent; larger populations are thinned (`thin_ranks`)."""

TAIL_POINTS = 1000
"""Points kept exactly at each end of a thinned curve: the TAIL_POINTS least and most damaged
customers (the top 1 % of up to 100 000 customers, the top 0.1 % of a million)."""


def _probit(p: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Return Φ⁻¹(p), the standard normal quantile."""
    return np.asarray(ndtri(np.asarray(p, dtype=np.float64)), dtype=np.float64)


def _floats(values: npt.ArrayLike) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=np.float64).ravel()]


def thin_ranks(n: int) -> npt.NDArray[np.int64]:
    """Return the ranks to draw of ``n`` sorted values: all of them, or at most 5 000.

    Above `MAX_CURVE_POINTS` values, the `TAIL_POINTS` lowest and highest ranks are all kept
    (the extremes are what a durability engineer reads off a quantile plot) and the middle
    is an even subsample of the remaining budget, so a curve has exactly `MAX_CURVE_POINTS`
    points whatever ``n`` is.

    Returns
    -------
    numpy.ndarray of int64
        Increasing ranks in 0..n-1.
    """
    if n <= MAX_CURVE_POINTS:
        return np.arange(n, dtype=np.int64)
    middle = MAX_CURVE_POINTS - 2 * TAIL_POINTS
    # n > MAX_CURVE_POINTS: the middle ranks TAIL_POINTS..n-TAIL_POINTS-1 are more than
    # `middle`, so `middle` evenly spaced ones, ends included, are more than 1 apart and stay
    # distinct once rounded.
    inner = np.linspace(TAIL_POINTS, n - TAIL_POINTS - 1, middle).round()
    return np.concatenate(
        [
            np.arange(TAIL_POINTS, dtype=np.int64),
            inner.astype(np.int64),
            np.arange(n - TAIL_POINTS, n, dtype=np.int64),
        ]
    )


def hazen_positions(n: int) -> npt.NDArray[np.float64]:
    """Return the plotting positions (i − 0.5) / n of n sorted values, i = 1..n.

    Notes
    -----
    Unlike i / (n − 1), they stay strictly inside (0, 1), so every point has a finite probit.
    """
    return (np.arange(1, n + 1, dtype=np.float64) - 0.5) / n


def _probability_axis(title: str) -> dict[str, Any]:
    ticks = np.asarray(PROBABILITY_TICKS)
    return {
        "title": {"text": title},
        "tickmode": "array",
        "tickvals": _floats(_probit(ticks)),
        "ticktext": [f"{p:g}" for p in PROBABILITY_TICKS],
        "range": [float(_probit(PROBABILITY_TICKS[0])), float(_probit(PROBABILITY_TICKS[-1]))],
        "zeroline": False,
    }


def _damage_label(doc: Mapping[str, Any], criterion: str) -> str:
    beta = doc["settings"]["basquin_beta"]
    km = doc["settings"]["mileage_km"]
    return f"pseudo-damage of {criterion} (β = {beta:g}, at {km:g} km)"


def quantile_figure(
    curves: Sequence[tuple[str, Mapping[str, Any]]],
    criterion: str,
    *,
    show_interval: bool = True,
) -> Figure:
    """Return the population quantile plot (paper fig. 6): damage on a normal-probability axis.

    Parameters
    ----------
    curves : sequence of (label, result document)
        One empirical curve per campaign (result.json documents).
    criterion : str
        Criterion plotted; every document must have it.
    show_interval : bool
        Draw each campaign's design-quantile estimate with its bootstrap interval (a marker
        with error bars and a shaded band).

    Returns
    -------
    dict
        Plotly figure. x: damage on a log axis; y: Φ⁻¹(p) with ticks labelled p = 0.0001 …
        0.9999, p the Hazen plotting position of the sorted virtual customers.
    """
    data: list[dict[str, Any]] = []
    for label, doc in curves:
        damage = np.sort(np.asarray(doc["customers"][criterion], dtype=np.float64))
        keep = thin_ranks(damage.size)
        # Hazen positions of the kept ranks only: (i − 0.5) / n with i = rank + 1.
        y = _probit((keep + 0.5) / damage.size)
        data.append(
            {
                "type": "scatter",
                "mode": "lines+markers",
                "name": label,
                "x": _floats(damage[keep]),
                "y": _floats(y),
                "marker": {"size": 3},
                "hovertemplate": "D = %{x:.4g}<extra>" + label + "</extra>",
            }
        )
        interval = doc.get("design_quantile_interval", {}).get(criterion)
        if show_interval and interval is not None:
            q = float(interval.get("quantile", doc["settings"]["design_quantile"]))
            yq = float(_probit(q))
            est, low, high = (float(interval[k]) for k in ("estimate", "low", "high"))
            level = float(interval["confidence_level"])
            half = 0.08  # half-height of the band, probit units: visible, not hiding the curve
            data.append(
                {
                    "type": "scatter",
                    "mode": "lines",
                    "name": f"{label}: {100 * level:g} % interval of D({q:g})",
                    "x": [low, high, high, low, low],
                    "y": [yq - half, yq - half, yq + half, yq + half, yq - half],
                    "fill": "toself",
                    "opacity": 0.35,
                    "line": {"width": 0},
                    "hoverinfo": "skip",
                }
            )
            data.append(
                {
                    "type": "scatter",
                    "mode": "markers",
                    "name": f"{label}: design quantile D({q:g})",
                    "x": [est],
                    "y": [yq],
                    "marker": {"symbol": "diamond", "size": 10},
                    "error_x": {
                        "type": "data",
                        "symmetric": False,
                        "array": [high - est],
                        "arrayminus": [est - low],
                    },
                }
            )
    title_doc = curves[0][1] if curves else {"settings": {"basquin_beta": 0, "mileage_km": 0}}
    return {
        "data": data,
        "layout": {
            "title": {"text": f"Population quantiles of {criterion}"},
            "xaxis": {"type": "log", "title": {"text": _damage_label(title_doc, criterion)}},
            "yaxis": _probability_axis("cumulative proportion of the population"),
            "legend": {"orientation": "h", "y": -0.2},
        },
    }


def contributions_figure(doc: Mapping[str, Any], criteria: Sequence[str]) -> Figure:
    """Return each situation's share of the population damage, % (bars, one set per criterion)."""
    labels = [f"{s.road_type} {s.payload}" for s in SITUATIONS]
    data = [
        {
            "type": "bar",
            "name": criterion,
            "x": labels,
            "y": [100.0 * float(doc["contributions"][criterion][s.key]) for s in SITUATIONS],
            "hovertemplate": "%{x}: %{y:.2f} %<extra>" + criterion + "</extra>",
        }
        for criterion in criteria
    ]
    return {
        "data": data,
        "layout": {
            "title": {"text": "Damage share per life situation"},
            "barmode": "group",
            "xaxis": {"title": {"text": "life situation (road type, payload)"}},
            "yaxis": {
                "title": {"text": "share of the population damage (%)"},
                "rangemode": "tozero",
            },
        },
    }


def convergence_figure(doc: Mapping[str, Any], criterion: str) -> Figure:
    """Return the design-quantile damage and its bootstrap interval against N."""
    rows = doc["convergence"][criterion]
    n = [float(r["n"]) for r in rows]
    q = float(doc["settings"]["design_quantile"])
    level = float(doc["settings"]["confidence_level"])
    band = f"{100 * level:g} % interval"
    return {
        "data": [
            {
                "type": "scatter",
                "mode": "lines",
                "name": f"{band} (low)",
                "x": n,
                "y": [float(r["low"]) for r in rows],
                "line": {"width": 0},
                "showlegend": False,
            },
            {
                "type": "scatter",
                "mode": "lines",
                "name": band,
                "x": n,
                "y": [float(r["high"]) for r in rows],
                "fill": "tonexty",
                "line": {"width": 0},
            },
            {
                "type": "scatter",
                "mode": "lines+markers",
                "name": f"D({q:g})",
                "x": n,
                "y": [float(r["estimate"]) for r in rows],
            },
        ],
        "layout": {
            "title": {"text": f"Convergence of the design quantile of {criterion}"},
            "xaxis": {"title": {"text": "simulated customers N"}},
            "yaxis": {"type": "log", "title": {"text": _damage_label(doc, criterion)}},
        },
    }


def life_figure(
    comparison: Mapping[str, Any], curves: Sequence[tuple[str, Mapping[str, Any]]]
) -> Figure:
    """Return mean fatigue life against the cumulative proportion of the population (fig. 7).

    Parameters
    ----------
    comparison : dict
        A `roadload.Comparison.to_dict` document (target damage, mileage, life tables).
    curves : sequence of (label, result document)
        The compared campaigns, in the order of ``comparison["tables"]``.

    Returns
    -------
    dict
        Plotly figure: per campaign, ``M_fl = R_t / D · mileage`` of every virtual customer
        against its position i / (M − 1) in %, the position at which numpy's (linear) quantile
        returns the i-th sorted damage, so the curve passes through the life table; markers at
        the table's quantiles; a horizontal line at the target mileage. y is a log axis, km.
    """
    criterion = str(comparison["criterion"])
    target = float(comparison["target_damage"])
    mileage = float(comparison["mileage_km"])
    data: list[dict[str, Any]] = []
    tables = list(comparison["tables"])
    for (label, doc), table in zip(curves, tables, strict=True):
        damage = np.sort(np.asarray(doc["customers"][criterion], dtype=np.float64))
        m = damage.size
        keep = thin_ranks(m)
        percent = 100.0 * keep / max(m - 1, 1)
        life = target / damage[keep] * mileage
        data.append(
            {
                "type": "scatter",
                "mode": "lines",
                "name": label,
                "x": _floats(percent),
                "y": _floats(life),
                "hovertemplate": "%{x:.2f} %: %{y:.4g} km<extra>" + label + "</extra>",
            }
        )
        keys = list(comparison.get("quantiles", [f"{q:g}" for q in TABLE_QUANTILES]))
        data.append(
            {
                "type": "scatter",
                "mode": "markers",
                "name": f"{label}: life table",
                "x": [100.0 * float(k) for k in keys],
                "y": [float(table["life_km"][k]) for k in keys],
                "marker": {"size": 8},
                "showlegend": False,
            }
        )
    data.append(
        {
            "type": "scatter",
            "mode": "lines",
            "name": f"target mileage {mileage:g} km",
            "x": [0.0, 100.0],
            "y": [mileage, mileage],
            "line": {"dash": "dash", "color": "black"},
        }
    )
    q = float(comparison["design_quantile"])
    return {
        "data": data,
        "layout": {
            "title": {"text": f"Mean fatigue life, {criterion}, target D({q:g}) of the reference"},
            "xaxis": {
                "title": {"text": "cumulative proportion of the population (%)"},
                "range": [0, 100],
            },
            "yaxis": {"type": "log", "title": {"text": "mean fatigue life M_fl (km)"}},
        },
    }
