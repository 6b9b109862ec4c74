"""Measured vehicle responses: CSV and ASAM MDF4 readers, units, and the channel map.

A recording is read into a `Measurement`: every channel on one time base, in SI units, with the
unit the file gave kept beside it. A `ChannelMap` says which file channel plays which role of the
road estimation (METHOD.md §10): speed, suspension travel, body displacement, body and wheel
accelerations. Readers accept a path or the file's bytes (the service parses uploads without
writing them to disk) and report every bad file with one `MeasurementError` of one line.

asammdf is imported only when an MDF4 file is read: the CSV path and the rest of the core do not
pay for it.
"""

from __future__ import annotations

import contextlib
import gc
import io
import math
import os
import re
import sys
import types
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal, cast

import numpy as np
import numpy.typing as npt

__all__ = [
    "DEFAULT_CHANNEL_NAMES",
    "MIN_SAMPLES",
    "ROLES",
    "ROLE_DIMENSIONS",
    "STANDARD_GRAVITY",
    "UNITS",
    "Channel",
    "ChannelMap",
    "ChannelSpec",
    "CsvDialect",
    "Measurement",
    "MeasurementError",
    "RoleSignals",
    "guess_csv_dialect",
    "propose_channel_map",
    "read_measurement",
    "to_si",
    "unit_from_name",
]

FloatArray = npt.NDArray[np.float64]
Source = str | os.PathLike[str] | bytes | bytearray | memoryview

STANDARD_GRAVITY: Final[float] = 9.80665
"""Standard gravity g, m/s² (the unit ``g``)."""

MIN_SAMPLES: Final[int] = 16
"""Fewest samples a readable recording has: below it no rate, mean or filter start means much."""

Dimension = Literal["length", "velocity", "acceleration", "time"]

# unit as written -> (dimension, SI unit, factor to SI). Spellings are compared after stripping
# blanks; "m/s²", "m/s^2" and "m/s2" are the same unit in different keyboards' hands.
UNITS: Final[Mapping[str, tuple[Dimension, str, float]]] = types.MappingProxyType(
    {
        "m": ("length", "m", 1.0),
        "cm": ("length", "m", 1e-2),
        "mm": ("length", "m", 1e-3),
        "m/s": ("velocity", "m/s", 1.0),
        "km/h": ("velocity", "m/s", 1.0 / 3.6),
        "kph": ("velocity", "m/s", 1.0 / 3.6),
        "m/s^2": ("acceleration", "m/s²", 1.0),
        "m/s²": ("acceleration", "m/s²", 1.0),
        "m/s2": ("acceleration", "m/s²", 1.0),
        "g": ("acceleration", "m/s²", STANDARD_GRAVITY),
        "s": ("time", "s", 1.0),
        "ms": ("time", "s", 1e-3),
    }
)
"""Units understood on import: spelling -> (dimension, SI unit, factor to SI)."""

ROLES: Final[tuple[str, ...]] = (
    "time",
    "speed",
    "suspension_travel",
    "sprung_displacement",
    "sprung_acceleration",
    "unsprung_acceleration",
)
"""Roles of a channel map. The four responses are the quarter car's outputs (METHOD.md §4)."""

ROLE_DIMENSIONS: Final[Mapping[str, Dimension]] = types.MappingProxyType(
    {
        "time": "time",
        "speed": "velocity",
        "suspension_travel": "length",
        "sprung_displacement": "length",
        "sprung_acceleration": "acceleration",
        "unsprung_acceleration": "acceleration",
    }
)
"""Physical dimension a channel must have to play each role."""

RESPONSE_ROLES: Final[tuple[str, ...]] = ROLES[2:]

DEFAULT_CHANNEL_NAMES: Final[Mapping[str, str]] = types.MappingProxyType(
    {role: role for role in ROLES} | {"time": "time_s", "speed": "speed_kmh"}
)
"""Channel names assumed when no channel map is given (the issue's example file layout)."""

_TIME_NAMES: Final[frozenset[str]] = frozenset({"time", "time_s", "t", "timestamp", "zeit"})
_NOMINAL_RATE_TOLERANCE: Final[float] = 1e-3
_CSV_SNIFF_BYTES: Final[int] = 4096


class MeasurementError(ValueError):
    """A measurement file or channel map that cannot be used; the message is one line."""


def _fail(message: str) -> MeasurementError:
    # one line whatever the file held: a message ends up in a log line or an HTTP problem body
    return MeasurementError(" ".join(message.split()))


def _normalise_unit(unit: str) -> str:
    return "".join(unit.split())


def to_si(unit: str) -> tuple[Dimension, str, float]:
    """Return ``(dimension, SI unit, factor)`` of a unit spelling.

    Parameters
    ----------
    unit : str
        A spelling of `UNITS` (blanks ignored), e.g. ``"km/h"`` or ``"m/s^2"``.

    Returns
    -------
    tuple
        The dimension, the SI unit and the factor that turns a value in ``unit`` into SI.

    Raises
    ------
    MeasurementError
        For a unit not in `UNITS`.
    """
    key = _normalise_unit(unit)
    if key in UNITS:
        return UNITS[key]
    raise _fail(f"unknown unit {unit!r} (known: {', '.join(UNITS)})")


