"""CSV forms of a dataset version's tables and of its survey rows.

Tables CSV (``text/csv``), one row per road type, in ``ROAD_TYPES`` order::

    road_type,S0_mean,S0_std,theta_mean,theta_std,speed_mean,speed_std,usage_0%,usage_50%,usage_100%,surveyed_customers
    city,0.00011438,4.498e-05,1.28,0.46,25.31,4.76,20.6,21.2,9.8,2000
    ...

Units as reference_campaign.json: S0 in m³, θ dimensionless, speed km/h, usage in percent of
mileage per payload; ``surveyed_customers`` repeats the region's survey size on every row (it
must be the same on all rows).

Survey CSV: a header of the 15 situations ``city:0%,city:50%,...,off_road:100%`` (SITUATIONS
order), then one row per respondent, shares in percent summing to 100.

Numbers are written with ``repr``, the shortest text that reads back to the same float64, so
export then import is exact.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping
from typing import Any

from roadload import PAYLOADS, ROAD_TYPES, SITUATIONS
from roadload_service.api.text import NUL_MESSAGE, find_nul

STAT_KEYS = ("S0_mean", "S0_std", "theta_mean", "theta_std", "speed_mean", "speed_std")
USAGE_COLUMNS = tuple(f"usage_{p}" for p in PAYLOADS)
TABLE_COLUMNS = ("road_type", *STAT_KEYS, *USAGE_COLUMNS, "surveyed_customers")
SURVEY_COLUMNS = tuple(f"{s.road_type}:{s.payload}" for s in SITUATIONS)


class CsvFormatError(ValueError):
    """A CSV body that does not have the documented layout (message names row and column)."""


def _number(text: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise CsvFormatError(f"{where}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise CsvFormatError(f"{where}: {text!r} is not finite")
    return value


def _check_nul(rows: list[list[str]], header: list[str]) -> None:
    # Every cell here is a road type or a number, so a NUL would be refused anyway, but as
    # "not a number" or a wrong header; this names the rule, as for JSON bodies
    # (roadload_service.api.text), whichever database stores the version.
    for line, row in enumerate(rows, start=1):
        for column, cell in enumerate(row):
            if find_nul(cell) is not None:
                name = header[column] if line > 1 and column < len(header) else column + 1
                where = "header" if line == 1 else f"row {line}, {name}"
                raise CsvFormatError(f"{where}: {NUL_MESSAGE}")


MAX_TABLE_ROWS = 1000
"""Most rows a tables CSV may have (it needs one per road type; the cap only bounds memory)."""

_BLANK = " \t\n\x0b\x0c,"  # what a row whose cells are all empty holds


def check_extent(text: str, *, columns: int, max_rows: int, what: str) -> int:
    """Count the rows of a CSV text and check its widest line, before any row is built.

    ``csv.reader`` builds a list per row and the parsers here keep every row: a body of a few
    MB can hold millions of rows, or one line of millions of empty cells. This pass holds one
    line at a time (``str.count`` on each) and refuses either before anything is parsed.

    Parameters
    ----------
    text : str
    columns : int
        Fields a line has; a line with more is refused (no cell of these layouts holds a
        comma, so a comma always separates fields).
    max_rows : int
        Most rows after the header (blank rows are not counted).
    what : str
        The layout's name for messages (``"survey"``).

    Returns
    -------
    int
        The number of non-blank rows after the header (an upper bound: a quoted line break
        would be counted twice, and no valid file has one).

    Raises
    ------
    CsvFormatError
        ``row 7: more than 15 columns, expected 15`` or ``more than 100000 survey rows; this
        service takes at most 100000``.
    """
    # csv.reader ends a row at \r as well as at \n.
    normalised = text.replace("\r\n", "\n").replace("\r", "\n") if "\r" in text else text
    rows = -1  # the header is not a row
    for line in io.StringIO(normalised):
        if line.count(",") >= columns:
            # Numbered as the parsers number rows: the header is row 1, blank rows skipped.
            number = rows + 2
            raise CsvFormatError(f"row {number}: more than {columns} columns, expected {columns}")
        if line.strip(_BLANK):
            rows += 1
            if rows > max_rows:
                raise CsvFormatError(
                    f"more than {max_rows} {what} rows; this service takes at most {max_rows}"
                )
    return max(rows, 0)


def _reader(text: str) -> tuple[list[str], list[list[str]]]:
    rows = [row for row in csv.reader(io.StringIO(text)) if any(cell.strip() for cell in row)]
    if not rows:
        raise CsvFormatError("empty CSV")
    header = [cell.strip() for cell in rows[0]]
    _check_nul(rows, header)
    return header, rows[1:]


def tables_to_csv(document: Mapping[str, Any]) -> str:
    """Return a version's tables (reference_campaign layout) as the tables CSV."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(TABLE_COLUMNS)
    for road in ROAD_TYPES:
        stats = document["road_types"][road]
        usage = document["usage_percent"][road]
        writer.writerow(
            [
                road,
                *(repr(float(stats[k])) for k in STAT_KEYS),
                *(repr(float(usage[p])) for p in PAYLOADS),
                int(document["surveyed_customers"]),
            ]
        )
    return out.getvalue()


