"""Static SVG of the service's Plotly figures, for reports that print and need no script.

plotly.py exports static images only through kaleido (not installed, and a browser process per
image); plotly.js inlined would make every report ~4.6 MB and draw nothing without scripts.
This draws the subset of Plotly's figure format that `roadload_service.campaigns.plots`,
`roadload_service.studies.plots` and `roadload_service.schedules.plots` produce: scatter traces
(lines, markers, ``fill: toself``, ``fill: tonexty``, asymmetric ``error_x``, step lines
``line.shape: hv`` and ``vh``), grouped vertical bars and horizontal bars with
``error_x``; linear, log and categorical axes, ``range``, ``tickmode: array``,
``autorange: reversed``; a title and a legend below the plot (it covers no data).
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from html import escape, unescape
from typing import Any

from roadload_service.reports.numbers import eng, power_of_ten

COLORWAY: tuple[str, ...] = (
    "#636efa",
    "#EF553B",
    "#00cc96",
    "#ab63fa",
    "#FFA15A",
    "#19d3f3",
    "#FF6692",
    "#B6E880",
    "#FF97FF",
    "#FECB52",
)
"""Plotly's default colour sequence, by trace index: the dashboard's colours of the same figure."""

WIDTH_PX = 680
"""Figure width: the text width of an A4 page with 15 mm margins at CSS's 96 px per inch."""
HEIGHT_PX = 390
"""Plot height without the legend: two figures with legends and captions fit one A4 page."""

CHAR_PX = 6.6
"""Mean advance of an 11 px sans-serif character, to lay out legend entries and margins."""

_DASHES = {"dash": "6 4", "dot": "2 3", "dashdot": "6 3 2 3"}


@dataclass(frozen=True)
class _Axis:
    """One axis' mapping from data to pixels: linear in the value, its log10 or a category."""

    low: float
    high: float
    pixel_low: float
    pixel_high: float
    log: bool
    categories: tuple[str, ...] = ()

    def position(self, value: Any) -> float | None:
        """Return the pixel of ``value``, or None when it cannot be drawn (≤ 0 on a log axis)."""
        if self.categories:
            try:
                v = float(self.categories.index(str(value)))
            except ValueError:
                return None
        else:
            try:
                v = float(value)
            except (TypeError, ValueError):
                return None
            if self.log:
                if not v > 0:
                    return None
                v = math.log10(v)
        if not math.isfinite(v):
            return None
        span = self.high - self.low or 1.0
        return self.pixel_low + (v - self.low) / span * (self.pixel_high - self.pixel_low)


def _color(trace: Mapping[str, Any], index: int) -> str:
    for owner in ("line", "marker"):
        color = trace.get(owner, {}).get("color")
        if isinstance(color, str):
            return color
    return COLORWAY[index % len(COLORWAY)]


def _floats(values: Sequence[Any]) -> list[float]:
    out = []
    for v in values:
        try:
            out.append(float(v))
        except (TypeError, ValueError):
            continue
    return [v for v in out if math.isfinite(v)]


def _errors(trace: Mapping[str, Any], n: int) -> tuple[list[float], list[float]] | None:
    error = trace.get("error_x")
    if not error:
        return None
    plus = [float(v) for v in error.get("array", [])][:n]
    minus = [float(v) for v in error.get("arrayminus", plus)][:n]
    plus += [0.0] * (n - len(plus))
    minus += [0.0] * (n - len(minus))
    return plus, minus


def _is_horizontal_bar(trace: Mapping[str, Any]) -> bool:
    return trace.get("type") == "bar" and trace.get("orientation") == "h"


def _categories(traces: Sequence[Mapping[str, Any]], key: str) -> tuple[str, ...]:
    """Return the category labels of an axis (bar categories), in first-seen order."""
    seen: dict[str, None] = {}
    for trace in traces:
        if trace.get("type") != "bar":
            continue
        if (key == "x") == (not _is_horizontal_bar(trace)):
            for value in trace.get(key, []):
                seen.setdefault(str(value), None)
    return tuple(seen)