# ------------------------------------------------------------------------------------------
# What a file's names and layout say without being told
# ------------------------------------------------------------------------------------------

# Suffix token (after "_", "-", "." or a blank, any case) -> spelling in UNITS. "_ms" is left
# out on purpose: milliseconds for "time_ms", metres per second for "speed_ms"; a guess either
# way would silently scale a channel by 1000 or 3.6.
_UNIT_SUFFIXES: Final[Mapping[str, str]] = types.MappingProxyType(
    {
        "m": "m",
        "cm": "cm",
        "mm": "mm",
        "mps": "m/s",
        "kmh": "km/h",
        "kph": "km/h",
        "mps2": "m/s^2",
        "ms2": "m/s^2",
        "g": "g",
        "s": "s",
        "sec": "s",
    }
)
# Spellings seen inside brackets beyond UNITS' own.
_BRACKET_ALIASES: Final[Mapping[str, str]] = types.MappingProxyType(
    {"m/s**2": "m/s^2", "m/sec^2": "m/s^2", "m/sec": "m/s", "kmh": "km/h", "sec": "s"}
)
# Unit spellings by lower case, for brackets written "[KM/H]" or "[M]"; "ms" and "m/s" differ
# in more than case, so the fold loses nothing.
_UNITS_LOWER: Final[Mapping[str, str]] = types.MappingProxyType(
    {k.lower(): k for k in reversed(list(UNITS))}
)
_BRACKETED = re.compile(r"[\[(]([^\[\]()]+)[\])]\s*$")
_SUFFIXED = re.compile(r"[_\-. ]([A-Za-z0-9]+)\s*$")


def unit_from_name(name: str) -> str | None:
    """Return the unit a channel's name carries, as a spelling of `UNITS`, or None.

    Parameters
    ----------
    name : str
        A channel name: a bracketed unit at its end (``"acc [m/s^2]"``, ``"speed (km/h)"``)
        or a unit suffix (``"travel_mm"``, ``"speed_kmh"``, ``"acc_body_mps2"``,
        ``"acc_wheel_g"``, ``"time_s"``).

    Returns
    -------
    str or None
        The unit (e.g. ``"mm"``, ``"km/h"``, ``"m/s^2"``), or None when the name carries none
        this module knows. ``_ms`` is deliberately not read (milliseconds or m/s).
    """
    bracketed = _BRACKETED.search(name)
    if bracketed is not None:
        key = _normalise_unit(bracketed.group(1))
        key = _BRACKET_ALIASES.get(key.lower(), key)
        if key in UNITS:
            return key
        return _UNITS_LOWER.get(key.lower())
    suffixed = _SUFFIXED.search(name)
    if suffixed is not None and suffixed.start() > 0:
        return _UNIT_SUFFIXES.get(suffixed.group(1).lower())
    return None


@dataclass(frozen=True)
class CsvDialect:
    r"""A CSV file's field separator and decimal mark, as `guess_csv_dialect` read them.

    Attributes
    ----------
    delimiter : str
        ``","``, ``";"``, ``"\t"`` or ``"|"``.
    decimal : str
        ``"."`` or ``","``.
    columns : int
        Fields per line with that delimiter (0 when nothing fitted: the defaults are returned).
    """

    delimiter: str
    decimal: str
    columns: int


_DELIMITERS: Final[tuple[str, ...]] = (",", ";", "\t", "|")
_GUESS_LINES: Final[int] = 64


def _is_number(cell: str, decimal: str) -> bool:
    t = cell.strip().strip('"')
    if decimal == ",":
        if "." in t:
            return False  # "1.5" under a decimal comma would be a thousands mark: not a guess
        t = t.replace(",", ".")
    try:
        float(t)
    except ValueError:
        return False
    return True


