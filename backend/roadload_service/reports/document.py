"""A report's structure (sections of text, tables and figures), its HTML and its tables' CSVs.

The HTML is one file: styles inline, figures as inline SVG, no script, no link to any other
host, so it opens and prints offline and can be attached to a design review as it is. The
print stylesheet sets A4 pages, starts each section on a new page and keeps every figure and
table whole on one page.
"""

from __future__ import annotations

import csv
import io
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from html import escape

from roadload_service.reports.numbers import eng

Cell = str | int | float | bool | None
"""A table cell: numbers are formatted for reading in the HTML and written in full in CSV."""


@dataclass(frozen=True)
class Table:
    """A table of a report; ``slug`` names its CSV (``<slug>.csv``) and its HTML id."""

    slug: str
    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[Cell, ...], ...]
    note: str = ""


@dataclass(frozen=True)
class Figure:
    """A figure of a report: an inline ``<svg>`` element and its caption."""

    slug: str
    title: str
    svg: str
    note: str = ""


@dataclass(frozen=True)
class Text:
    """A paragraph of a report (plain text, escaped when written)."""

    text: str


Item = Table | Figure | Text


@dataclass(frozen=True)
class Section:
    """A titled part of a report; each starts a printed page."""

    title: str
    items: tuple[Item, ...]


@dataclass(frozen=True)
class Report:
    """A whole report: what it is of, when made, and its sections."""

    title: str
    subtitle: str
    filename_stem: str
    generated: str
    sections: tuple[Section, ...] = field(default_factory=tuple)

    def tables(self) -> list[Table]:
        """Return every table, in the report's order."""
        return [item for s in self.sections for item in s.items if isinstance(item, Table)]


def cell_text(value: Cell) -> str:
    """Return a cell as the HTML shows it: numbers to 4 significant digits (`eng`)."""
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return eng(value)
    return str(value)


def _csv_value(value: Cell) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)  # every digit: the CSV is for recomputing, not reading
    return str(value)


def table_csv(table: Table) -> str:
    """Return a table as CSV text: a header row, then its rows with numbers unrounded."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(table.columns)
    for row in table.rows:
        writer.writerow([_csv_value(v) for v in row])
    return out.getvalue()


def tables_zip(report: Report) -> bytes:
    """Return a zip archive of every table's CSV, ``<slug>.csv``, in the report's order."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for table in report.tables():
            archive.writestr(f"{table.slug}.csv", table_csv(table))
    return buffer.getvalue()


STYLE = """
:root { color-scheme: light; }
body { font-family: Helvetica, Arial, sans-serif; font-size: 10.5pt; color: #111;
  max-width: 180mm; margin: 1.5em auto; line-height: 1.35; }
h1 { font-size: 18pt; margin: 0 0 0.2em; }
h2 { font-size: 13.5pt; border-bottom: 1px solid #999; padding-bottom: 0.15em; margin-top: 1.6em; }
h3 { font-size: 11pt; margin: 0.9em 0 0.3em; }
p.subtitle { color: #444; margin: 0 0 1em; }
table { border-collapse: collapse; margin: 0.3em 0 0.6em; font-size: 9pt; }
th, td { border: 1px solid #bbb; padding: 2px 6px; text-align: left; vertical-align: top; }
th { background: #eef1f6; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
.note, figcaption { color: #444; font-size: 9pt; margin: 0.2em 0 0.6em; }
figure { margin: 0.5em 0 1em; }
figure svg { display: block; max-width: 100%; height: auto; }
.block { margin-bottom: 0.8em; }
nav ol { columns: 2; font-size: 9.5pt; }
@page { size: A4; margin: 15mm; }
@media print {
  body { margin: 0; max-width: none; }
  section { break-before: page; }
  section:first-of-type { break-before: auto; }
  .block, figure, table { break-inside: avoid; page-break-inside: avoid; }
  h2, h3 { break-after: avoid; page-break-after: avoid; }
  thead { display: table-header-group; }
  nav { display: none; }
}
"""
"""The page's styles: A4 with 15 mm margins, a section per printed page, blocks kept whole."""


