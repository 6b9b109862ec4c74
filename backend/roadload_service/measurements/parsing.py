"""Reading an upload with the core readers, and checking channel maps against what was read.

An upload is parsed once, when it arrives, by a bounded parser process
(`roadload_service.measurements.sandbox` calls `read_file` there, never in the API's own
process; the estimation worker calls it in its own): the readers' one-line
`roadload.MeasurementError` becomes the 422 detail, and what they found
(`roadload.Measurement.summary`: channels, units, rate, duration) is stored with the row. A
channel map is checked against that summary, so a later ``PATCH`` or an estimation request
never re-reads a large file inside a request.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np

from roadload import (
    Channel,
    ChannelMap,
    MeasurementError,
    guess_csv_dialect,
    propose_channel_map,
    read_measurement,
    to_si,
)
from roadload import Measurement as CoreMeasurement
from roadload_service.api.text import NUL, NUL_MESSAGE, find_nul
from roadload_service.measurements.metadata import MeasurementMetadata

_EMPTY = np.empty(0, dtype=np.float64)


def read_options(metadata: MeasurementMetadata) -> dict[str, Any]:
    """Return the reader options of an upload's metadata, as stored with the row."""
    return {
        "delimiter": metadata.delimiter,
        "decimal": metadata.decimal,
        "sample_rate_hz": metadata.sample_rate_hz,
        "time_channel": metadata.time_channel,
    }


GUESS_BYTES = 64 * 1024
"""How much of a CSV file its delimiter and decimal mark are guessed from."""