def guess_csv_dialect(head: bytes) -> CsvDialect:
    """Guess a CSV file's delimiter and decimal mark from its first lines.

    Parameters
    ----------
    head : bytes
        The start of the file (a few kilobytes are plenty; a last, cut line is ignored).

    Returns
    -------
    CsvDialect
        The pair under which the header and every data line read have the same number of
        fields (at least two) and the most data cells read as numbers; ties go to ``","``
        then ``";"``, tab, ``"|"`` and to ``"."`` before ``","``. Nothing fitting gives
        ``","`` and ``"."`` with ``columns=0``, and the reader then says what is wrong.

    Notes
    -----
    A European spreadsheet export (``"time_s;speed_kmh"`` / ``"0,01;50,2"``) fits only
    ``";"`` with ``","``: split on commas, its header has one field and its rows three. A row
    of words right under the header (a units row) is left out of the count.
    """
    text = head.decode("utf-8-sig", errors="replace")
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if len(lines) > 2 and not head.endswith((b"\n", b"\r")):
        lines = lines[:-1]  # the cut end of a longer file
    lines = lines[:_GUESS_LINES]
    best: tuple[int, int, int] | None = None
    choice = CsvDialect(",", ".", 0)
    for rank, delimiter in enumerate(_DELIMITERS):
        if not lines:
            break
        width = len(lines[0].split(delimiter))
        if width < 2 or any(len(ln.split(delimiter)) != width for ln in lines[1:]):
            continue
        for decimal in (".", ","):
            if decimal == delimiter:
                continue
            rows = [ln.split(delimiter) for ln in lines[1:]]
            if rows and not all(_is_number(c, decimal) for c in rows[0]):
                rows = rows[1:]  # a units row
            numbers = sum(_is_number(c, decimal) for row in rows for c in row)
            # more numbers wins; then the earlier delimiter and the point (negated ranks)
            score = (numbers, -rank, -(decimal == ","))
            if best is None or score > best:
                best = score
                choice = CsvDialect(delimiter, decimal, width)
    return choice


# Words that mark a channel's role in common names, by role (compared on lower-cased name
# parts). Acceleration roles need a body or wheel word: an "acc" alone is not placed.
_ROLE_WORDS: Final[Mapping[str, tuple[str, ...]]] = types.MappingProxyType(
    {
        "time": ("time", "t", "timestamp", "zeit"),
        "speed": ("speed", "velocity", "vel", "v", "geschwindigkeit", "vx"),
        "suspension_travel": ("travel", "susp", "suspension", "stroke", "deflection", "weg"),
        "sprung_displacement": ("displacement", "disp", "height"),
        "sprung_acceleration": ("body", "sprung", "chassis", "aufbau", "zb"),
        "unsprung_acceleration": ("wheel", "unsprung", "axle", "hub", "rad", "zw"),
    }
)


def _words(name: str) -> set[str]:
    base = _BRACKETED.sub("", name)
    return {w for w in re.split(r"[^a-z0-9]+", base.lower()) if w}


def propose_channel_map(channels: Sequence[Mapping[str, Any]]) -> dict[str, str]:
    """Propose a role → channel map from channel names and units.

    Parameters
    ----------
    channels : sequence of mapping
        The channels of `Measurement.summary` (``name`` and ``dimension`` are used), time
        channel excluded.

    Returns
    -------
    dict
        Role → channel name for each role one channel fits unambiguously: its dimension is the
        role's (`ROLE_DIMENSIONS`) and its name holds one of the role's words (``speed``,
        ``travel``, ``body``, ``wheel`` ...), or it is the only channel of that dimension
        (speed, travel). Accelerations need a body or wheel word, "sprung"/"unsprung"
        being the two the file must tell apart. A role two channels fit is left out, as is
        ``time`` (the file's time base plays it). The JSON form `ChannelMap.parse` takes.
    """
    proposal: dict[str, str] = {}
    used: set[str] = set()
    by_dimension: dict[str | None, list[Mapping[str, Any]]] = {}
    for ch in channels:
        by_dimension.setdefault(ch.get("dimension"), []).append(ch)
    for role in (*RESPONSE_ROLES[::-1], "speed"):
        dimension = ROLE_DIMENSIONS[role]
        fits = [
            str(ch["name"])
            for ch in by_dimension.get(dimension, [])
            if _words(str(ch["name"])) & set(_ROLE_WORDS[role]) and ch["name"] not in used
        ]
        if not fits and role in ("speed", "suspension_travel"):
            same = [str(ch["name"]) for ch in by_dimension.get(dimension, [])]
            if len(same) == 1 and same[0] not in used:
                fits = same
        if len(fits) == 1:
            proposal[role] = fits[0]
            used.add(fits[0])
    return {role: proposal[role] for role in ROLES if role in proposal}


# ------------------------------------------------------------------------------------------
# Measurement
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Channel:
    """One channel of a recording, on the recording's time base.

    Attributes
    ----------
    name : str
        Name in the file.
    values : numpy.ndarray of float64, shape (n,)
        Samples in SI units (see ``unit``); read-only.
    unit : str
        SI unit of ``values`` (``"m"``, ``"m/s"``, ``"m/s²"``, ``"s"``), or ``""`` when the file
        gave none (values taken as they are).
    original_unit : str
        Unit as written in the file (``""`` if none).
    dimension : str or None
        ``"length"``, ``"velocity"``, ``"acceleration"``, ``"time"``, or None without a unit.
    """

    name: str
    values: FloatArray = field(repr=False)
    unit: str
    original_unit: str
    dimension: Dimension | None


