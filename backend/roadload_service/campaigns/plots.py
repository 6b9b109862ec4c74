"""Plotly figures of campaign results and comparisons (METHOD.md §9, paper figures 6 and 7).

Pure functions: result.json documents (and comparison documents) in, a JSON-ready Plotly figure
``{"data": [...], "layout": {...}}`` out, for ``Plotly.newPlot(el, fig.data, fig.layout)``. No
database, no files, and no import of plotly itself: plain lists keep the JSON readable by any
client, where plotly's own serialiser would base64-encode numpy arrays.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.special import ndtri

from roadload import OUTPUT_UNITS, SITUATIONS, TABLE_QUANTILES, CampaignResult, RangeMeanMatrix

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

CAMPAIGN_PALETTE: tuple[str, ...] = (
    "#0072b2",
    "#d55e00",
    "#009e73",
    "#cc79a7",
    "#e69f00",
    "#56b4e9",
    "#7a5195",
    "#6b4f1d",
)
"""Colours of campaigns, Okabe–Ito's colour-blind-safe set (yellow left out: too pale on white)
plus a purple and a brown. The dashboard's ``plots.js`` holds the same list, so a campaign's
tables and the client's swatches match its traces."""

AXIS_STYLE: dict[str, Any] = {"exponentformat": "power", "automargin": True}
"""Every numeric axis: ticks as 10¹² (never Plotly's SI "1T", which reads as tera-anything),
and margins that grow to fit the title instead of cutting it."""

LEGEND_BELOW: dict[str, Any] = {
    "orientation": "h",
    "x": 0,
    "xanchor": "left",
    # In container coordinates, at the figure's bottom edge: the legend sits in the bottom
    # margin, which Plotly enlarges for it, under the x-axis title rather than over it.
    "yref": "container",
    "y": 0,
    "yanchor": "bottom",
}


def campaign_color(campaign_id: int) -> str:
    """Return the colour of campaign ``campaign_id``: the same on every page and plot."""
    return CAMPAIGN_PALETTE[campaign_id % len(CAMPAIGN_PALETTE)]


def _translucent(color: str, alpha: float) -> str:
    """Return ``#rrggbb`` as ``rgba(r,g,b,alpha)``."""
    r, g, b = (int(color[i : i + 2], 16) for i in (1, 3, 5))
    return f"rgba({r},{g},{b},{alpha:g})"


_SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")


def engineering(x: float, digits: int = 3) -> str:
    """Return ``x`` as an engineer writes it: ``1.33·10¹²``; plain between 0.01 and 10 000.

    The dashboard's ``ui.js`` ``sci`` writes the same text, so hover labels and tables agree.
    """
    if not np.isfinite(x):
        return "–"
    if x == 0 or 1e-2 <= abs(x) < 1e4:
        # Rounded to `digits` significant digits, then written without an exponent
        # (f"{1234.5:.3g}" alone gives "1.23e+03"): 1230, as JavaScript's Number(toPrecision).
        return str(np.format_float_positional(float(f"{x:.{digits}g}"), trim="-"))
    mantissa, exponent = f"{x:.{digits - 1}e}".split("e")
    return f"{mantissa}·10{str(int(exponent)).translate(_SUPERSCRIPT)}"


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


def damage_unit(criterion: str, beta: float) -> str:
    """Return the unit of a criterion's pseudo-damage Σ n·Δ^β, e.g. ``"(m/s²)^6"``.

    The signal's unit is the core's (`roadload.OUTPUT_UNITS`), bracketed when it is a
    quotient so that the exponent applies to the whole of it.
    """
    unit = OUTPUT_UNITS.get(criterion, "signal unit")
    if "/" in unit or " " in unit:
        unit = f"({unit})"
    return f"{unit}^{beta:g}"


def _damage_label(doc: Mapping[str, Any], criterion: str) -> str:
    beta = float(doc["settings"]["basquin_beta"])
    km = doc["settings"]["mileage_km"]
    # Two lines: one line of this length was cut off on the narrow convergence plot.
    return (
        f"pseudo-damage of {criterion}, {damage_unit(criterion, beta)}"
        f"<br>(Σ n·Δ^β, β = {beta:g}, at {km:g} km)"
    )


def _colors(colors: Sequence[str] | None, n: int) -> list[str | None]:
    if colors is None:
        return [None] * n
    if len(colors) != n:
        raise ValueError(f"{len(colors)} colours for {n} curves")
    return list(colors)


