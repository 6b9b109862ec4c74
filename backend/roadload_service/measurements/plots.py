"""The Plotly figure of a recording's raw channels, shown before a channel map is chosen.

A pure function, as `roadload_service.estimations.plots`: thinned channels in (what the parser
child's `roadload_service.measurements.parsing.preview` sent), a JSON-ready figure out.
"""

from __future__ import annotations

from typing import Any

Figure = dict[str, Any]

PREVIEW_BUCKETS = 1000
"""Spans each channel is thinned to (a min and a max each): at most 2000 points a channel."""

_GAP = 0.02  # fraction of the figure's height between two channels' panels


def raw_channels_figure(preview: dict[str, Any], filename: str) -> Figure:
    """Return one panel per channel, stacked on a shared time axis.

    Parameters
    ----------
    preview : dict
        ``{"channels": [{"name", "unit", "time_s", "values"}, ...]}``, values in the file's
        units, time in s.
    filename : str
        The upload's name, for the title.

    Returns
    -------
    dict
        ``{"data": [...], "layout": {...}}``: trace k on y-axis k, titled with the channel's
        name and unit, so that a travel in mm and a speed in km/h each get their own scale.
    """
    channels = preview["channels"]
    n = max(len(channels), 1)
    height = (1.0 - _GAP * (n - 1)) / n
    data: list[dict[str, Any]] = []
    layout: dict[str, Any] = {
        "title": {"text": f"Raw channels of {filename} (file units, before mapping)"},
        "showlegend": False,
        "height": max(260, 150 * n),
        "margin": {"l": 90, "r": 20, "t": 50, "b": 50},
        "xaxis": {"title": {"text": "time (s)"}, "anchor": f"y{n if n > 1 else ''}"},
    }
    for k, ch in enumerate(channels):
        axis = "" if k == 0 else str(k + 1)
        top = 1.0 - k * (height + _GAP)
        unit = f" ({ch['unit']})" if ch["unit"] else ""
        data.append(
            {
                "type": "scattergl",
                "mode": "lines",
                "name": ch["name"],
                "x": ch["time_s"],
                "y": ch["values"],
                "xaxis": "x",
                "yaxis": f"y{axis}",
                "line": {"width": 1},
                "hovertemplate": f"%{{y:.4g}}{unit}<br>t = %{{x:.3f}} s",
            }
        )
        layout[f"yaxis{axis}"] = {
            "domain": [max(top - height, 0.0), top],
            "title": {"text": f"{ch['name']}{unit}", "font": {"size": 11}},
            "automargin": True,
        }
    return {"data": data, "layout": layout}