@dataclass(frozen=True)
class Measurement:
    """A recording read by `read_measurement`.

    Attributes
    ----------
    time_s : numpy.ndarray of float64, shape (n,)
        Common time base, s, strictly increasing, starting where the file starts.
    channels : Mapping[str, Channel]
        Every channel other than the time base, by name, in file order.
    time_channel : str or None
        Name of the file's time column (None when the time base came from a sample rate).
    format : str
        ``"csv"`` or ``"mdf"``.
    uniform : bool
        True if the samples are equally spaced (within 0.1 % of the interval).
    """

    time_s: FloatArray = field(repr=False)
    channels: Mapping[str, Channel]
    time_channel: str | None
    format: str
    uniform: bool

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.time_s.size)

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample, s."""
        return float(self.time_s[-1] - self.time_s[0])

    @property
    def sample_rate_hz(self) -> float:
        """Sample rate, Hz: ``1 / median(Δt)`` (the nominal rate for a uniform recording)."""
        return float(1.0 / np.median(np.diff(self.time_s)))

    @property
    def units(self) -> dict[str, str]:
        """SI unit of each channel, by name."""
        return {name: ch.unit for name, ch in self.channels.items()}

    @property
    def original_units(self) -> dict[str, str]:
        """Unit of each channel as written in the file, by name."""
        return {name: ch.original_unit for name, ch in self.channels.items()}

    def summary(self) -> dict[str, Any]:
        """Return what an upload reports: channels, units, rate and duration (JSON-ready)."""
        return {
            "format": self.format,
            "time_channel": self.time_channel,
            "n_samples": self.n_samples,
            "sample_rate_hz": self.sample_rate_hz,
            "duration_s": self.duration_s,
            "uniform": self.uniform,
            "channels": [
                {
                    "name": ch.name,
                    "unit": ch.unit,
                    "original_unit": ch.original_unit,
                    "dimension": ch.dimension,
                }
                for ch in self.channels.values()
            ],
        }


def _readonly(a: npt.ArrayLike) -> FloatArray:
    out = np.array(a, dtype=np.float64)
    out.flags.writeable = False
    return out


def _make_channel(name: str, raw: FloatArray, unit: str) -> Channel:
    bad = np.flatnonzero(~np.isfinite(raw))
    if bad.size:
        value = raw[bad[0]]
        kind = "NaN" if math.isnan(value) else "Inf"
        raise _fail(f"channel {name!r}: sample {int(bad[0])} is {kind} (no NaN/Inf allowed)")
    if not unit.strip():
        return Channel(name, _readonly(raw), "", "", None)
    dimension, si, factor = to_si(unit)
    return Channel(name, _readonly(raw * factor), si, unit.strip(), dimension)


def _check_time(time_s: FloatArray, what: str) -> bool:
    """Validate a time base; return whether it is uniform."""
    if time_s.size < MIN_SAMPLES:
        raise _fail(f"too short: {time_s.size} sample(s), at least {MIN_SAMPLES} are needed")
    bad = np.flatnonzero(~np.isfinite(time_s))
    if bad.size:
        raise _fail(f"{what}: sample {int(bad[0])} is not finite")
    step = np.diff(time_s)
    dup = np.flatnonzero(step == 0.0)
    if dup.size:
        k = int(dup[0])
        raise _fail(f"{what}: duplicate time {float(time_s[k]):g} s at samples {k} and {k + 1}")
    back = np.flatnonzero(step < 0.0)
    if back.size:
        k = int(back[0])
        raise _fail(
            f"{what}: time is not increasing (sample {k + 1} at {float(time_s[k + 1]):g} s "
            f"comes after {float(time_s[k]):g} s)"
        )
    median = float(np.median(step))
    return bool(np.max(np.abs(step - median)) <= _NOMINAL_RATE_TOLERANCE * median)


# ------------------------------------------------------------------------------------------
# CSV
# ------------------------------------------------------------------------------------------


def _source_bytes(source: Source) -> tuple[bytes, str]:
    """Return the file's bytes and a name for messages."""
    if isinstance(source, bytes | bytearray | memoryview):
        return bytes(source), "upload"
    path = Path(source)
    try:
        return path.read_bytes(), str(path)
    except FileNotFoundError:
        raise _fail(f"{path}: no such file") from None
    except IsADirectoryError:
        raise _fail(f"{path}: is a directory") from None
    except PermissionError:
        raise _fail(f"{path}: permission denied") from None


def _parse_number(text: str, decimal: str) -> float:
    t = text.strip()
    if decimal != ".":
        t = t.replace(decimal, ".")
    return float(t)  # "nan", "inf" parse too: caught by the finiteness check with a clear message


