"""Plotly figure of a schedule: target and schedule range-exceedance spectra, per criterion.

A pure function, as `roadload_service.campaigns.plots`: schedule.json in, a JSON-ready
``{"data": [...], "layout": {...}}`` out.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from roadload import OUTPUT_UNITS
from roadload_service.campaigns.plots import Figure, engineering

TARGET_COLOR = "#1f77b4"
SCHEDULE_COLOR = "#d62728"

VERTICAL_GAP = 0.2
"""Fraction of the figure's height between two criteria's subplots (room for the upper one's
x-axis ticks and title, and the lower one's heading)."""


def _positive_pairs(
    cycles: Sequence[Any], levels: Sequence[Any]
) -> tuple[list[float], list[float]]:
    """Return the (cycles, range) points a log-log plot can show: both above zero."""
    xs: list[float] = []
    ys: list[float] = []
    for n, r in zip(cycles, levels, strict=True):
        n, r = float(n), float(r)
        if n > 0 and r > 0:
            xs.append(n)
            ys.append(r)
    return xs, ys


def spectra_figure(doc: Mapping[str, Any]) -> Figure:
    """Return the exceedance spectra of a schedule's target and of the schedule, overlaid.

    Parameters
    ----------
    doc : mapping
        A schedule.json document (`roadload.ScheduleResult.to_dict`): ``spectra`` holds per
        criterion the range levels (``edges``, the criterion's unit) and the cycles at or above
        each level of the target and of the schedule (Σ laps × one lap's spectrum).

    Returns
    -------
    dict
        Plotly figure, one subplot per criterion stacked vertically, each with two step lines
        (target, schedule): cumulative cycles on a log x axis, range on a log y axis, as load
        spectra are drawn in durability engineering. Levels with no cycle are left out (no
        logarithm).
    """
    criteria = [str(c) for c in doc.get("criteria") or doc["spectra"].keys()]
    count = len(criteria)
    height = (1.0 - VERTICAL_GAP * (count - 1)) / count
    data: list[dict[str, Any]] = []
    layout: dict[str, Any] = {
        "title": {
            "text": f"Load spectra: target ({doc.get('target_mode', 'customer')}, "
            f"q = {float(doc.get('quantile', 0)):g}) and schedule "
            f"({engineering(float(doc['test_km']))} test km)"
        },
        "height": max(360, 300 * count),
        "legend": {"orientation": "h", "y": -0.08},
        "hovermode": "closest",
        "annotations": [],
    }
    for k, criterion in enumerate(criteria):
        spectrum = doc["spectra"][criterion]
        suffix = "" if k == 0 else str(k + 1)
        levels = spectrum["edges"]
        for key, label, color in (
            ("target_exceedance", "target", TARGET_COLOR),
            ("schedule_exceedance", "schedule", SCHEDULE_COLOR),
        ):
            xs, ys = _positive_pairs(spectrum[key], levels)
            data.append(
                {
                    "type": "scatter",
                    "mode": "lines",
                    "line": {"shape": "hv", "color": color, "dash": "dot" if k % 2 else "solid"},
                    "name": f"{label}: {criterion}",
                    "legendgroup": label,
                    "x": xs,
                    "y": ys,
                    "xaxis": f"x{suffix}",
                    "yaxis": f"y{suffix}",
                    "hovertemplate": f"{label}<br>%{{x:.3g}} cycles ≥ %{{y:.3g}}<extra></extra>",
                }
            )
        top = 1.0 - k * (height + VERTICAL_GAP)
        unit = OUTPUT_UNITS.get(criterion, "signal unit")
        layout[f"xaxis{suffix}"] = {
            "type": "log",
            "title": {"text": "cycles at or above the range"},
            "anchor": f"y{suffix}",
        }
        layout[f"yaxis{suffix}"] = {
            "type": "log",
            "title": {"text": f"range, {unit}"},
            "domain": [max(0.0, top - height), top],
            "anchor": f"x{suffix}",
        }
        # Each subplot headed by its criterion (the axis titles give the units only).
        layout["annotations"].append(
            {
                "text": f"<b>{criterion}</b>",
                "xref": "paper",
                "yref": "paper",
                "x": 0.0,
                "y": top,
                "xanchor": "left",
                "yanchor": "bottom",
                "showarrow": False,
            }
        )
    return {"data": data, "layout": layout}
