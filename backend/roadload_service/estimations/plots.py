"""Plotly figures of an estimated road (METHOD.md §9, paper figures 2 and 3).

Pure functions: a profile in, a JSON-ready Plotly figure ``{"data": [...], "layout": {...}}``
out, plain lists (as `roadload_service.campaigns.plots`), no database and no files.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import numpy.typing as npt

from roadload import ISO_CLASS_BOUNDS, ISO_CLASS_GEOMETRIC_MEAN, iso8608_psd, welch_psd

Figure = dict[str, Any]

BAND_PER_M: tuple[float, float] = (0.05, 1.0)
"""Band where a road estimated from vehicle responses is trusted (paper §3.2), cycles/m."""

MAX_PROFILE_POINTS = 5000
"""Most points of the profile plot; longer profiles are reduced to a min/max envelope."""

PLOT_RANGE_PER_M: tuple[float, float] = (0.01, 5.0)
"""Spatial frequencies shown on the PSD plot, cycles/m."""


def _floats(values: npt.ArrayLike) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=np.float64).ravel()]


def psd_figure(heights: npt.NDArray[np.float64], step_m: float, s0_m3: float) -> Figure:
    """Return the estimate's PSD against the fitted ISO line and the ISO 8608 class bands.

    Parameters
    ----------
    heights : numpy.ndarray, shape (n,)
        The estimated profile, m.
    step_m : float
        Its spatial step, m.
    s0_m3 : float
        The S0 fitted over `BAND_PER_M`, m³.

    Notes
    -----
    Welch segments of 500 m (at most half the profile), the resolution the identification
    uses; the trusted band is shaded, outside it the estimate is drawn dotted.
    """
    length = heights.size * step_m
    segment = min(500.0, length / 2.0)
    n, gd = welch_psd(heights, step_m, segment_length_m=segment)
    keep = (n >= PLOT_RANGE_PER_M[0]) & (n <= PLOT_RANGE_PER_M[1])
    n, gd = n[keep], gd[keep]
    inside = (n >= BAND_PER_M[0]) & (n <= BAND_PER_M[1])
    line_n = np.geomspace(PLOT_RANGE_PER_M[0], PLOT_RANGE_PER_M[1], 60)
    data: list[dict[str, Any]] = []
    # Class boundaries as lines S0_bound (n/n0)^-2, labelled with the class they begin.
    for letter, (lower, _upper) in ISO_CLASS_BOUNDS.items():
        if lower <= 0.0:
            continue
        data.append(
            {
                "type": "scatter",
                "mode": "lines",
                "name": f"ISO {letter} lower bound",
                "legendgroup": "iso",
                "showlegend": letter == "B",
                "x": _floats(line_n),
                "y": _floats(iso8608_psd(line_n, lower)),
                "line": {"color": "rgba(120,120,120,0.5)", "width": 1},
                "hovertemplate": f"class {letter} from S0 = {lower:.3g} m³<extra></extra>",
            }
        )
    data.append(
        {
            "type": "scatter",
            "mode": "lines",
            "name": "estimate (outside 0.05–1 m⁻¹)",
            "x": _floats(n),
            # None (JSON null) breaks the line where the other trace is drawn.
            "y": [None if i else float(g) for i, g in zip(inside, gd, strict=True)],
            "line": {"dash": "dot", "color": "#1f77b4"},
        }
    )
    data.append(
        {
            "type": "scatter",
            "mode": "lines",
            "name": "estimate",
            "x": _floats(n),
            "y": [None if not i else float(g) for i, g in zip(inside, gd, strict=True)],
            "line": {"color": "#1f77b4"},
        }
    )
    data.append(
        {
            "type": "scatter",
            "mode": "lines",
            "name": f"fitted ISO line, S0 = {s0_m3:.3g} m³",
            "x": _floats(line_n),
            "y": _floats(iso8608_psd(line_n, s0_m3)),
            "line": {"color": "#d62728", "dash": "dash"},
        }
    )
    # Each class's letter inside its band, the letters side by side: the bands are 0.6 decades
    # apart vertically, which on a PSD axis of ten decades or more put one column of letters
    # on top of each other. Class k + 1 has 4 × the S0 of class k and Gd ∝ S0 n⁻², so moving
    # each next letter to 2 × the frequency keeps all of them at one height, 0.3 decades apart
    # in x (class A at 0.015 m⁻¹, H at 1.9 m⁻¹).
    label_n = PLOT_RANGE_PER_M[0] * 1.5
    annotations = [
        {
            "x": float(np.log10(label_n * 2.0**i)),
            "y": float(np.log10(iso8608_psd(np.array([label_n * 2.0**i]), mean)[0])),
            "xref": "x",
            "yref": "y",
            "text": letter,
            "showarrow": False,
            "font": {"color": "rgba(90,90,90,0.8)"},
        }
        for i, (letter, mean) in enumerate(ISO_CLASS_GEOMETRIC_MEAN.items())
    ]
    layout = {
        "title": {"text": "Estimated road: displacement PSD"},
        "annotations": annotations,
        "xaxis": {"title": {"text": "spatial frequency n (cycles/m)"}, "type": "log"},
        "yaxis": {"title": {"text": "Gd(n) (m³)"}, "type": "log", "exponentformat": "power"},
        "shapes": [
            {
                "type": "rect",
                "xref": "x",
                "yref": "paper",
                "x0": BAND_PER_M[0],
                "x1": BAND_PER_M[1],
                "y0": 0,
                "y1": 1,
                "fillcolor": "rgba(31,119,180,0.07)",
                "line": {"width": 0},
            }
        ],
    }
    return {"data": data, "layout": layout}


def profile_figure(heights: npt.NDArray[np.float64], step_m: float) -> Figure:
    """Return the estimated profile against distance, decimated to a min/max envelope.

    Up to `MAX_PROFILE_POINTS` samples are drawn as they are; longer profiles are cut into
    ``MAX_PROFILE_POINTS / 2`` buckets whose minimum and maximum are drawn, so no peak is lost
    (plain striding would drop them).
    """
    n = heights.size
    x = np.arange(n) * step_m
    decimated = n > MAX_PROFILE_POINTS
    if decimated:
        buckets = MAX_PROFILE_POINTS // 2
        edges = np.linspace(0, n, buckets + 1).astype(np.int64)
        xs: list[float] = []
        ys: list[float] = []
        for a, b in itertools.pairwise(edges):
            part = heights[a:b]
            lo, hi = int(np.argmin(part)) + a, int(np.argmax(part)) + a
            for k in sorted((lo, hi)):
                xs.append(float(x[k]))
                ys.append(float(heights[k]))
    else:
        xs, ys = _floats(x), _floats(heights)
    return {
        "data": [
            {
                # SVG, not WebGL: at most a few thousand points, and clients without a GPU
                # (headless browsers, remote desktops) would get an empty plot.
                "type": "scatter",
                "mode": "lines",
                "name": "estimated road",
                "x": xs,
                "y": [1000.0 * v for v in ys],
                "line": {"width": 1},
            }
        ],
        "layout": {
            "title": {
                "text": "Estimated road profile"
                + (f" (min/max envelope of {n} samples)" if decimated else "")
            },
            "xaxis": {"title": {"text": "distance (m)"}},
            "yaxis": {"title": {"text": "height (mm)"}},
            "meta": {"samples": n, "points": len(xs), "decimated": decimated},
        },
    }