def resolve_dialect(path: Path, options: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Fill a CSV upload's missing delimiter and decimal mark from its content.

    Parameters
    ----------
    path : pathlib.Path
        The file (its first `GUESS_BYTES` are read).
    options : dict
        As returned by `read_options`; ``None`` for ``delimiter`` or ``decimal`` means "guess".

    Returns
    -------
    options : dict
        A copy with both set (what the row stores, so the estimation reads the file the same
        way).
    dialect : dict
        ``{"delimiter", "decimal", "guessed": [...]}``: the pair used and which of the two
        were guessed (the dashboard shows the guess and lets it be changed).
    """
    given = {k: options.get(k) for k in ("delimiter", "decimal")}
    resolved = dict(options)
    guessed = [k for k, v in given.items() if v is None]
    if guessed:
        with open(path, "rb") as fh:
            guess = guess_csv_dialect(fh.read(GUESS_BYTES))
        if given["delimiter"] is None:
            # A given decimal comma rules out the guessed comma delimiter.
            clash = given["decimal"] == guess.delimiter
            resolved["delimiter"] = ";" if clash else guess.delimiter
        if given["decimal"] is None:
            delimiter = resolved["delimiter"]
            resolved["decimal"] = "." if delimiter == "," else guess.decimal
    return resolved, {
        "delimiter": resolved["delimiter"],
        "decimal": resolved["decimal"],
        "guessed": guessed,
    }


def read_file(path: Path, file_format: str, options: dict[str, Any]) -> CoreMeasurement:
    """Read a stored (or temporary) measurement file with the core readers.

    Parameters
    ----------
    path : pathlib.Path
        The file.
    file_format : {"csv", "mdf"}
    options : dict
        As returned by `read_options`.

    Returns
    -------
    roadload.Measurement

    Raises
    ------
    roadload.MeasurementError
        One line naming what is wrong; it starts with ``upload:`` (the file is read as bytes,
        so no server path appears in the message).
    """
    data = path.read_bytes()
    if file_format != "mdf":
        _check_csv_nul(data, options.get("delimiter") or ",")
    # Bytes, not the path: the readers prefix their message with the source's name, and the
    # temporary file's path is none of the client's business.
    measurement = read_measurement(
        data,
        "mdf" if file_format == "mdf" else "csv",
        delimiter=options.get("delimiter") or ",",
        decimal=options.get("decimal") or ".",
        sample_rate=options.get("sample_rate_hz"),
        time_channel=options.get("time_channel"),
    )
    check_text(measurement)
    return measurement


def _check_csv_nul(data: bytes, delimiter: str) -> None:
    """Refuse a CSV text with a stray NUL, naming the header column or the line.

    The CSV reader calls any NUL near the start "binary content", which is right for a PNG
    sent as .csv but hides a channel name with a NUL in an otherwise good file. So a file
    that is text apart from a few NULs (UTF-8, no other control characters, NUL a small part
    of it: a UTF-16 file is half NULs) is refused here by the NUL rule; anything else is left
    to the reader.
    """
    nuls = data.count(b"\x00")
    if nuls == 0 or nuls * 10 > len(data):
        return
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return
    if any(ord(c) < 32 and c not in "\t\r\n\x00" for c in text):
        return
    at = text.index(NUL)
    line_start = text.rfind("\n", 0, at) + 1
    line = text.count("\n", 0, at) + 1
    if line == 1:
        header = text[: text.find("\n") if "\n" in text else len(text)].rstrip("\r")
        column = text.count(delimiter, 0, at) + 1
        name = header.split(delimiter)[column - 1].strip().replace(NUL, "\\u0000")
        where = f'header column {column} "{name}" (a channel name)'
    else:
        where = f"line {line}, character {at - line_start + 1}"
    raise MeasurementError(f"upload: {where}: {NUL_MESSAGE}")


def check_text(measurement: CoreMeasurement) -> None:
    r"""Refuse a recording whose channel names or units hold a NUL (U+0000).

    They are stored with the row (the summary), and PostgreSQL cannot store NUL while SQLite
    would: refusing it here gives one answer on both backends. The CSV reader refuses NUL
    bytes at the start of a file as binary content, but an MDF4 file carries its names in
    blocks of its own, so the check is on what the readers return, whatever the format.

    Raises
    ------
    roadload.MeasurementError
        ``upload: channel 2 "a\u0000b": name: text must not contain NUL (U+0000)``;
        `message` puts the client's file name in place of ``upload``.
    """
    for index, (name, channel) in enumerate(measurement.channels.items(), start=1):
        # The SI unit and the dimension are the reader's own words, derived from the unit in
        # the file; only what was copied from the file can hold a NUL.
        for member, text in (("name", name), ("unit", channel.original_unit)):
            if find_nul(text) is not None:
                shown = name.replace(NUL, "\\u0000")
                raise MeasurementError(
                    f'upload: channel {index} "{shown}": {member}: {NUL_MESSAGE}'
                )


def message(exc: MeasurementError, filename: str) -> str:
    """Return the reader's message with the client's file name instead of ``upload``."""
    text = str(exc)
    prefix = "upload: "
    if text.startswith(prefix):
        text = f"{filename}: {text[len(prefix) :]}"
    # An API client names the format in the upload's metadata.
    return text.replace("read as format mdf", 'sent with metadata "format": "mdf"')


def stand_in(summary: dict[str, Any]) -> CoreMeasurement:
    """Return a `roadload.Measurement` with the channels of ``summary`` and no samples.

    `roadload.ChannelMap.validate` looks only at channel names, units, dimensions and the time
    channel, so this stand-in lets a map be checked without reading the file again.
    """
    channels = {
        c["name"]: Channel(c["name"], _EMPTY, c["unit"], c["original_unit"], c["dimension"])
        for c in summary["channels"]
    }
    return CoreMeasurement(
        _EMPTY,
        channels,
        summary.get("time_channel"),
        summary.get("format", "csv"),
        bool(summary.get("uniform", True)),
    )


def check_channel_map(obj: Any, summary: dict[str, Any]) -> dict[str, Any]:
    """Parse a channel map and check it against a measurement's summary.

    Returns
    -------
    dict
        The map in its normalised JSON form (`roadload.ChannelMap.to_json`).

    Raises
    ------
    roadload.MeasurementError
        A malformed map, a role's channel missing from the file, or a channel whose unit is of
        the wrong dimension for its role.
    """
    cmap = ChannelMap.parse(obj)
    cmap.validate(stand_in(summary))
    return cmap.to_json()


def effective_channel_map(summary: dict[str, Any], stored: dict[str, Any] | None) -> ChannelMap:
    """Return the map an estimation uses: the stored one, else the default channel names.

    Raises
    ------
    roadload.MeasurementError
        If that map does not fit the file (e.g. no map stored and no default names present).
    """
    measurement = stand_in(summary)
    cmap = ChannelMap.parse(stored) if stored is not None else ChannelMap.default(measurement)
    cmap.validate(measurement)
    return cmap


def proposed_channel_map(summary: dict[str, Any] | None) -> dict[str, Any] | None:
    """Return the channel map the names and units of a parsed upload suggest, checked.

    None when the summary is missing or the proposal would not pass `check_channel_map`
    (no speed, or no response channel): a proposal that could not be stored is not offered.
    """
    if summary is None:
        return None
    proposal = propose_channel_map(summary["channels"])
    try:
        return check_channel_map(proposal, summary)
    except MeasurementError:
        return None


def _envelope(n: int, values: np.ndarray[Any, np.dtype[np.float64]], buckets: int) -> np.ndarray:
    """Return the sample indices of a min/max envelope: each bucket's lowest and highest."""
    if n <= 2 * buckets:
        return np.arange(n)
    edges = np.linspace(0, n, buckets + 1).astype(np.int64)
    picks: list[int] = []
    for lo, hi in itertools.pairwise(edges):
        part = values[lo:hi]
        a, b = lo + int(np.argmin(part)), lo + int(np.argmax(part))
        picks.extend(sorted((a, b)))
    return np.unique(np.asarray(picks, dtype=np.int64))


def preview(measurement: CoreMeasurement, buckets: int) -> dict[str, Any]:
    """Return every channel thinned for a plot, in the units the file gave (before mapping).

    Parameters
    ----------
    measurement : roadload.Measurement
    buckets : int
        Each channel keeps the lowest and the highest sample of this many equal spans of the
        recording (so peaks survive the thinning, unlike every k-th sample).

    Returns
    -------
    dict
        ``{"channels": [{"name", "unit", "time_s": [...], "values": [...]}, ...]}``: values in
        the file's own unit (``unit``, "" when none), time in s.
    """
    out = []
    t = measurement.time_s
    for name, channel in measurement.channels.items():
        # back to the file's numbers: the reader scaled them to SI by the unit's factor
        factor = to_si(channel.original_unit)[2] if channel.original_unit else 1.0
        raw = np.asarray(channel.values) / factor
        keep = _envelope(t.size, raw, buckets)
        out.append(
            {
                "name": name,
                "unit": channel.original_unit,
                "time_s": [float(v) for v in t[keep]],
                "values": [float(v) for v in raw[keep]],
            }
        )
    return {"channels": out}