def _extent(
    traces: Sequence[Mapping[str, Any]], key: str, layout_axis: Mapping[str, Any], log: bool
) -> tuple[float, float]:
    """Return the axis range in axis units (log10 of the value on a log axis)."""
    given = layout_axis.get("range")
    if given is not None and len(given) == 2:
        return float(given[0]), float(given[1])
    values: list[float] = []
    for trace in traces:
        data = _floats(trace.get(key, []))
        values += data
        errors = _errors(trace, len(data)) if key == "x" else None
        if errors is not None:
            values += [v + p for v, p in zip(data, errors[0], strict=True)]
            values += [v - m for v, m in zip(data, errors[1], strict=True)]
        if trace.get("type") == "bar" and not log:
            values.append(0.0)  # bars start at zero
    if log:
        values = [math.log10(v) for v in values if v > 0]
    if not values:
        return (0.0, 1.0)
    low, high = min(values), max(values)
    if high - low < 1e-12:
        low, high = low - 0.5, high + 0.5
    pad = 0.05 * (high - low)
    if layout_axis.get("rangemode") == "tozero" and low >= 0:
        return 0.0, high + pad
    return low - pad, high + pad


def _nice_step(span: float, count: int = 6) -> float:
    raw = span / count
    power = 10.0 ** math.floor(math.log10(raw))
    for factor in (1.0, 2.0, 2.5, 5.0, 10.0):
        if raw <= factor * power:
            return factor * power
    return 10.0 * power


def _ticks(axis: _Axis, layout_axis: Mapping[str, Any]) -> list[tuple[float, str]]:
    """Return (pixel, label) of an axis' ticks."""
    low, high = min(axis.low, axis.high), max(axis.low, axis.high)
    out: list[tuple[float, str]] = []
    if axis.categories:
        for label in axis.categories:
            pixel = axis.position(label)
            if pixel is not None:
                out.append((pixel, label))
        return out
    if layout_axis.get("tickmode") == "array":
        for value, label in zip(
            layout_axis.get("tickvals", []), layout_axis.get("ticktext", []), strict=False
        ):
            v = math.log10(float(value)) if axis.log else float(value)
            if low - 1e-9 <= v <= high + 1e-9:
                pixel = axis.position(value)
                if pixel is not None:
                    out.append((pixel, str(label)))
        return out
    if axis.log:
        first, last = math.ceil(low - 1e-9), math.floor(high + 1e-9)
        stride = max(1, math.ceil((last - first + 1) / 8))  # at most 8 decades labelled
        for exponent in range(first, last + 1, stride):
            pixel = axis.position(10.0**exponent)
            if pixel is not None:
                out.append((pixel, power_of_ten(exponent)))
        if last - first < 2:  # less than two decades: 2 and 5 of each decade too
            for exponent in range(first - 1, last + 1):
                for factor in (2.0, 5.0):
                    value = factor * 10.0**exponent
                    if low <= math.log10(value) <= high:
                        pixel = axis.position(value)
                        if pixel is not None:
                            out.append((pixel, eng(value, 2)))
        return out
    step = _nice_step(high - low)
    value = math.ceil(low / step) * step
    while value <= high + 1e-9 * step:
        pixel = axis.position(value)
        if pixel is not None:
            out.append((pixel, eng(0.0 if abs(value) < 1e-9 * step else value, 3)))
        value += step
    return out