def _read_csv(
    data: bytes,
    *,
    delimiter: str,
    decimal: str,
    sample_rate: float | None,
    time_channel: str | None,
) -> Measurement:
    if not data.strip():
        raise _fail("empty file")
    head = data[:_CSV_SNIFF_BYTES]
    if b"\x00" in head or head.startswith(b"MDF "):
        raise _fail("binary content, not a CSV text file (an MDF4 file must be read as format mdf)")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        try:
            text = data.decode("latin-1")
        except UnicodeDecodeError:  # pragma: no cover - latin-1 decodes every byte
            raise _fail("binary content, not a CSV text file") from None
        # latin-1 decodes anything: only accept it if it reads as text (no control bytes)
        if any(ord(c) < 32 and c not in "\t\r\n" for c in text[:_CSV_SNIFF_BYTES]):
            raise _fail("binary content, not a CSV text file") from None
    if delimiter == decimal:
        raise _fail(f"delimiter and decimal mark are both {delimiter!r}")
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise _fail("empty file")
    header = [h.strip().strip('"') for h in lines[0].split(delimiter)]
    if len(header) < 2 and sample_rate is None:
        raise _fail(
            f"header has one column {header[0]!r}: wrong delimiter {delimiter!r}? "
            "(choose the delimiter, or give a sample rate for a file without a time column)"
        )
    if any(not h for h in header):
        raise _fail("header has an empty channel name")
    if len(set(header)) != len(header):
        dupes = sorted({h for h in header if header.count(h) > 1})
        raise _fail(f"duplicate channel name(s) in header: {', '.join(dupes)}")
    width = len(header)
    rows = lines[1:]
    units = [""] * width
    if rows:
        first = [c.strip().strip('"') for c in rows[0].split(delimiter)]
        try:
            [_parse_number(c, decimal) for c in first]
        except ValueError:
            # a row of words under the header is a units row ("s; km/h; mm; g")
            if len(first) != width:
                raise _fail(f"units row has {len(first)} field(s), the header {width}") from None
            units = [u.strip("[]() ") for u in first]
            for name, unit in zip(header, units, strict=True):
                if unit:
                    try:
                        to_si(unit)
                    except MeasurementError:
                        raise _fail(
                            f"channel {name!r}: unknown unit {unit!r} (known: {', '.join(UNITS)})"
                        ) from None
            rows = rows[1:]
    if not rows:
        raise _fail("no data rows after the header")
    line_offset = 2 + (1 if any(units) else 0)
    # A units row wins; a column it leaves blank (or a file without one) takes the unit its
    # name carries ("travel_mm", "acc [m/s^2]"), so a named unit is never read as SI.
    units = [u or (unit_from_name(name) or "") for name, u in zip(header, units, strict=True)]
    values = np.empty((len(rows), width))
    for i, row in enumerate(rows):
        cells = row.split(delimiter)
        if len(cells) != width:
            raise _fail(
                f"data row {i + line_offset} has {len(cells)} field(s), the header {width} "
                f"(delimiter {delimiter!r}, decimal mark {decimal!r})"
            )
        try:
            values[i] = [_parse_number(c, decimal) for c in cells]
        except ValueError:
            raise _fail(
                f"data row {i + line_offset}: not a number in {row.strip()[:60]!r} "
                f"(decimal mark {decimal!r})"
            ) from None
    time_index = _time_column(header, units, time_channel)
    if time_index is None:
        if sample_rate is None:
            raise _fail(
                "no time column (named time, time_s or t, or in s/ms) and no sample rate given"
            )
        rate = _positive_rate(sample_rate)
        time_s = np.arange(len(rows)) / rate
        time_name: str | None = None
    else:
        time_name = header[time_index]
        unit = units[time_index]
        factor = to_si(unit)[2] if unit else 1.0
        if unit and to_si(unit)[0] != "time":
            raise _fail(f"time column {time_name!r} has unit {unit!r}, not a time")
        time_s = values[:, time_index] * factor
    uniform = _check_time(time_s, "time" if time_name is None else f"time column {time_name!r}")
    channels = {
        name: _make_channel(name, values[:, j], units[j])
        for j, name in enumerate(header)
        if j != time_index
    }
    if not channels:
        raise _fail("no channel besides the time column")
    return Measurement(
        _readonly(time_s), types.MappingProxyType(channels), time_name, "csv", uniform
    )


def _positive_rate(sample_rate: float) -> float:
    rate = float(sample_rate)
    if not math.isfinite(rate) or rate <= 0.0:
        raise _fail(f"sample rate must be a positive number of Hz, got {sample_rate!r}")
    return rate


def _time_column(header: Sequence[str], units: Sequence[str], wanted: str | None) -> int | None:
    if wanted is not None:
        if wanted not in header:
            raise _fail(f"missing channel {wanted!r} (time); file has: {', '.join(header)}")
        return list(header).index(wanted)
    for j, name in enumerate(header):
        if name.strip().lower() in _TIME_NAMES:
            return j
    for j, unit in enumerate(units):
        if unit and _normalise_unit(unit) in ("s", "ms"):
            return j
    return None


# ------------------------------------------------------------------------------------------
# MDF4
# ------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _quiet_unraisable() -> Iterator[None]:
    # asammdf's MDF4.__del__ raises AttributeError on an object whose constructor failed; Python
    # prints that as "Exception ignored in ..." on stderr, which would drown the one-line message.
    previous = sys.unraisablehook
    sys.unraisablehook = lambda _: None
    try:
        yield
    finally:
        gc.collect()
        sys.unraisablehook = previous