def tables_from_csv(text: str) -> dict[str, Any]:
    """Parse the tables CSV into the reference_campaign layout (without survey rows).

    Raises
    ------
    CsvFormatError
        On more than `MAX_TABLE_ROWS` rows or a line wider than the layout (checked before
        any row is parsed), a wrong header, a missing or repeated road type, a non-number,
        or differing ``surveyed_customers``. Value checks (usage sums) are the dataset's,
        done later.
    """
    check_extent(text, columns=len(TABLE_COLUMNS), max_rows=MAX_TABLE_ROWS, what="table")
    header, rows = _reader(text)
    if tuple(header) != TABLE_COLUMNS:
        raise CsvFormatError(f"header must be {','.join(TABLE_COLUMNS)}")
    road_types: dict[str, dict[str, float]] = {}
    usage: dict[str, dict[str, float]] = {}
    surveyed: set[int] = set()
    for line, row in enumerate(rows, start=2):
        if len(row) != len(TABLE_COLUMNS):
            raise CsvFormatError(f"row {line}: {len(row)} columns, expected {len(TABLE_COLUMNS)}")
        road = row[0].strip()
        if road not in ROAD_TYPES:
            raise CsvFormatError(f"row {line}: unknown road type {road!r}")
        if road in road_types:
            raise CsvFormatError(f"row {line}: road type {road!r} repeated")
        values = [
            _number(cell, f"row {line}, {name}")
            for cell, name in zip(row[1:-1], TABLE_COLUMNS[1:-1], strict=True)
        ]
        road_types[road] = dict(zip(STAT_KEYS, values[: len(STAT_KEYS)], strict=True))
        usage[road] = dict(zip(PAYLOADS, values[len(STAT_KEYS) :], strict=True))
        count = _number(row[-1], f"row {line}, surveyed_customers")
        if count != int(count):
            raise CsvFormatError(f"row {line}, surveyed_customers: must be an integer")
        surveyed.add(int(count))
    missing = [r for r in ROAD_TYPES if r not in road_types]
    if missing:
        raise CsvFormatError(f"road types missing: {', '.join(missing)}")
    if len(surveyed) != 1:
        raise CsvFormatError("surveyed_customers must be the same on every row")
    return {
        "surveyed_customers": surveyed.pop(),
        "road_types": road_types,
        "usage_percent": usage,
    }


def survey_to_csv(rows: Any) -> str:
    """Return survey rows (respondents × 15, percent) as the survey CSV."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(SURVEY_COLUMNS)
    for row in rows:
        writer.writerow([repr(float(v)) for v in row])
    return out.getvalue()


def survey_from_csv(text: str, max_rows: int) -> list[list[float]]:
    """Parse the survey CSV into rows of 15 percentages.

    Parameters
    ----------
    text : str
    max_rows : int
        Most respondent rows accepted, counted (`check_extent`) before any row is parsed.

    Raises
    ------
    CsvFormatError
        On more rows than ``max_rows``, a wrong header, a row of the wrong length, a
        non-number or no rows at all.
    """
    check_extent(text, columns=len(SURVEY_COLUMNS), max_rows=max_rows, what="survey")
    header, rows = _reader(text)
    if tuple(header) != SURVEY_COLUMNS:
        raise CsvFormatError(f"header must be the 15 situations {','.join(SURVEY_COLUMNS)}")
    out = []
    for line, row in enumerate(rows, start=2):
        if len(row) != len(SURVEY_COLUMNS):
            raise CsvFormatError(f"row {line}: {len(row)} columns, expected {len(SURVEY_COLUMNS)}")
        out.append(
            [
                _number(cell, f"row {line}, {name}")
                for cell, name in zip(row, SURVEY_COLUMNS, strict=True)
            ]
        )
    if not out:
        raise CsvFormatError("no respondent rows")
    return out