def quantile_figure(
    curves: Sequence[tuple[str, Mapping[str, Any]]],
    criterion: str,
    *,
    show_interval: bool = True,
    colors: Sequence[str] | None = None,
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
    colors : sequence of str, optional
        One ``#rrggbb`` per curve (`campaign_color`): its curve, band and marker all take it.
        Default: Plotly's colour per trace.

    Returns
    -------
    dict
        Plotly figure. x: damage on a log axis; y: Φ⁻¹(p) with ticks labelled p = 0.0001 …
        0.9999, p the Hazen plotting position of the sorted virtual customers.
    """
    data: list[dict[str, Any]] = []
    for (label, doc), color in zip(curves, _colors(colors, len(curves)), strict=True):
        damage = np.sort(np.asarray(doc["customers"][criterion], dtype=np.float64))
        keep = thin_ranks(damage.size)
        # Hazen positions of the kept ranks only: (i − 0.5) / n with i = rank + 1.
        y = _probit((keep + 0.5) / damage.size)
        paint = {} if color is None else {"color": color}
        data.append(
            {
                "type": "scatter",
                "mode": "lines+markers",
                "name": label,
                "legendgroup": label,
                "x": _floats(damage[keep]),
                "y": _floats(y),
                "marker": {"size": 3, **paint},
                "line": dict(paint),
                "text": [engineering(d) for d in damage[keep]],
                "hovertemplate": "D = %{text}<extra>" + label + "</extra>",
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
                    "legendgroup": label,
                    "fill": "toself",
                    "opacity": 0.35,
                    "line": {"width": 0, **paint},
                    **({} if color is None else {"fillcolor": _translucent(color, 0.35)}),
                    "hoverinfo": "skip",
                }
            )
            data.append(
                {
                    "type": "scatter",
                    "mode": "markers",
                    "name": f"{label}: design quantile D({q:g}) = {engineering(est)}",
                    "legendgroup": label,
                    "x": [est],
                    "y": [yq],
                    "marker": {"symbol": "diamond", "size": 10, **paint},
                    "text": [
                        f"D({q:g}) = {engineering(est)} ({engineering(low)} … {engineering(high)})"
                    ],
                    "hovertemplate": "%{text}<extra>" + label + "</extra>",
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
            "xaxis": {
                "type": "log",
                "title": {"text": _damage_label(title_doc, criterion)},
                **AXIS_STYLE,
            },
            "yaxis": {
                **_probability_axis("cumulative proportion of the population"),
                "automargin": True,
            },
            "legend": LEGEND_BELOW,
        },
    }


def contributions_figure(
    doc: Mapping[str, Any], criteria: Sequence[str], *, color: str | None = None
) -> Figure:
    """Return each situation's share of the population damage, % (bars, one set per criterion).

    ``color`` (`campaign_color`): the bars take the campaign's colour, the criteria told apart
    by shade (solid, then lighter) and by the legend, so no bar wears another campaign's colour.
    """
    labels = [f"{s.road_type} {s.payload}" for s in SITUATIONS]
    data = [
        {
            "type": "bar",
            "name": criterion,
            "x": labels,
            "y": [100.0 * float(doc["contributions"][criterion][s.key]) for s in SITUATIONS],
            "hovertemplate": "%{x}: %{y:.2f} %<extra>" + criterion + "</extra>",
            **(
                {}
                if color is None
                else {
                    "marker": {
                        "color": _translucent(color, 1.0 / (1 + i)),
                        "line": {"color": color, "width": 1},
                    }
                }
            ),
        }
        for i, criterion in enumerate(criteria)
    ]
    return {
        "data": data,
        "layout": {
            "title": {"text": "Damage share per life situation"},
            "barmode": "group",
            "xaxis": {"title": {"text": "life situation (road type, payload)"}, "automargin": True},
            "yaxis": {
                "title": {"text": "share of the population damage (%)"},
                "rangemode": "tozero",
                **AXIS_STYLE,
            },
            "legend": LEGEND_BELOW,
        },
    }


def convergence_figure(
    doc: Mapping[str, Any], criterion: str, *, color: str | None = None
) -> Figure:
    """Return the design-quantile damage and its bootstrap interval against N.

    ``color`` (`campaign_color`) paints the estimate and its band in the campaign's colour.
    """
    rows = doc["convergence"][criterion]
    paint = {} if color is None else {"color": color}
    fill = {} if color is None else {"fillcolor": _translucent(color, 0.25)}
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
                **fill,
                "line": {"width": 0},
            },
            {
                "type": "scatter",
                "mode": "lines+markers",
                "name": f"D({q:g})",
                "x": n,
                "y": [float(r["estimate"]) for r in rows],
                "line": dict(paint),
                "marker": dict(paint),
                "text": [engineering(float(r["estimate"])) for r in rows],
                "hovertemplate": "N = %{x}: D = %{text}<extra></extra>",
            },
        ],
        "layout": {
            "title": {"text": f"Convergence of the design quantile of {criterion}"},
            "xaxis": {"title": {"text": "simulated customers N"}, "automargin": True},
            "yaxis": {
                "type": "log",
                "title": {"text": _damage_label(doc, criterion)},
                **AXIS_STYLE,
            },
            "legend": LEGEND_BELOW,
        },
    }


def life_figure(
    comparison: Mapping[str, Any],
    curves: Sequence[tuple[str, Mapping[str, Any]]],
    *,
    colors: Sequence[str] | None = None,
) -> Figure:
    """Return mean fatigue life against the cumulative proportion of the population (fig. 7).

    Parameters
    ----------
    comparison : dict
        A `roadload.Comparison.to_dict` document (target damage, mileage, life tables).
    curves : sequence of (label, result document)
        The compared campaigns, in the order of ``comparison["tables"]``.
    colors : sequence of str, optional
        One ``#rrggbb`` per campaign (`campaign_color`) for its curve and its markers.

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
    keys = list(comparison.get("quantiles", [f"{q:g}" for q in TABLE_QUANTILES]))
    painted = _colors(colors, len(curves))
    for (label, doc), table, color in zip(curves, tables, painted, strict=True):
        damage = np.sort(np.asarray(doc["customers"][criterion], dtype=np.float64))
        m = damage.size
        keep = thin_ranks(m)
        percent = 100.0 * keep / max(m - 1, 1)
        life = target / damage[keep] * mileage
        paint = {} if color is None else {"color": color}
        data.append(
            {
                "type": "scatter",
                "mode": "lines",
                "name": label,
                "legendgroup": label,
                "x": _floats(percent),
                "y": _floats(life),
                "line": dict(paint),
                "text": [engineering(v) for v in life],
                "hovertemplate": "%{x:.2f} %: %{text} km<extra>" + label + "</extra>",
            }
        )
        lives = [float(table["life_km"][k]) for k in keys]
        data.append(
            {
                "type": "scatter",
                # Each marker labelled with its quantile, in the legend as its campaign's
                # "life table" entry: no marker on the plot without a name.
                "mode": "markers+text",
                "name": f"{label}: life table (1, 10, 50, 90, 99 %)",
                "legendgroup": label,
                "x": [100.0 * float(k) for k in keys],
                "y": lives,
                "marker": {"size": 8, "symbol": "circle-open", "line": {"width": 2}, **paint},
                "text": [f"{100 * float(k):g} %" for k in keys],
                "textposition": "top center",
                "textfont": {"size": 10, **paint},
                # The 1 % and 99 % labels sit at the plot's edges: drawn, not clipped.
                "cliponaxis": False,
                "customdata": [engineering(v) for v in lives],
                "hovertemplate": "%{text}: %{customdata} km<extra>" + label + "</extra>",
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
                "automargin": True,
            },
            "yaxis": {
                "type": "log",
                "title": {"text": "mean fatigue life M_fl (km)"},
                **AXIS_STYLE,
            },
            "legend": LEGEND_BELOW,
        },
    }