def _read_mdf(data: bytes, *, time_channel: str | None) -> Measurement:
    if not data:
        raise _fail("empty file")
    if not data.startswith(b"MDF "):
        raise _fail("not an MDF4 file (no 'MDF' identification block)")
    if data[8:9] != b"4":
        raise _fail(f"MDF version {data[8:16].decode('ascii', 'replace').strip()!r}: only 4.x")
    from asammdf import MDF  # lazily: only MDF4 users pay for the import

    signals: list[tuple[str, FloatArray, FloatArray, str]] = []
    failure: str | None = None
    with _quiet_unraisable():
        try:
            mdf = MDF(io.BytesIO(data))
        except Exception as exc:  # asammdf raises struct.error, MdfException, ...
            # raised only after the hook's gc.collect(): an exception raised here would keep the
            # half-built MDF4 alive through its context until after the hook is gone
            failure = type(exc).__name__
    if failure is not None:
        raise _fail(f"truncated or corrupt MDF4 file ({failure})")
    with _quiet_unraisable():
        try:
            seen: set[str] = set()
            for g_index, group in enumerate(mdf.groups):
                for c_index, ch in enumerate(cast(Any, group).channels):
                    name = ch.name
                    if ch.channel_type != 0 or name in seen:
                        # masters (type 2) and virtual masters are time bases, not channels; a
                        # name repeated in another group keeps its first occurrence
                        continue
                    try:
                        sig = mdf.get(group=g_index, index=c_index)
                    except Exception as exc:
                        raise _fail(
                            f"truncated or corrupt MDF4 file: channel {name!r} "
                            f"cannot be read ({type(exc).__name__})"
                        ) from None
                    samples = np.asarray(sig.samples)
                    if samples.ndim != 1 or samples.dtype.kind not in "fiub":
                        continue  # arrays, strings, bytes: not a signal
                    seen.add(name)
                    signals.append(
                        (
                            name,
                            np.asarray(sig.timestamps, dtype=np.float64),
                            samples.astype(np.float64),
                            str(sig.unit or ""),
                        )
                    )
        finally:
            mdf.close()
    if not signals:
        raise _fail("empty file: no numeric channel")
    if time_channel is not None and time_channel not in {"time", *(s[0] for s in signals)}:
        names = ", ".join(s[0] for s in signals)
        raise _fail(f"missing channel {time_channel!r} (time); file has: {names}")
    for name, t, x, _ in signals:
        if x.size != t.size:  # pragma: no cover - asammdf keeps them equal
            raise _fail(f"channel {name!r}: {x.size} samples for {t.size} time stamps")
        _check_time(t, f"channel {name!r}")
    # One time base: the fastest channel's, over the span every channel covers; the others are
    # interpolated linearly (a slower speed channel is smooth on that scale).
    fastest = max(signals, key=lambda s: (s[1].size - 1) / max(s[1][-1] - s[1][0], 1e-300))
    start = max(s[1][0] for s in signals)
    stop = min(s[1][-1] for s in signals)
    base = fastest[1]
    tol = 1e-9 * max(1.0, abs(stop))
    inside = (base >= start - tol) & (base <= stop + tol)
    time_s = base[inside]
    uniform = _check_time(time_s, "common time base of the channels")
    channels: dict[str, Channel] = {}
    for name, t, x, unit in signals:
        on_base = x[inside] if t is base else np.interp(time_s, t, x)
        channels[name] = _make_channel(name, on_base, unit or unit_from_name(name) or "")
    return Measurement(_readonly(time_s), types.MappingProxyType(channels), None, "mdf", uniform)


# ------------------------------------------------------------------------------------------
# entry point
# ------------------------------------------------------------------------------------------