_BREAK = re.compile(r"<br\s*/?>", re.IGNORECASE)
_SUP = re.compile(r"<sup>(.*?)</sup>", re.IGNORECASE | re.DOTALL)
_TAG = re.compile(r"<[^>]*>")
_SUPERSCRIPT = str.maketrans("0123456789-+", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻⁺")


def text_lines(text: str) -> list[str]:
    """Return Plotly's text markup as plain lines.

    ``<br>`` splits lines, ``<sup>`` digits are raised, other tags dropped, entities decoded.
    """
    text = _SUP.sub(lambda m: m.group(1).translate(_SUPERSCRIPT), text)
    return [unescape(_TAG.sub("", line)).strip() for line in _BREAK.split(text)]


def _text(x: float, y: float, text: str, attrs: str = "", step: float = 13.0) -> str:
    """Return a ``<text>`` of one or more lines (`text_lines`), the first at (x, y)."""
    lines = text_lines(text)
    spans = "".join(
        f'<tspan x="{x:.1f}" dy="{0 if i == 0 else step:g}">{escape(line)}</tspan>'
        for i, line in enumerate(lines)
    )
    return f'<text x="{x:.1f}" y="{y:.1f}"{attrs}>{spans}</text>'


def _title_of(item: Mapping[str, Any] | None) -> str:
    if not item:
        return ""
    title = item.get("title", "")
    if isinstance(title, Mapping):
        return str(title.get("text", ""))
    return str(title)


def _legend_rows(names: Sequence[str], width: float) -> list[list[str]]:
    rows: list[list[str]] = []
    used = width
    for name in names:
        entry = 28 + CHAR_PX * len(name) + 16
        if used + entry > width and (not rows or rows[-1]):
            rows.append([])
            used = 0.0
        rows[-1].append(name)
        used += entry
    return rows


def figure_svg(
    figure: Mapping[str, Any],
    *,
    ident: str = "figure",
    width: int = WIDTH_PX,
    height: int = HEIGHT_PX,
) -> str:
    """Return a Plotly figure drawn as a standalone ``<svg>`` element.

    Parameters
    ----------
    figure : mapping
        ``{"data": [...], "layout": {...}}`` in the subset this module's docstring lists.
    ident : str
        Unique among the page's figures: names the plot area's clip path (one id space per
        page).
    width, height : int
        Size of the plot with its axes and title, px; the legend adds rows below.

    Returns
    -------
    str
        An ``<svg>`` element with a ``<title>`` (the figure's), sized in px and by viewBox.
    """
    traces = [t for t in figure.get("data", []) if t.get("visible", True) is not False]
    clip = escape(f"{ident}-clip")
    layout = figure.get("layout", {})
    xlayout, ylayout = layout.get("xaxis", {}), layout.get("yaxis", {})
    title = _title_of(layout)
    legend_names = [
        str(t.get("name", ""))
        for t in traces
        if t.get("showlegend", True) is not False and t.get("name")
    ]
    if layout.get("showlegend") is False:
        legend_names = []
    y_categories = _categories(traces, "y")
    x_categories = _categories(traces, "x")
    xlines = len(text_lines(_title_of(xlayout)))
    ylines = len(text_lines(_title_of(ylayout)))
    # Room for the y tick labels (up to ~8 characters) and one line per y title line.
    left = 58.0 + 14.0 * ylines
    if y_categories:  # long category labels on the left (the tornado's factor=level)
        left = min(0.45 * width, 16 + CHAR_PX * max(len(c) for c in y_categories))
    right, top = 20.0, 16.0 + 22.0 * len(text_lines(title)) if title else 14.0
    # Category labels wider than their band are written at 45°, below the axis.
    label_room = 0.0
    rotate_x = bool(x_categories) and (
        sum(CHAR_PX * len(c) + 8 for c in x_categories) > width - left - right
    )
    if rotate_x:
        label_room = 0.72 * CHAR_PX * max(len(c) for c in x_categories)
    bottom = 38.0 + 13.0 * xlines + label_room
    rows = _legend_rows(legend_names, width - 2 * right)
    height += int(label_room)
    total_height = height + 18 * len(rows) + (8 if rows else 0)
    xlog, ylog = xlayout.get("type") == "log", ylayout.get("type") == "log"
    xlow, xhigh = (
        (-0.5, len(x_categories) - 0.5) if x_categories else _extent(traces, "x", xlayout, xlog)
    )
    ylow, yhigh = (
        (-0.5, len(y_categories) - 0.5) if y_categories else _extent(traces, "y", ylayout, ylog)
    )
    x = _Axis(xlow, xhigh, left, width - right, xlog, x_categories)
    ytop, ybottom = top, height - bottom
    reversed_y = ylayout.get("autorange") == "reversed"
    y = _Axis(
        ylow,
        yhigh,
        ytop if reversed_y else ybottom,
        ybottom if reversed_y else ytop,
        ylog,
        y_categories,
    )
    parts: list[str] = [
        # No xmlns: inline in HTML, the parser puts <svg> in the SVG namespace itself.
        f'<svg class="plot" width="{width}" '
        f'height="{total_height}" viewBox="0 0 {width} {total_height}" role="img" '
        'font-family="Helvetica, Arial, sans-serif" font-size="11">',
        f"<title>{escape(' '.join(text_lines(title)) or 'figure')}</title>",
        f'<rect x="0" y="0" width="{width}" height="{total_height}" fill="#fff"/>',
        f'<defs><clipPath id="{clip}"><rect x="{left}" y="{ytop}" '
        f'width="{width - right - left}" height="{ybottom - ytop}"/></clipPath></defs>',
    ]
    if title:
        parts.append(_text(width / 2, 22, title, ' text-anchor="middle" font-size="14"'))
    parts += _grid_and_axes(
        x, y, xlayout, ylayout, (ytop, ybottom, left, width - right), rotate_x, label_room
    )
    parts.append(f'<g clip-path="url(#{clip})">')
    previous: list[tuple[float, float]] = []
    bar_traces = [i for i, t in enumerate(traces) if t.get("type") == "bar"]
    for index, trace in enumerate(traces):
        color = _color(trace, index)
        if trace.get("type") == "bar":
            slot = (bar_traces.index(index), len(bar_traces))
            parts += _bars(trace, slot, color, x, y)
            continue
        points = _points(trace, x, y)
        parts += _scatter(trace, points, previous, color, (x, y))
        previous = points
    parts.append("</g>")
    parts += _legend(traces, legend_names, rows, right, height + 6)
    parts.append("</svg>")
    return "\n".join(parts)


def _grid_and_axes(
    x: _Axis,
    y: _Axis,
    xlayout: Mapping[str, Any],
    ylayout: Mapping[str, Any],
    box: tuple[float, float, float, float],
    rotate_x: bool,
    label_room: float,
) -> list[str]:
    """Draw the plot area, grid, tick labels and axis titles.

    ``box`` is (top, bottom, left, right) of the plot area, px.
    """
    ytop, ybottom, xleft, xright = box
    parts = [
        f'<rect x="{xleft}" y="{ytop}" width="{xright - xleft}" height="{ybottom - ytop}" '
        'fill="#f4f6fa" stroke="#888" stroke-width="0.8"/>'
    ]
    for pixel, label in _ticks(x, xlayout):
        ty = ybottom + 14
        anchor = (
            f' text-anchor="end" transform="rotate(-45 {pixel:.1f} {ty:.1f})"'
            if rotate_x
            else ' text-anchor="middle"'
        )
        parts.append(
            f'<line x1="{pixel:.1f}" y1="{ytop}" x2="{pixel:.1f}" y2="{ybottom}" '
            'stroke="#fff" stroke-width="1"/>'
            f'<text x="{pixel:.1f}" y="{ty:.1f}"{anchor}>{escape(label)}</text>'
        )
    for pixel, label in _ticks(y, ylayout):
        parts.append(
            f'<line x1="{xleft}" y1="{pixel:.1f}" x2="{xright}" y2="{pixel:.1f}" '
            'stroke="#fff" stroke-width="1"/>'
            f'<text x="{xleft - 5}" y="{pixel + 4:.1f}" text-anchor="end">{escape(label)}</text>'
        )
    if xlayout.get("zeroline") and not x.log and not x.categories:
        zero = x.position(0.0)
        if zero is not None and xleft <= zero <= xright:
            parts.append(
                f'<line x1="{zero:.1f}" y1="{ytop}" x2="{zero:.1f}" y2="{ybottom}" '
                'stroke="#444" stroke-width="1.2"/>'
            )
    xtitle, ytitle = _title_of(xlayout), _title_of(ylayout)
    if xtitle:
        parts.append(
            _text(
                (xleft + xright) / 2,
                ybottom + 32 + label_room,
                xtitle,
                ' text-anchor="middle" font-size="12"',
            )
        )
    if ytitle and not y.categories:
        middle = (ytop + ybottom) / 2
        # Rotated about (14, middle): the lines of a multi-line title go rightwards.
        parts.append(
            _text(
                14,
                middle,
                ytitle,
                f' text-anchor="middle" font-size="12" transform="rotate(-90 14 {middle:.1f})"',
            )
        )
    return parts


def _points(trace: Mapping[str, Any], x: _Axis, y: _Axis) -> list[tuple[float, float]]:
    points = []
    for xv, yv in zip(trace.get("x", []), trace.get("y", []), strict=False):
        px, py = x.position(xv), y.position(yv)
        if px is not None and py is not None:
            points.append((px, py))
    return points


def _path(points: Sequence[tuple[float, float]]) -> str:
    return " ".join(f"{px:.1f},{py:.1f}" for px, py in points)


def _steps(points: Sequence[tuple[float, float]], shape: str) -> list[tuple[float, float]]:
    """Return the vertices of a step line through ``points``, as Plotly draws ``line.shape``.

    ``hv``: from each point horizontally to the next one's x, then vertically to it; ``vh``:
    vertically first. Any other shape (``linear``, ``spline``…) is drawn straight.
    """
    if shape not in ("hv", "vh") or len(points) < 2:
        return list(points)
    out = [points[0]]
    for (x0, y0), (x1, y1) in itertools.pairwise(points):
        out.append((x1, y0) if shape == "hv" else (x0, y1))
        out.append((x1, y1))
    return out


def _scatter(
    trace: Mapping[str, Any],
    points: list[tuple[float, float]],
    previous: list[tuple[float, float]],
    color: str,
    axes: tuple[_Axis, _Axis],
) -> list[str]:
    parts: list[str] = []
    mode = str(trace.get("mode", "lines+markers"))
    opacity = float(trace.get("opacity", 1.0))
    line = trace.get("line", {})
    fill = trace.get("fill")
    fill_color = trace.get("fillcolor", color)
    if fill == "toself" and points:
        parts.append(
            f'<polygon points="{_path(points)}" fill="{fill_color}" '
            f'fill-opacity="{min(opacity, 0.5):g}" stroke="none"/>'
        )
    elif fill == "tonexty" and points and previous:
        parts.append(
            f'<polygon points="{_path(points + previous[::-1])}" fill="{fill_color}" '
            'fill-opacity="0.3" stroke="none"/>'
        )
    line_width = float(line.get("width", 2))
    if "lines" in mode and line_width > 0 and len(points) > 1:
        dash = _DASHES.get(str(line.get("dash", "")), "")
        dash_attr = f' stroke-dasharray="{dash}"' if dash else ""
        vertices = _steps(points, str(line.get("shape", "linear")))
        parts.append(
            f'<polyline points="{_path(vertices)}" fill="none" stroke="{color}" '
            f'stroke-width="{line_width:g}" stroke-opacity="{opacity:g}"{dash_attr}/>'
        )
    errors = _errors(trace, len(trace.get("x", [])))
    if errors is not None:
        parts += _error_bars(trace, errors, *axes, color)
    if "markers" in mode:
        size = float(trace.get("marker", {}).get("size", 6))
        diamond = trace.get("marker", {}).get("symbol") == "diamond"
        for px, py in points:
            if diamond:
                r = size / 1.6
                parts.append(
                    f'<polygon points="{px:.1f},{py - r:.1f} {px + r:.1f},{py:.1f} '
                    f'{px:.1f},{py + r:.1f} {px - r:.1f},{py:.1f}" fill="{color}" '
                    'stroke="#222" stroke-width="0.8"/>'
                )
            else:
                parts.append(
                    f'<circle cx="{px:.1f}" cy="{py:.1f}" r="{size / 2:g}" fill="{color}" '
                    f'fill-opacity="{opacity:g}"/>'
                )
    return parts


def _error_bars(
    trace: Mapping[str, Any],
    errors: tuple[list[float], list[float]],
    x: _Axis,
    y: _Axis,
    color: str,
) -> list[str]:
    """Horizontal whiskers at value − minus … value + plus of each point, with end caps."""
    parts = []
    for xv, yv, plus, minus in zip(
        trace.get("x", []), trace.get("y", []), errors[0], errors[1], strict=False
    ):
        py = y.position(yv)
        low, high = x.position(float(xv) - minus), x.position(float(xv) + plus)
        if py is None or low is None or high is None:
            continue
        parts.append(
            f'<path d="M{low:.1f},{py:.1f}H{high:.1f}M{low:.1f},{py - 5:.1f}V{py + 5:.1f}'
            f'M{high:.1f},{py - 5:.1f}V{py + 5:.1f}" stroke="{color}" stroke-width="1.5" '
            'fill="none"/>'
        )
    return parts


def _bars(
    trace: Mapping[str, Any],
    slot: tuple[int, int],
    color: str,
    x: _Axis,
    y: _Axis,
) -> list[str]:
    """Draw one bar trace: ``slot`` is (its index, count) among the bar traces (grouped)."""
    horizontal = _is_horizontal_bar(trace)
    category_axis, value_axis = (y, x) if horizontal else (x, y)
    values = trace.get("x" if horizontal else "y", [])
    categories = trace.get("y" if horizontal else "x", [])
    position, count = slot
    band = abs(category_axis.pixel_high - category_axis.pixel_low) / max(
        len(category_axis.categories), 1
    )
    thickness = 0.8 * band / count
    base = value_axis.position(0.0)
    if base is None:  # a log value axis: bars start at the axis' low end
        base = value_axis.pixel_low
    parts = []
    for category, value in zip(categories, values, strict=False):
        centre, end = category_axis.position(category), value_axis.position(value)
        if centre is None or end is None:
            continue
        offset = centre - 0.4 * band + position * thickness
        low, high = sorted((base, end))
        if horizontal:
            parts.append(
                f'<rect x="{low:.1f}" y="{offset:.1f}" width="{high - low:.1f}" '
                f'height="{thickness:.1f}" fill="{color}"/>'
            )
        else:
            parts.append(
                f'<rect x="{offset:.1f}" y="{low:.1f}" width="{thickness:.1f}" '
                f'height="{high - low:.1f}" fill="{color}"/>'
            )
    errors = _errors(trace, len(values)) if horizontal else None
    if errors is not None:
        parts += _error_bars(trace, errors, x, y, "#222")
    return parts


def _legend(
    traces: Sequence[Mapping[str, Any]],
    names: Sequence[str],
    rows: Sequence[Sequence[str]],
    left: float,
    top: float,
) -> list[str]:
    colors = {}
    for index, trace in enumerate(traces):
        name = str(trace.get("name", ""))
        if name in names and name not in colors:
            colors[name] = (_color(trace, index), trace)
    parts = []
    for row_index, row in enumerate(rows):
        cx = left
        cy = top + 18 * row_index + 9
        for name in row:
            color, trace = colors[name]
            if trace.get("type") == "bar" or trace.get("fill"):
                swatch = (
                    f'<rect x="{cx:.1f}" y="{cy - 5:.1f}" width="20" height="10" '
                    f'fill="{color}" fill-opacity="0.6"/>'
                )
            else:
                dash = _DASHES.get(str(trace.get("line", {}).get("dash", "")), "")
                dash_attr = f' stroke-dasharray="{dash}"' if dash else ""
                swatch = (
                    f'<line x1="{cx:.1f}" y1="{cy:.1f}" x2="{cx + 20:.1f}" y2="{cy:.1f}" '
                    f'stroke="{color}" stroke-width="2.5"{dash_attr}/>'
                )
            parts.append(swatch + f'<text x="{cx + 26:.1f}" y="{cy + 4:.1f}">{escape(name)}</text>')
            cx += 28 + CHAR_PX * len(name) + 16
    return parts