SPECTRUM_QUANTILES: tuple[float, ...] = (0.5, 0.9, 0.99)
"""Customers whose range-exceedance spectra a campaign shows: the median, 90 % and 99 % ones."""

_QUANTILE_DASHES = ("dot", "dash", "solid")


def quantile_customer_spectra(
    result: CampaignResult, criterion: str, quantiles: Sequence[float] = SPECTRUM_QUANTILES
) -> list[dict[str, Any]]:
    """Return the range-exceedance spectrum of each quantile customer of one criterion.

    Each quantile's customer is a real virtual customer (nearest rank,
    `roadload.CampaignResult.quantile_customer`), its spectrum its profiles' spectra weighted by
    its usage and extrapolated to the mileage (`roadload.CampaignResult.customer_spectrum`).

    Returns
    -------
    list of dict
        Per quantile: ``quantile``, ``customer``, ``simulated_customer``, ``damage`` (its
        stored, exact pseudo-damage), ``damage_from_spectrum`` (recomputed from the counts at
        the campaign's β: the binning error is their ratio), ``range_low`` and ``range_high``
        (bin edges, signal unit; the underflow and overflow bins are the first and last),
        ``cycles`` per bin and ``cycles_at_or_above`` each bin's lower edge, over the mileage.
    """
    beta = result.settings.basquin_beta
    out = []
    for q in quantiles:
        c = result.quantile_customer(q, criterion)
        spectrum = result.customer_spectrum(c, criterion)
        edges = spectrum.bins.edges
        low = np.concatenate([[0.0], edges])
        high = np.concatenate([edges, [np.inf]])
        above = np.cumsum(spectrum.counts[::-1])[::-1]
        out.append(
            {
                "quantile": float(q),
                "customer": c,
                "simulated_customer": int(result.customer_simulation[c]),
                "damage": float(result.customers[criterion][c]),
                "damage_from_spectrum": float(spectrum.damage(beta)),
                "range_low": low,
                "range_high": high,
                "cycles": spectrum.counts,
                "cycles_at_or_above": above,
            }
        )
    return out