def read_measurement(
    source: Source,
    format: Literal["csv", "mdf"] | None = None,
    *,
    delimiter: str = ",",
    decimal: str = ".",
    sample_rate: float | None = None,
    time_channel: str | None = None,
) -> Measurement:
    r"""Read a recording of vehicle responses from a CSV or ASAM MDF4 file.

    Parameters
    ----------
    source : str, os.PathLike or bytes
        A path, or the file's content (an upload).
    format : {"csv", "mdf"}, optional
        File format; by default ``"mdf"`` when the content starts with the MDF identification
        block and ``"csv"`` otherwise.
    delimiter : str
        CSV field separator (``","``, ``";"``, ``"\\t"``, ...).
    decimal : str
        CSV decimal mark (``"."`` or ``","``); must differ from ``delimiter``.
    sample_rate : float, optional
        Sample rate, Hz, of a CSV file without a time column (sample k at ``k / rate``).
    time_channel : str, optional
        Name of the time column; by default a column named ``time``, ``time_s`` or ``t`` (any
        case), else the first whose unit is ``s`` or ``ms``. MDF4 files use each channel group's
        own time stamps.

    Returns
    -------
    Measurement
        Channels in SI units on one time base.

    Raises
    ------
    MeasurementError
        One line for each kind of bad file: empty, binary posing as CSV, bad header or row,
        unknown unit, NaN/Inf sample, duplicate or decreasing time, too short (< `MIN_SAMPLES`),
        truncated or corrupt MDF4, no time base.

    Notes
    -----
    CSV layout: a header of channel names, optionally a units row (``s, km/h, mm, g``; a row
    whose fields are not all numbers), then one row per sample; blank lines and lines starting
    with ``#`` are skipped. Units are normalised with `UNITS` (``g`` is standard gravity
    9.80665 m/s²); a channel without a unit is taken as it is.

    MDF4: every numeric channel of every channel group; channels at different rates are
    interpolated linearly onto the time stamps of the fastest one, over the span all channels
    cover.
    """
    data, label = _source_bytes(source)
    if format is None:
        format = "mdf" if data.startswith(b"MDF ") else "csv"
    try:
        if format == "csv":
            return _read_csv(
                data,
                delimiter=delimiter,
                decimal=decimal,
                sample_rate=sample_rate,
                time_channel=time_channel,
            )
        if format == "mdf":
            return _read_mdf(data, time_channel=time_channel)
    except MeasurementError as exc:
        raise _fail(f"{label}: {exc}") from None
    raise _fail(f"unknown format {format!r} (expected csv or mdf)")


# ------------------------------------------------------------------------------------------
# Channel map
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ChannelSpec:
    """Which file channel plays a role, and how to read it.

    Attributes
    ----------
    channel : str
        Channel name in the file.
    unit : str or None
        Unit of the channel's numbers when the file gives none or a wrong one (overrides the
        file's unit); None keeps the file's.
    invert : bool
        Multiply by −1 (a sensor mounted upside down, travel measured as compression).
    """

    channel: str
    unit: str | None = None
    invert: bool = False

    def to_json(self) -> str | dict[str, Any]:
        """Return the JSON form (a bare name when nothing else is set)."""
        if self.unit is None and not self.invert:
            return self.channel
        out: dict[str, Any] = {"channel": self.channel}
        if self.unit is not None:
            out["unit"] = self.unit
        if self.invert:
            out["invert"] = True
        return out


@dataclass(frozen=True)
class RoleSignals:
    """The signals of a recording by role, in SI units, ready for the filter.

    Attributes
    ----------
    time_s : numpy.ndarray, shape (n,)
        Time base, s.
    speed_m_s : numpy.ndarray, shape (n,)
        Vehicle speed, m/s.
    responses : Mapping[str, numpy.ndarray]
        Response roles present (suspension travel m, sprung displacement m, accelerations m/s²),
        each with its recording mean removed (see `ChannelMap.signals`).
    removed_mean : Mapping[str, float]
        The mean removed from each response, SI (≈ g for an accelerometer reading gravity).
    """

    time_s: FloatArray
    speed_m_s: FloatArray
    responses: Mapping[str, FloatArray]
    removed_mean: Mapping[str, float]


