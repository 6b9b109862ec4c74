"""Road-profile files: plain CSV and ASAM OpenCRG ASCII, with readers for round trips.

CSV
    Header ``distance_m,height_m``, one row per sample, metres, shortest round-trip float
    representation (``repr``), so a written profile reads back bit for bit.

OpenCRG (``.crg``, ASCII ``LRFI`` layout of ASAM OpenCRG 1.2)
    A straight reference line along the profile and three identical long sections at
    ``v = −w, 0, +w`` (w = ``half_width_m``, 0.5 m by default). The quarter car is a single
    track; an MBS tool still needs a surface: the OpenCRG loader refuses a file with fewer than
    two long sections, and identical sections make every cross-section flat, so a tyre of any
    width placed anywhere within ``±w`` of the reference line sees exactly the profile, with
    no roll input. The centre section lies on the reference line, so the profile is a grid
    column, not an interpolation.

    Layout written (header records ≤ 72 characters, data records ≤ 80)::

        $CT
        <comment lines>
        $
        $ROAD_CRG
        REFERENCE_LINE_START_U   = 0.0
        REFERENCE_LINE_END_U     = <(n − 1) Δx>
        REFERENCE_LINE_INCREMENT = <Δx>
        LONG_SECTION_V_RIGHT     = <−w>
        LONG_SECTION_V_LEFT      = <w>
        LONG_SECTION_V_INCREMENT = <w>
        $
        $KD_Definition
        #:LRFI
        D:long section 1,m
        D:long section 2,m
        D:long section 3,m
        $
        $$$$
        <one record per sample: three 10-character fields, fixed point, 7 decimals>

    ``LRFI`` stores single-precision ("real") numbers as 10-character fields: heights are
    written with 7 decimals (0.1 µm resolution, ±5·10⁻⁸ m rounding); fewer decimals only for
    |h| ≥ 10 m. OpenCRG tools hold the grid in float32 anyway (~7 significant digits).
"""

from __future__ import annotations

import csv
import math
import numbers
import os
import textwrap
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Final, TextIO

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
PathOrText = str | os.PathLike[str] | TextIO

CSV_HEADER: Final[str] = "distance_m,height_m"

DEFAULT_CRG_COMMENT: Final[str] = (
    "Road profile written by roadload.\n"
    "Straight reference line; three identical long sections (a flat lane), heights in m."
)
"""Default ``$CT`` text of `write_opencrg`."""

_CRG_HEADER_MAX: Final[int] = 72  # OpenCRG header record length
_LRFI_WIDTH: Final[int] = 10  # characters per "real" field in the LRFI layout
_LRFI_DECIMALS: Final[int] = 7
_FORMATTED_WIDTHS: Final[dict[str, int]] = {"LRFI": 10, "LDFI": 20}  # readable layouts


@contextmanager
def _open_text(target: PathOrText, mode: str, encoding: str = "ascii") -> Iterator[TextIO]:
    """Yield a text stream for a path (opened and closed here) or an already open file."""
    if isinstance(target, str | os.PathLike):
        # LF line ends on every platform; the CSV reader wants newline="" to see them raw
        if mode == "r":
            with open(target, encoding=encoding, newline="") as reader:
                yield reader
        else:
            with open(target, "w", encoding=encoding, newline="\n") as writer:
                yield writer
        return
    if not (hasattr(target, "write") or hasattr(target, "read")):
        raise ValueError(f"expected a path or a text file, got {type(target).__name__}")
    yield target