def exceedance_figure(
    result: CampaignResult, criterion: str, *, color: str | None = None
) -> Figure:
    """Return the cumulative range-exceedance spectra of the 50 / 90 / 99 % customers, log-log.

    As durability engineers read a load spectrum: cycles (at the target mileage) whose range is
    at or above a level, against the level. One trace per quantile customer, in the campaign's
    colour, told apart by dash and legend; only the levels some cycle reaches are drawn (the
    counts fall to 0 above the largest range, which a log axis cannot show).
    """
    unit = OUTPUT_UNITS.get(criterion, "signal unit")
    data = []
    for entry, dash in zip(
        quantile_customer_spectra(result, criterion), _QUANTILE_DASHES, strict=True
    ):
        levels, above = entry["range_low"][1:], entry["cycles_at_or_above"][1:]
        keep = above > 0
        q = entry["quantile"]
        data.append(
            {
                "type": "scatter",
                "mode": "lines",
                "name": f"{100 * q:g} % customer (#{entry['customer']})",
                "x": _floats(levels[keep]),
                "y": _floats(above[keep]),
                "line": {
                    "dash": dash,
                    "shape": "hv",
                    **({} if color is None else {"color": color}),
                },
                "hovertemplate": "range ≥ %{x:.3s} " + unit + ": %{y:.3s} cycles<extra>"
                f"{100 * q:g} %</extra>",
            }
        )
    mileage = result.settings.mileage_km
    return {
        "data": data,
        "layout": {
            "title": {"text": f"Range exceedance of {criterion} at {engineering(mileage)} km"},
            "xaxis": {
                "title": {"text": f"rainflow range ({unit})"},
                "type": "log",
                "exponentformat": "power",
                **AXIS_STYLE,
            },
            "yaxis": {
                "title": {"text": "cycles with range at or above"},
                "type": "log",
                "exponentformat": "power",
                **AXIS_STYLE,
            },
            "legend": LEGEND_BELOW,
        },
    }


def spectra_csv(result: CampaignResult, quantiles: Sequence[float] = SPECTRUM_QUANTILES) -> str:
    """Return every criterion's quantile-customer spectra as CSV (one row per bin)."""
    lines = [
        "criterion,quantile,customer,simulated_customer,range_low,range_high,cycles,"
        "cycles_at_or_above"
    ]
    for criterion in result.settings.criteria:
        for entry in quantile_customer_spectra(result, criterion, quantiles):
            who = f"{entry['quantile']!r},{entry['customer']},{entry['simulated_customer']}"
            head = f"{criterion},{who}"
            for row in zip(
                entry["range_low"],
                entry["range_high"],
                entry["cycles"],
                entry["cycles_at_or_above"],
                strict=True,
            ):
                lines.append(head + "," + ",".join(repr(float(v)) for v in row))
    return "\n".join(lines) + "\n"