@dataclass(frozen=True)
class ChannelMap:
    """Role → file channel map of a recording.

    Attributes
    ----------
    roles : Mapping[str, ChannelSpec]
        The roles given (a subset of `ROLES`); absent roles are not used.
    """

    roles: Mapping[str, ChannelSpec]

    @classmethod
    def parse(cls, obj: Any) -> ChannelMap:
        """Build a map from its JSON form.

        Parameters
        ----------
        obj : Mapping
            ``{"speed": "speed_kmh", "sprung_acceleration": {"channel": "acc_body", "unit": "g",
            "invert": true}, ...}``: a role to a channel name or to an object with ``channel``
            (required), ``unit`` and ``invert`` (optional).

        Returns
        -------
        ChannelMap

        Raises
        ------
        MeasurementError
            An unknown role or key, a missing or non-string channel, an unknown unit, a unit of
            the wrong dimension for the role, a non-boolean ``invert``.
        """
        if not isinstance(obj, Mapping):
            raise _fail(f"channel map: expected a JSON object, got {type(obj).__name__}")
        roles: dict[str, ChannelSpec] = {}
        for role, value in obj.items():
            if role not in ROLES:
                raise _fail(f"channel map: unknown role {role!r} (roles: {', '.join(ROLES)})")
            if isinstance(value, str):
                spec = ChannelSpec(value)
            elif isinstance(value, Mapping):
                extra = set(value) - {"channel", "unit", "invert"}
                if extra:
                    raise _fail(
                        f"channel map: role {role!r}: unknown key(s) {', '.join(sorted(extra))} "
                        "(keys: channel, unit, invert)"
                    )
                name = value.get("channel")
                unit = value.get("unit")
                invert = value.get("invert", False)
                if not isinstance(name, str):
                    raise _fail(f"channel map: role {role!r}: 'channel' must be a channel name")
                if unit is not None and not isinstance(unit, str):
                    raise _fail(f"channel map: role {role!r}: 'unit' must be a string")
                if not isinstance(invert, bool):
                    raise _fail(f"channel map: role {role!r}: 'invert' must be true or false")
                spec = ChannelSpec(name, unit, invert)
            else:
                raise _fail(
                    f"channel map: role {role!r} must be a channel name or an object, got {value!r}"
                )
            if not spec.channel.strip():
                raise _fail(f"channel map: role {role!r}: empty channel name")
            if spec.unit is not None:
                try:
                    dimension = to_si(spec.unit)[0]
                except MeasurementError as exc:
                    raise _fail(f"channel map: role {role!r}: {exc}") from None
                if dimension != ROLE_DIMENSIONS[role]:
                    raise _fail(
                        f"channel map: role {role!r} needs a unit of {ROLE_DIMENSIONS[role]}, "
                        f"and {spec.unit!r} is a unit of {dimension}"
                    )
            roles[role] = spec
        return cls(types.MappingProxyType(roles))

    @classmethod
    def default(cls, measurement: Measurement) -> ChannelMap:
        """Return the map of the default channel names (`DEFAULT_CHANNEL_NAMES`) present."""
        roles = {
            role: ChannelSpec(name)
            for role, name in DEFAULT_CHANNEL_NAMES.items()
            if role != "time" and name in measurement.channels
        }
        return cls(types.MappingProxyType(roles))

    def to_json(self) -> dict[str, Any]:
        """Return the JSON form accepted by `parse`."""
        return {role: spec.to_json() for role, spec in self.roles.items()}

    @property
    def response_roles(self) -> tuple[str, ...]:
        """Response roles present, in `ROLES` order."""
        return tuple(r for r in RESPONSE_ROLES if r in self.roles)

    def validate(self, measurement: Measurement) -> None:
        """Check the map against a recording.

        Raises
        ------
        MeasurementError
            A channel not in the file (named, with the file's channels), a channel whose unit
            is of the wrong dimension for its role, a time role that is not the file's time
            base, no speed, or no response channel.
        """
        if "speed" not in self.roles:
            raise _fail("channel map: role 'speed' is required (it maps time to distance)")
        if not self.response_roles:
            raise _fail(
                "channel map: no response channel (give at least one of "
                f"{', '.join(RESPONSE_ROLES)})"
            )
        for role, spec in self.roles.items():
            if role == "time":
                if spec.channel != measurement.time_channel:
                    known = measurement.time_channel or "none: time from the sample rate"
                    if spec.channel in measurement.channels:
                        raise _fail(
                            f"channel map: time channel {spec.channel!r} is not the file's time "
                            f"base ({known}); re-read the file with that time channel"
                        )
                    raise _fail(
                        f"missing channel {spec.channel!r} for role 'time' (file time base: "
                        f"{known})"
                    )
                continue
            if spec.channel not in measurement.channels:
                raise _fail(
                    f"missing channel {spec.channel!r} for role {role!r}; file has: "
                    f"{', '.join(measurement.channels)}"
                )
            channel = measurement.channels[spec.channel]
            dimension = to_si(spec.unit)[0] if spec.unit is not None else channel.dimension
            if dimension is not None and dimension != ROLE_DIMENSIONS[role]:
                raise _fail(
                    f"channel {spec.channel!r} (unit {channel.original_unit!r}) measures "
                    f"{dimension}; role {role!r} needs {ROLE_DIMENSIONS[role]}"
                )

    def signals(self, measurement: Measurement) -> RoleSignals:
        """Extract the role signals in SI units, inverted as asked, means removed.

        Parameters
        ----------
        measurement : Measurement

        Returns
        -------
        RoleSignals

        Raises
        ------
        MeasurementError
            As `validate`.

        Notes
        -----
        A ``unit`` in the map reinterprets the file's numbers (the raw values are recovered
        from the file's own unit first). Every response loses its recording mean: for an
        accelerometer that is gravity (and its mounting bias), for travel the static deflection,
        for a displacement the ride height. The model's outputs are deviations from static
        equilibrium with zero mean over a long drive, and the road comes out up to a constant,
        which neither the PSD nor θ nor the IRI sees.
        """
        self.validate(measurement)
        values: dict[str, FloatArray] = {}
        for role, spec in self.roles.items():
            if role == "time":
                continue
            channel = measurement.channels[spec.channel]
            x = channel.values
            if spec.unit is not None:
                raw = x / (to_si(channel.original_unit)[2] if channel.original_unit else 1.0)
                x = raw * to_si(spec.unit)[2]
            if spec.invert:
                x = -x
            values[role] = np.asarray(x, dtype=np.float64)
        removed: dict[str, float] = {}
        responses: dict[str, FloatArray] = {}
        for role in self.response_roles:
            mean = float(np.mean(values[role]))
            removed[role] = mean
            responses[role] = values[role] - mean
        return RoleSignals(
            time_s=measurement.time_s,
            speed_m_s=values["speed"],
            responses=types.MappingProxyType(responses),
            removed_mean=types.MappingProxyType(removed),
        )