def _positive_length(name: str, value: object) -> float:
    """Return ``value`` as a positive finite float (metres), or raise ValueError naming it."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a number of metres, got {value!r}")
    number = float(value)
    if not (math.isfinite(number) and number > 0.0):
        raise ValueError(f"{name} must be positive and finite, got {value!r}")
    return number


def _profile(heights: npt.ArrayLike, spatial_step_m: object) -> tuple[FloatArray, float]:
    """Validate a profile and its step; return them as float64."""
    step = _positive_length("spatial_step_m", spatial_step_m)
    h = np.asarray(heights, dtype=np.float64)
    if h.ndim != 1:
        raise ValueError(f"heights must be a 1-D array, got shape {h.shape}")
    if h.size == 0:
        raise ValueError("heights are empty")
    bad = np.flatnonzero(~np.isfinite(h))
    if bad.size:
        raise ValueError(f"heights must be finite: sample {int(bad[0])} is {h[bad[0]]!r}")
    return h, step


# ------------------------------------------------------------------------------------------
# CSV
# ------------------------------------------------------------------------------------------


def write_profile_csv(
    path_or_textfile: PathOrText, heights: npt.ArrayLike, spatial_step_m: float
) -> None:
    """Write a profile as CSV: header ``distance_m,height_m``, one row per sample.

    Parameters
    ----------
    path_or_textfile : str, os.PathLike or text file
        Destination (a path is created or overwritten; an open file is written, not closed).
    heights : array_like, shape (n,)
        Road heights, m.
    spatial_step_m : float
        Δx, m; row i has distance ``i Δx``.

    Raises
    ------
    ValueError
        Empty or non-finite heights, non-positive step.

    Notes
    -----
    Values are written with ``repr``, the shortest text that reads back as the same float64.
    """
    chunks = iter_profile_csv(heights, spatial_step_m)
    with _open_text(path_or_textfile, "w") as stream:
        for chunk in chunks:
            stream.write(chunk)


TEXT_CHUNK_ROWS: Final[int] = 16_384
"""Rows of one chunk of `iter_profile_csv` and `iter_opencrg` (about 0.5 MB of text)."""


def iter_profile_csv(
    heights: npt.ArrayLike, spatial_step_m: float, *, rows: int = TEXT_CHUNK_ROWS
) -> Iterator[str]:
    """Return the text of `write_profile_csv` as an iterator of chunks of ``rows`` rows.

    The profile is validated now (the same `ValueError` as `write_profile_csv`); the text is
    made as the chunks are taken, so a server can stream a long profile holding one chunk of
    text at a time instead of the whole file. The chunks joined are the file, byte for byte
    (`write_profile_csv` writes them).
    """
    h, step = _profile(heights, spatial_step_m)

    def chunks() -> Iterator[str]:
        yield CSV_HEADER + "\n"
        for start in range(0, h.size, rows):
            stop = min(start + rows, h.size)
            # i Δx of the whole array's np.arange(n) * Δx: the same int64 times the same step.
            distance = np.arange(start, stop) * step
            pairs = zip(distance.tolist(), h[start:stop].tolist(), strict=True)
            yield "".join(f"{x!r},{z!r}\n" for x, z in pairs)

    return chunks()


def read_profile_csv(path_or_textfile: PathOrText) -> tuple[FloatArray, FloatArray]:
    """Read a profile written by `write_profile_csv` (or any file with that header).

    Parameters
    ----------
    path_or_textfile : str, os.PathLike or text file

    Returns
    -------
    distance : numpy.ndarray, shape (n,)
        Distance along the road, m, strictly increasing.
    heights : numpy.ndarray, shape (n,)
        Road heights, m.

    Raises
    ------
    ValueError
        Wrong header, a row without exactly two numbers, non-finite values, no rows, or
        distances that do not increase; the message gives the line number.
    """
    # utf-8-sig: accept a file saved by a spreadsheet with a byte-order mark
    with _open_text(path_or_textfile, "r", "utf-8-sig") as stream:
        rows = list(csv.reader(stream))
    if not rows:
        raise ValueError("profile CSV is empty (expected header 'distance_m,height_m')")
    header = [cell.strip().lstrip("\ufeff") for cell in rows[0]]
    if header != CSV_HEADER.split(","):
        raise ValueError(f"profile CSV: header must be {CSV_HEADER!r}, got {','.join(rows[0])!r}")
    distance: list[float] = []
    heights: list[float] = []
    for line_no, row in enumerate(rows[1:], start=2):
        if not row or all(not cell.strip() for cell in row):
            continue  # blank line, e.g. at the end
        if len(row) != 2:
            raise ValueError(f"profile CSV line {line_no}: expected 2 values, got {len(row)}")
        try:
            x, z = float(row[0]), float(row[1])
        except ValueError:
            raise ValueError(
                f"profile CSV line {line_no}: not numbers: {','.join(row)!r}"
            ) from None
        if not (math.isfinite(x) and math.isfinite(z)):
            raise ValueError(f"profile CSV line {line_no}: values must be finite")
        if distance and x <= distance[-1]:
            raise ValueError(f"profile CSV line {line_no}: distance {x!r} does not increase")
        distance.append(x)
        heights.append(z)
    if not heights:
        raise ValueError("profile CSV has a header but no samples")
    return np.array(distance, dtype=np.float64), np.array(heights, dtype=np.float64)


# ------------------------------------------------------------------------------------------
# OpenCRG
# ------------------------------------------------------------------------------------------


def _lrfi_field(value: float) -> str:
    """Format one number as a 10-character LRFI field (fixed point, right-aligned)."""
    for decimals in range(_LRFI_DECIMALS, -1, -1):
        text = f"{value:{_LRFI_WIDTH}.{decimals}f}"
        if float(text) == 0.0:
            text = f"{0.0:{_LRFI_WIDTH}.{decimals}f}"  # no "-0.0000000"
        if len(text) <= _LRFI_WIDTH:
            return text
    raise ValueError(f"height {value!r} m does not fit a 10-character OpenCRG LRFI field")


def _comment_lines(comment: str) -> list[str]:
    """Split the ``$CT`` text into header records of at most 72 ASCII characters."""
    if not isinstance(comment, str):
        raise ValueError(f"comment must be a string, got {type(comment).__name__}")
    if not comment.isascii():
        raise ValueError("comment must be ASCII (OpenCRG headers are 7-bit text)")
    lines: list[str] = []
    for paragraph in comment.splitlines():
        if any(not ch.isprintable() for ch in paragraph):
            raise ValueError("comment must not contain control characters")
        wrapped = textwrap.wrap(paragraph, width=_CRG_HEADER_MAX) or [""]
        lines.extend(wrapped)
    for line in lines:
        if line.startswith("$"):
            # a "$" in column 1 would end the $CT block
            raise ValueError(f"comment lines must not start with '$': {line!r}")
    return lines


def write_opencrg(
    path_or_textfile: PathOrText,
    heights: npt.ArrayLike,
    spatial_step_m: float,
    *,
    comment: str = DEFAULT_CRG_COMMENT,
    half_width_m: float = 0.5,
) -> None:
    """Write a profile as an ASAM OpenCRG ASCII file (LRFI layout).

    Parameters
    ----------
    path_or_textfile : str, os.PathLike or text file
        Destination (a path is created or overwritten; an open file is written, not closed).
    heights : array_like, shape (n,)
        Road heights, m, at ``u = i Δx`` along a straight reference line starting at u = 0.
    spatial_step_m : float
        Δx, m (``REFERENCE_LINE_INCREMENT``).
    comment : str
        Text of the ``$CT`` block; lines longer than 72 characters are wrapped. ASCII only, no
        line may start with ``$``.
    half_width_m : float
        w: the three identical long sections lie at ``v = −w, 0, +w`` (m).

    Raises
    ------
    ValueError
        Empty or non-finite heights, non-positive step or width, a height that does not fit
        a 10-character field (beyond about ±10⁹ m), a bad comment.

    Notes
    -----
    The layout is described in the module docstring. The output is deterministic (no time
    stamp), so it can be compared with a reference file.
    """
    chunks = iter_opencrg(heights, spatial_step_m, comment=comment, half_width_m=half_width_m)
    with _open_text(path_or_textfile, "w") as stream:
        for chunk in chunks:
            stream.write(chunk)


def iter_opencrg(
    heights: npt.ArrayLike,
    spatial_step_m: float,
    *,
    comment: str = DEFAULT_CRG_COMMENT,
    half_width_m: float = 0.5,
    rows: int = TEXT_CHUNK_ROWS,
) -> Iterator[str]:
    """Return the text of `write_opencrg` as an iterator of chunks of ``rows`` records.

    Everything is validated now (the same `ValueError` as `write_opencrg`), except a height
    too large for its field, which is found when its chunk is made. The chunks joined are
    the file, byte for byte (`write_opencrg` writes them).
    """
    h, step = _profile(heights, spatial_step_m)
    width = _positive_length("half_width_m", half_width_m)
    end_u = (h.size - 1) * step
    header = [
        "$CT",
        *_comment_lines(comment),
        "$",
        "$ROAD_CRG",
        f"REFERENCE_LINE_START_U   = {0.0!r}",
        f"REFERENCE_LINE_END_U     = {end_u!r}",
        f"REFERENCE_LINE_INCREMENT = {step!r}",
        f"LONG_SECTION_V_RIGHT     = {-width!r}",
        f"LONG_SECTION_V_LEFT      = {width!r}",
        f"LONG_SECTION_V_INCREMENT = {width!r}",
        "$",
        "$KD_Definition",
        "#:LRFI",
        "D:long section 1,m",
        "D:long section 2,m",
        "D:long section 3,m",
        "$",
        "$$$$",
    ]
    for line in header:
        if len(line) > _CRG_HEADER_MAX:
            raise ValueError(f"OpenCRG header record longer than 72 characters: {line!r}")

    def chunks() -> Iterator[str]:
        yield "\n".join(header) + "\n"
        for start in range(0, h.size, rows):
            # the three long sections are identical: format once, repeat
            yield "".join(_lrfi_field(z) * 3 + "\n" for z in h[start : start + rows].tolist())

    return chunks()


def _strip_inline_comment(line: str) -> str:
    return line.split("!", 1)[0].strip()


def read_opencrg(path_or_textfile: PathOrText) -> tuple[FloatArray, FloatArray]:
    """Read the reference-line profile of an ASCII OpenCRG file (minimal reader).

    Reads files in the ``LRFI`` / ``LDFI`` layouts with a straight reference line given by
    ``REFERENCE_LINE_START_U`` and ``REFERENCE_LINE_INCREMENT`` (the files `write_opencrg`
    writes, and hand-made ASAM examples of that kind).

    Parameters
    ----------
    path_or_textfile : str, os.PathLike or text file

    Returns
    -------
    distance : numpy.ndarray, shape (n,)
        ``u`` of each cross section, m.
    heights : numpy.ndarray, shape (n,)
        The long section on the reference line (v = 0), or the one nearest to it, m.

    Raises
    ------
    ValueError
        Binary layouts, missing blocks, no long sections, or malformed or missing values.
    """
    # OpenCRG files are ISO-8859-1 (non-ASCII only in comments)
    with _open_text(path_or_textfile, "r", "latin-1") as stream:
        lines = stream.read().splitlines()
    road: dict[str, float] = {}
    channels: list[str] = []
    layout: str | None = None
    block: str | None = None
    data_start: int | None = None
    for index, raw in enumerate(lines):
        line = raw[:_CRG_HEADER_MAX]
        if line.startswith("$$"):
            data_start = index + 1
            break
        if line.startswith("$"):
            keyword = _strip_inline_comment(line[1:]).upper()
            if block is not None and keyword:
                raise ValueError(f"OpenCRG line {index + 1}: block ${keyword} inside ${block}")
            block = keyword or None  # a lone "$" closes the block
            continue
        if block is None or block == "CT" or line.startswith("*"):
            continue  # comment text or a "*" comment record
        content = _strip_inline_comment(line)
        if not content:
            continue
        if block == "ROAD_CRG":
            key, sep, value = content.partition("=")
            if not sep:
                raise ValueError(f"OpenCRG line {index + 1}: expected 'KEY = value'")
            try:
                road[key.strip().upper()] = float(value)
            except ValueError:
                raise ValueError(
                    f"OpenCRG line {index + 1}: not a number: {value.strip()!r}"
                ) from None
        elif block == "KD_DEFINITION":
            if content.startswith("#:"):
                layout = content[2:].strip().upper()
            elif content.upper().startswith("D:"):
                channels.append(content[2:].strip())
    if data_start is None:
        raise ValueError("OpenCRG: no '$$$$' line before the data records")
    if layout is None:
        raise ValueError("OpenCRG: no '#:' layout in $KD_DEFINITION")
    if layout not in _FORMATTED_WIDTHS:
        raise ValueError(f"OpenCRG: layout {layout!r} not supported (only LRFI and LDFI text)")
    sections = [i for i, name in enumerate(channels) if name.lower().startswith("long section")]
    if not sections:
        raise ValueError("OpenCRG: no 'D:long section' channel")
    if "REFERENCE_LINE_INCREMENT" not in road:
        raise ValueError("OpenCRG: $ROAD_CRG lacks REFERENCE_LINE_INCREMENT")
    increment = road["REFERENCE_LINE_INCREMENT"]
    if not (math.isfinite(increment) and increment > 0.0):
        raise ValueError(f"OpenCRG: REFERENCE_LINE_INCREMENT must be positive, got {increment!r}")
    start = road.get("REFERENCE_LINE_START_U", 0.0)
    column = sections[_centre_section(channels, sections, road)]

    width = _FORMATTED_WIDTHS[layout]
    per_record = 80 // width
    records_per_row = -(-len(channels) // per_record)
    records = [r for r in lines[data_start:] if r.strip()]
    if len(records) % records_per_row:
        raise ValueError("OpenCRG: the data records do not fill whole rows of the channels")
    record_index, offset = divmod(column, per_record)
    heights = []
    for row in range(len(records) // records_per_row):
        record = records[row * records_per_row + record_index]
        text = record[offset * width : (offset + 1) * width]
        line_no = data_start + 1 + row * records_per_row + record_index
        if "*" in text:
            raise ValueError(f"OpenCRG data line {line_no}: missing value on the reference line")
        try:
            heights.append(float(text))
        except ValueError:
            raise ValueError(f"OpenCRG data line {line_no}: not a number: {text!r}") from None
    if not heights:
        raise ValueError("OpenCRG: no data records")
    distance = np.array(start + np.arange(len(heights)) * increment, dtype=np.float64)
    return distance, np.array(heights, dtype=np.float64)


def _centre_section(channels: list[str], sections: list[int], road: dict[str, float]) -> int:
    """Index (within ``sections``) of the long section nearest to the reference line."""
    positions: list[float] = []
    for i in sections:
        name = channels[i].split(",", 1)[0].lower()  # e.g. "long section at v = -0.500"
        if "at v" in name and "=" in name:
            try:
                positions.append(float(name.split("=", 1)[1]))
            except ValueError:
                raise ValueError(f"OpenCRG: bad long section position in {channels[i]!r}") from None
    if len(positions) != len(sections):
        # sections by number, from right to left: v = V_RIGHT + k · V_INCREMENT
        if "LONG_SECTION_V_RIGHT" in road and "LONG_SECTION_V_INCREMENT" in road:
            right = road["LONG_SECTION_V_RIGHT"]
            step = road["LONG_SECTION_V_INCREMENT"]
            positions = [right + k * step for k in range(len(sections))]
        else:
            return len(sections) // 2  # centred by convention
    return int(np.argmin(np.abs(np.array(positions))))