def _range_rows(edges: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], list[str]]:
    """Return range edges a log axis can draw, and each row's label.

    A matrix whose first edge is 0 (the cycles below the spectra's lowest bin) has a first row
    no log axis reaches: it is drawn one coarse bin deep below its upper edge, and its label
    says "< x" so that the drawing does not pass for a measured lower bound.
    """
    drawn = np.asarray(edges, dtype=np.float64).copy()
    labels = [f"{engineering(lo)} – {engineering(hi)}" for lo, hi in itertools.pairwise(edges)]
    if drawn[0] == 0.0:
        ratio = drawn[2] / drawn[1] if drawn.size > 2 else 10.0 ** (1 / 10)
        drawn[0] = drawn[1] / ratio
        labels[0] = f"< {engineering(float(edges[1]))}"
    return drawn, labels


def range_mean_figure(
    matrix: RangeMeanMatrix,
    *,
    quantile: float,
    mileage_km: float,
    color: str | None = None,
) -> Figure:
    """Return the range × mean rainflow matrix of one customer as a Plotly heatmap.

    x is the cycle mean, y the range on a log axis, both as the matrix's bin edges (bricks);
    the colour is log10 of the cycles over the target mileage (Plotly has no logarithmic colour
    scale), its bar ticked at the powers of ten; empty cells are left blank, and the hover
    gives each cell's bins and cycles. The colour scale runs from a pale to the full campaign
    colour, so the figure reads as the campaign's beside its other plots. A first range row
    from 0 (cycles below the spectra's lowest bin) is drawn one bin deep (`_range_rows`).
    """
    unit = matrix.unit
    counts = matrix.counts
    y_edges, y_labels = _range_rows(matrix.range_edges)
    means = matrix.mean_edges
    x_labels = [f"{engineering(lo)} – {engineering(hi)}" for lo, hi in itertools.pairwise(means)]
    with np.errstate(divide="ignore"):
        logs = np.where(counts > 0.0, np.log10(np.where(counts > 0.0, counts, 1.0)), np.nan)
    z = [[None if np.isnan(v) else float(v) for v in row] for row in logs]
    text = [
        [
            f"range {y_labels[i]} {unit}<br>mean {x_labels[j]} {unit}<br>"
            f"{engineering(float(counts[i, j]))} cycles"
            for j in range(counts.shape[1])
        ]
        for i in range(counts.shape[0])
    ]
    filled = logs[np.isfinite(logs)]
    low = math.floor(float(filled.min())) if filled.size else 0
    high = math.ceil(float(filled.max())) if filled.size else 1
    decades = list(range(low, max(high, low + 1) + 1))
    full = color if color is not None else CAMPAIGN_PALETTE[0]
    trace = {
        "type": "heatmap",
        "name": f"{100 * quantile:g} % customer (#{matrix.customer})",
        "x": _floats(means),
        "y": _floats(y_edges),
        "z": z,
        "zmin": decades[0],
        "zmax": decades[-1],
        "text": text,
        "hoverinfo": "text",
        "hoverongaps": False,
        "colorscale": [[0.0, _translucent(full, 0.12)], [1.0, full]],
        "colorbar": {
            "title": {"text": "cycles"},
            "tickvals": decades,
            "ticktext": [f"10{str(d).translate(_SUPERSCRIPT)}" for d in decades],
        },
    }
    return {
        "data": [trace],
        "layout": {
            # Two lines: one would be cut in a half-width plot of the dashboard's grid.
            "title": {
                "text": f"Range × mean of {matrix.criterion}<br>the {100 * quantile:g} % "
                f"customer (#{matrix.customer}) at {engineering(mileage_km)} km"
            },
            "xaxis": {"title": {"text": f"cycle mean ({unit})"}, **AXIS_STYLE},
            "yaxis": {"title": {"text": f"rainflow range ({unit})"}, "type": "log", **AXIS_STYLE},
        },
    }


def range_mean_csv(matrix: RangeMeanMatrix) -> str:
    """Return a range × mean matrix as CSV, one row per cell (empty ones too), ranges first.

    Columns ``range_low, range_high, mean_low, mean_high, cycles``: the cell's bins in the
    criterion's unit (a first ``range_low`` of 0 is the row of the cycles below the spectra's
    lowest bin) and its cycles over the target mileage, every value as Python's repr (the
    float64 itself).
    """
    lines = ["range_low,range_high,mean_low,mean_high,cycles"]
    r, m = matrix.range_edges, matrix.mean_edges
    for i in range(matrix.counts.shape[0]):
        for j in range(matrix.counts.shape[1]):
            values = (r[i], r[i + 1], m[j], m[j + 1], matrix.counts[i, j])
            lines.append(",".join(repr(float(v)) for v in values))
    return "\n".join(lines) + "\n"