BLOCK_ROWS = 16
"""Most rows of one printed block: a longer table is written as several tables of at most
this many rows (the header repeated, titled "… (continued)"), so that each fits an A4 page
and none is cut. Sixteen two-line rows of the settings table take ~560 px of the page's
~1 000; its CSV stays one table."""


def _table_html(table: Table) -> str:
    head = "".join(f"<th>{escape(c)}</th>" for c in table.columns)
    rows = []
    for row in table.rows:
        cells = []
        for value in row:
            number = isinstance(value, int | float) and not isinstance(value, bool)
            css = ' class="num"' if number else ""
            cells.append(f"<td{css}>{escape(cell_text(value))}</td>")
        rows.append("<tr>" + "".join(cells) + "</tr>")
    chunks = [rows[i : i + BLOCK_ROWS] for i in range(0, len(rows), BLOCK_ROWS)] or [[]]
    blocks = []
    for index, chunk in enumerate(chunks):
        last = index == len(chunks) - 1
        ident = table.slug if index == 0 else f"{table.slug}-{index + 1}"
        title = table.title if index == 0 else f"{table.title} (continued)"
        note = f'<p class="note">{escape(table.note)}</p>' if table.note and last else ""
        blocks.append(
            f'<div class="block" id="table-{escape(ident)}">'
            f"<h3>{escape(title)}</h3>"
            f'<table data-csv="{escape(table.slug)}.csv"><thead><tr>{head}</tr></thead>'
            f"<tbody>{''.join(chunk)}</tbody></table>{note}</div>"
        )
    return "".join(blocks)


def _figure_html(figure: Figure) -> str:
    caption = escape(figure.title) + (f" — {escape(figure.note)}" if figure.note else "")
    return (
        f'<figure id="figure-{escape(figure.slug)}">{figure.svg}'
        f"<figcaption>{caption}</figcaption></figure>"
    )


def _item_html(item: Item) -> str:
    if isinstance(item, Table):
        return _table_html(item)
    if isinstance(item, Figure):
        return _figure_html(item)
    return f"<p>{escape(item.text)}</p>"


def report_html(report: Report) -> str:
    """Return the report as one self-contained HTML document (UTF-8, no script, no link out).

    Tables are ``<table>`` elements inside ``.block`` divs (title, table, note), figures are
    ``<figure>`` elements with an inline SVG; both have ids (``table-<slug>``,
    ``figure-<slug>``) and are kept whole on one printed page.
    """
    toc = "".join(
        f'<li><a href="#section-{i}">{escape(s.title)}</a></li>'
        for i, s in enumerate(report.sections, start=1)
    )
    sections = "".join(
        f'<section id="section-{i}"><h2>{i}. {escape(s.title)}</h2>'
        + "".join(_item_html(item) for item in s.items)
        + "</section>"
        for i, s in enumerate(report.sections, start=1)
    )
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        # No script, style or image from anywhere: the file must render alone, offline.
        '<meta http-equiv="Content-Security-Policy" content="default-src \'none\'; '
        "style-src 'unsafe-inline'; img-src data:\">"
        f"<title>{escape(report.title)}</title><style>{STYLE}</style></head><body>"
        f"<header><h1>{escape(report.title)}</h1>"
        f'<p class="subtitle">{escape(report.subtitle)} · generated {escape(report.generated)}'
        f"</p></header><nav><ol>{toc}</ol></nav>{sections}</body></html>\n"
    )


def key_values(slug: str, title: str, pairs: Sequence[tuple[str, Cell]], note: str = "") -> Table:
    """Return a two-column table (item, value) of ``pairs``."""
    return Table(slug, title, ("item", "value"), tuple((k, v) for k, v in pairs), note)
