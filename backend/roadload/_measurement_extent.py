"""How large a recording is, read before any of it is decoded.

`measurement_extent` counts the time samples and channels of a CSV or ASAM MDF4 file the way
`roadload.read_measurement` would see them, without building a single array:

- CSV: one streaming pass over the bytes, a chunk at a time, counting the lines the reader keeps
  (not blank, not ``#`` comments) with the same line breaks (`str.splitlines`) and the same
  header, units-row and time-column rules. Memory is one chunk, whatever the file's size.
- MDF4: a walk over the few blocks that say how much data there is (identification block,
  ``##HD``, the ``##DG`` → ``##CG`` → ``##CN`` chains, the data lists under each data group).
  Every link is checked to stay inside the file, and every chain to end: a chain that links
  back into itself (the loop a hostile file sends asammdf into) or a link out of the file is
  refused with a `MeasurementError` naming the block. The sample count is the largest
  ``cg_cycle_count`` of a channel group holding a counted channel; the channel count is that
  of numeric, non-master channels with distinct names, as the reader keeps them.

Both counts are upper bounds of what the reader returns (the reader may still drop a channel,
e.g. a numeric one with a text conversion, or shorten the time base to the span every channel
covers), so a limit checked on them never lets a larger recording through. A file that is not
of the format at all (binary content sent as CSV, no MDF identification block) is reported
with zero counts: the reader's own message says what is wrong with it.

Block layouts follow ASAM MDF 4.1/4.2 (every block: 4-byte id ``##XX``, 4 reserved bytes,
uint64 length, uint64 link count, the links, then the data section; little-endian).
"""

from __future__ import annotations

import codecs
import io
import os
import re
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Final, Literal

import numpy as np
import numpy.typing as npt

from roadload._measurement import MeasurementError, _fail, _parse_number, _time_column

__all__ = ["MeasurementExtent", "measurement_extent"]

CHUNK_BYTES: Final[int] = 1 << 20
"""Bytes read at a time by the CSV pass."""

MAX_HEADER_CHARS: Final[int] = 1 << 20
"""Longest CSV header line accepted (256 channel names of 4 000 characters fit)."""

MAX_MDF_BLOCKS: Final[int] = 1 << 18
"""Most MDF4 blocks the walk visits before it calls the structure too large to check."""

MAX_COMPOSITION_DEPTH: Final[int] = 16
"""Deepest nesting of MDF4 channel compositions (structures of structures) followed."""

MAX_LINKS: Final[int] = 1 << 20
"""Most links one MDF4 block may have (a data list of a million blocks is 8 MB of links)."""

_NAME_BYTES: Final[int] = 1024  # a channel name is compared on its first kilobyte

# What str.splitlines (which the CSV reader uses) breaks lines at.
_LINE_BREAKS: Final[str] = "\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"
# A line the reader skips: blank, or a comment, in lines joined with "\n" (splitlines left no
# other break in them); "\s" is str.isspace, the reader's strip(), minus the joining "\n".
_SKIPPED_LINE = re.compile(r"^[^\S\n]*(?:#.*)?$", re.MULTILINE)


@dataclass(frozen=True)
class MeasurementExtent:
    """Counts of a recording, from its metadata (MDF4) or a counting pass (CSV).

    Attributes
    ----------
    format : {"csv", "mdf"}
    samples : int
        Time samples (an upper bound of the reader's). When ``complete`` is False the count
        stopped early: there are at least this many.
    channels : int
        Channels besides the time base (an upper bound of the reader's), always counted.
    complete : bool
        False when the samples were not counted to the end: a CSV file stops being counted
        past ``max_samples``, or is not counted at all when its header already has more
        than ``max_channels`` channels.
    """

    format: Literal["csv", "mdf"]
    samples: int
    channels: int
    complete: bool = True


def measurement_extent(
    source: str | os.PathLike[str] | bytes | BinaryIO,
    format: Literal["csv", "mdf"] | None = None,
    *,
    delimiter: str = ",",
    decimal: str = ".",
    sample_rate: float | None = None,
    time_channel: str | None = None,
    max_samples: int | None = None,
    max_channels: int | None = None,
) -> MeasurementExtent:
    """Count the samples and channels of a recording without decoding it.

    Parameters
    ----------
    source : str, os.PathLike, bytes or binary file
        The file (read in chunks, never whole), its content, or an open binary file.
    format : {"csv", "mdf"}, optional
        As `roadload.read_measurement`: by default ``"mdf"`` when the file starts with the MDF
        identification block.
    delimiter, decimal, sample_rate, time_channel
        The CSV reader's options (they decide the header, the units row and the time column).
    max_samples, max_channels : int, optional
        Stop counting a CSV file's rows once the result is known to be over a limit (the
        result is then not ``complete``). An MDF4 file's counts come from its metadata and
        are always complete.

    Returns
    -------
    MeasurementExtent

    Raises
    ------
    MeasurementError
        One line, prefixed ``upload:`` for bytes or a file object (the path otherwise): an
        MDF4 file whose block structure links out of the file, back into one of its chains,
        or is not the blocks it says; a CSV header longer than `MAX_HEADER_CHARS`.
    """
    if isinstance(source, bytes | bytearray | memoryview):
        return measurement_extent(
            io.BytesIO(bytes(source)),
            format,
            delimiter=delimiter,
            decimal=decimal,
            sample_rate=sample_rate,
            time_channel=time_channel,
            max_samples=max_samples,
            max_channels=max_channels,
        )
    if isinstance(source, str | os.PathLike):
        path = Path(source)
        try:
            with open(path, "rb") as fh:
                return _extent(
                    fh, str(path), format, delimiter, decimal, sample_rate, time_channel,
                    max_samples, max_channels,
                )  # fmt: skip
        except OSError as exc:
            raise _fail(f"{path}: {exc.strerror or exc}") from None
    return _extent(
        source, "upload", format, delimiter, decimal, sample_rate, time_channel,
        max_samples, max_channels,
    )  # fmt: skip


def _extent(
    fh: BinaryIO,
    label: str,
    format: Literal["csv", "mdf"] | None,
    delimiter: str,
    decimal: str,
    sample_rate: float | None,
    time_channel: str | None,
    max_samples: int | None,
    max_channels: int | None,
) -> MeasurementExtent:
    fh.seek(0)
    head = fh.read(64)
    fh.seek(0)
    if format is None:
        format = "mdf" if head.startswith(b"MDF ") else "csv"
    try:
        if format == "mdf":
            # The walk is bounded by MAX_MDF_BLOCKS, so it always counts to the end.
            return _MdfWalk(fh).run(head)
        return _csv_extent(
            fh, delimiter, decimal, sample_rate, time_channel, max_samples, max_channels
        )
    except MeasurementError as exc:
        raise _fail(f"{label}: {exc}") from None


# ------------------------------------------------------------------------------------------
# CSV
# ------------------------------------------------------------------------------------------


def _csv_extent(
    fh: BinaryIO,
    delimiter: str,
    decimal: str,
    sample_rate: float | None,
    time_channel: str | None,
    max_samples: int | None,
    max_channels: int | None,
) -> MeasurementExtent:
    head = fh.read(4096)
    if b"\x00" in head or head.startswith(b"MDF "):
        return MeasurementExtent("csv", 0, 0)  # binary: the reader says so
    try:
        return _csv_count(
            fh, "utf-8-sig", delimiter, decimal, time_channel, max_samples, max_channels
        )
    except UnicodeDecodeError:
        pass
    # The reader falls back to latin-1 for a file that is not UTF-8, if it reads as text.
    text_head = head.decode("latin-1")
    if any(ord(c) < 32 and c not in "\t\r\n" for c in text_head):
        return MeasurementExtent("csv", 0, 0)
    return _csv_count(fh, "latin-1", delimiter, decimal, time_channel, max_samples, max_channels)


def _is_kept(line: str) -> bool:
    stripped = line.strip()
    return bool(stripped) and not stripped.startswith("#")


def _csv_count(
    fh: BinaryIO,
    encoding: str,
    delimiter: str,
    decimal: str,
    time_channel: str | None,
    max_samples: int | None,
    max_channels: int | None,
) -> MeasurementExtent:
    header: list[str] | None = None
    first_row: str | None = None  # the first line under the header: a units row or data
    first_row_done = False
    kept = 0  # kept lines after the header
    channels = 0
    carry = ""
    decoder = codecs.getincrementaldecoder(encoding)(errors="strict")
    fh.seek(0)
    while raw := fh.read(CHUNK_BYTES):
        breaks = _plain_breaks(raw) if first_row_done and not decoder.getstate()[0] else None
        if breaks is not None:
            # The common case, at memory speed: see `_plain_breaks`.
            kept, carry = _count_plain(raw, breaks, kept, carry)
            if max_samples is not None and kept - 1 > max_samples:
                return MeasurementExtent("csv", kept - 1, channels, complete=False)
            continue
        text = carry + decoder.decode(raw)
        lines = text.splitlines()
        if text and text[-1] not in _LINE_BREAKS and lines:
            carry = lines.pop()  # the line goes on in the next chunk
        else:
            carry = ""
        start = 0
        # The header and the row under it are looked at line by line; they are at the top.
        while (header is None or not first_row_done) and start < len(lines):
            line = lines[start]
            start += 1
            if not _is_kept(line):
                continue
            if header is None:
                header = [h.strip().strip('"') for h in line.split(delimiter)]
                channels = _csv_channels(header, None, time_channel)
                # Without the units row a time column named by its unit is not known yet.
                if max_channels is not None and len(header) - 1 > max_channels:
                    return MeasurementExtent("csv", 0, channels, complete=False)
            else:
                first_row, first_row_done = line, True
                kept += 1
        if header is None:
            if len(carry) > MAX_HEADER_CHARS:
                raise _fail(f"header line longer than {MAX_HEADER_CHARS} characters")
            continue
        if not first_row_done and len(carry) > MAX_HEADER_CHARS:
            # A first row this long is no units row; it counts as a sample.
            first_row_done = True
            kept += 1
            carry = _reduced(carry)
            continue
        rest = lines[start:]
        if rest:
            kept += len(rest) - len(_SKIPPED_LINE.findall("\n".join(rest)))
        if first_row_done:
            # Only whether the partial line is blank, a comment or data matters from here on;
            # keeping that, not the line, bounds the memory on a file without line breaks.
            carry = _reduced(carry)
        if max_samples is not None and kept - 1 > max_samples:
            return MeasurementExtent("csv", kept - 1, channels, complete=False)
    carry += decoder.decode(b"", final=True)
    if carry and _is_kept(carry):
        if header is None:
            header = [h.strip().strip('"') for h in carry.split(delimiter)]
            channels = _csv_channels(header, None, time_channel)
        else:
            if not first_row_done:
                first_row, first_row_done = carry, True
            kept += 1
    if header is None:
        return MeasurementExtent("csv", 0, 0)  # empty: the reader says so
    units = None
    if first_row is not None:
        cells = [c.strip().strip('"') for c in first_row.split(delimiter)]
        try:
            for cell in cells:
                _parse_number(cell, decimal)
        except ValueError:
            units = [u.strip("[]() ") for u in cells]
    samples = kept - (1 if units is not None else 0)
    if units is not None and len(units) == len(header):
        channels = _csv_channels(header, units, time_channel)
    return MeasurementExtent("csv", samples, channels)


_NOT_PLAIN_BYTES: Final[bytes] = b"\r\x0b\x0c\x1c\x1d\x1e\x1f#"
_BLANK_START: Final[npt.NDArray[np.bool_]] = np.zeros(256, dtype=bool)
_BLANK_START[[ord("\n"), ord(" "), ord("\t")]] = True


def _plain_breaks(raw: bytes) -> npt.NDArray[np.intp] | None:
    r"""Return the offsets of a chunk's ``\n``, if those are all its lines' breaks and kept.

    That is so when the chunk is ASCII (no other line break, no multi-byte whitespace), has no
    ``#`` (no comment) and no line that starts blank (so none is blank). None otherwise.
    Numpy and `bytes.translate` run at memory speed, ten times faster than a regular
    expression or ``in`` with a pattern starting with the most common byte.
    """
    if not raw.isascii() or len(raw.translate(None, _NOT_PLAIN_BYTES)) != len(raw):
        return None
    octets = np.frombuffer(raw, dtype=np.uint8)
    breaks = np.flatnonzero(octets == 10)
    after = breaks[breaks + 1 < octets.size] + 1
    if _BLANK_START[octets[after]].any():
        return None
    return breaks


def _count_plain(
    raw: bytes, breaks: npt.NDArray[np.intp], kept: int, carry: str
) -> tuple[int, str]:
    """Count the lines of a plain chunk; return the new count and the reduced carry."""
    if breaks.size == 0:
        return kept, _reduced(carry + raw.decode("ascii"))
    first = raw[: int(breaks[0])].decode("ascii")
    # Lines wholly inside the chunk all count; the first one continues the previous chunk's.
    kept += int(breaks.size) - 1 + (1 if _reduced(carry + first) == "x" else 0)
    return kept, _reduced(raw[int(breaks[-1]) + 1 :].decode("ascii"))


def _reduced(line: str) -> str:
    stripped = line.lstrip()
    if not stripped:
        return " " if line else ""
    return "#" if stripped[0] == "#" else "x"


def _csv_channels(header: list[str], units: list[str] | None, time_channel: str | None) -> int:
    try:
        time_index = _time_column(header, units or [""] * len(header), time_channel)
    except MeasurementError:
        return len(header)  # the named time column is missing: the reader says so
    return len(header) - (0 if time_index is None else 1)


# ------------------------------------------------------------------------------------------
# MDF4
# ------------------------------------------------------------------------------------------

_HEADER = struct.Struct("<4s4xQQ")
_U64 = struct.Struct("<Q")

# cn_data_type values the reader turns into numbers: unsigned and signed integers, IEEE floats
# (little- and big-endian). Strings, byte arrays, MIME, CANopen dates and complex are not.
_NUMERIC_TYPES: Final[frozenset[int]] = frozenset(range(6))
_CN_TYPE_VALUE: Final[int] = 0  # a fixed-length data channel (1, 2, 3: VLSD, master, virtual)
_CG_FLAG_VLSD: Final[int] = 1


@dataclass
class _Block:
    offset: int
    kind: bytes
    links: tuple[int, ...]
    data: bytes


class _MdfWalk:
    """One walk over an MDF4 file's block structure (see the module's docstring)."""

    def __init__(self, fh: BinaryIO) -> None:
        self.fh = fh
        fh.seek(0, io.SEEK_END)
        self.size = fh.tell()
        self.visited = 0
        self.names: set[bytes] = set()
        self.samples = 0

    def run(self, head: bytes) -> MeasurementExtent:
        if len(head) < 64 or not head.startswith(b"MDF ") or head[8:9] != b"4":
            return MeasurementExtent("mdf", 0, 0)  # not MDF4, or truncated: the reader says so
        hd = self.block(64, b"##HD", "the header block")
        # hd links: dg_first, fh_first, ch_first, at_first, ev_first, md_comment
        self.link_count(hd, 6)
        for name, index, kind in (
            ("file history", 1, b"##FH"),
            ("attachment", 3, b"##AT"),
            ("event", 4, b"##EV"),
        ):
            for _ in self.chain(hd.links[index], kind, f"the {name} chain", next_link=0):
                pass
        for dg in self.chain(hd.links[0], b"##DG", "the data group chain", next_link=0):
            self.link_count(dg, 4)  # dg_next, cg_first, data, md_comment
            self.data_blocks(dg.links[2], f"data group at offset {dg.offset}")
            for cg in self.chain(dg.links[1], b"##CG", "a channel group chain", next_link=0):
                self.channel_group(cg)
        return MeasurementExtent("mdf", self.samples, len(self.names))

    def channel_group(self, cg: _Block) -> None:
        # cg links: cg_next, cn_first, tx_acq_name, si_acq_source, sr_first, md_comment
        # [, cg_master (4.2)]; data: record_id u64, cycle_count u64, flags u16, ...
        self.link_count(cg, 6)
        if len(cg.data) < 18:
            raise self.corrupt(cg, "its data section is too short for a channel group")
        cycle_count = _U64.unpack_from(cg.data, 8)[0]
        flags = struct.unpack_from("<H", cg.data, 16)[0]
        before = len(self.names)
        self.channels(cg.links[1], f"channel group at offset {cg.offset}", 0)
        if len(self.names) > before and not flags & _CG_FLAG_VLSD:
            self.samples = max(self.samples, cycle_count)

    def channels(self, first: int, where: str, depth: int) -> None:
        if depth > MAX_COMPOSITION_DEPTH:
            raise _fail(
                f"corrupt MDF4 file: channel compositions in the {where} nest deeper than "
                f"{MAX_COMPOSITION_DEPTH} levels"
            )
        for cn in self.chain(first, b"##CN", f"the channel chain of the {where}", next_link=0):
            # cn links: cn_next, composition, tx_name, si_source, cc_conversion, data,
            # md_unit, md_comment, ...; data: cn_type u8, sync_type u8, data_type u8, ...
            self.link_count(cn, 8)
            if len(cn.data) < 3:
                raise self.corrupt(cn, "its data section is too short for a channel")
            cn_type, data_type = cn.data[0], cn.data[2]
            composition = cn.links[1]
            if composition:
                kind = self.block(composition, None, f"the composition of channel {cn.offset}")
                if kind.kind == b"##CN":
                    self.channels(composition, where, depth + 1)
                continue  # an array or a structure: not one numeric signal
            if cn_type == _CN_TYPE_VALUE and data_type in _NUMERIC_TYPES:
                self.names.add(self.name(cn.links[2]))
            if cn.links[5]:
                self.data_blocks(cn.links[5], f"channel at offset {cn.offset}")

    def name(self, link: int) -> bytes:
        if not link:
            return b""
        tx = self.header(link, "a channel name")
        self.fh.seek(link + 24)
        return self.fh.read(min(tx[1] - 24, _NAME_BYTES)).split(b"\x00", 1)[0]

    def data_blocks(self, first: int, where: str) -> None:
        """Walk the data lists under a link (DL/LD chains, an HL); the data is not read."""
        if not first:
            return
        block = self.block(first, None, f"the data of the {where}")
        if block.kind == b"##HL":
            self.link_count(block, 1)
            first = block.links[0]
            if not first:
                return
            block = self.block(first, None, f"the data of the {where}")
        if block.kind not in (b"##DL", b"##LD"):
            return  # DT, DZ, SD, RD, DV, DI, a VLSD channel group: one block
        kind = block.kind
        for _ in self.chain(first, kind, f"the data list chain of the {where}", next_link=0):
            pass  # the links were checked to stay in the file; the data is not read

    def chain(self, first: int, kind: bytes, what: str, *, next_link: int) -> Iterator[_Block]:
        """Yield the blocks of a linked list, refusing one that links back into itself."""
        seen: set[int] = set()
        offset = first
        while offset:
            if offset in seen:
                raise _fail(
                    f"corrupt MDF4 file: {what} links back to the {kind.decode()} block at "
                    f"offset {offset} (a link cycle)"
                )
            seen.add(offset)
            block = self.block(offset, kind, what)
            yield block
            offset = block.links[next_link] if block.links else 0

    def header(self, offset: int, what: str) -> tuple[bytes, int, int]:
        """Read and check a block header: (id, length, link count)."""
        self.visited += 1
        if self.visited > MAX_MDF_BLOCKS:
            raise _fail(
                f"MDF4 file with more than {MAX_MDF_BLOCKS} blocks in its structure; "
                "this service does not read files this complex"
            )
        if offset < 64 or offset + 24 > self.size:
            raise _fail(
                f"truncated or corrupt MDF4 file: {what} links to offset {offset}, outside "
                f"the file ({self.size} bytes)"
            )
        self.fh.seek(offset)
        kind, length, count = _HEADER.unpack(self.fh.read(24))
        if not kind.startswith(b"##"):
            raise _fail(
                f"corrupt MDF4 file: {what} links to offset {offset}, where no block starts"
            )
        if length < 24 + 8 * count or offset + length > self.size:
            raise _fail(
                f"truncated or corrupt MDF4 file: the {kind.decode('ascii', 'replace')} block "
                f"at offset {offset} claims {length} bytes and {count} links, past the end "
                f"of the file ({self.size} bytes)"
            )
        return kind, length, count

    def block(self, offset: int, kind: bytes | None, what: str) -> _Block:
        """Read a block's header, links and (a bounded part of) its data section."""
        found, length, count = self.header(offset, what)
        if kind is not None and found != kind:
            raise _fail(
                f"corrupt MDF4 file: {what} links to offset {offset}, a "
                f"{found.decode('ascii', 'replace')} block where a {kind.decode()} block "
                "belongs"
            )
        if count > MAX_LINKS:
            raise _fail(
                f"corrupt MDF4 file: the {found.decode('ascii', 'replace')} block at offset "
                f"{offset} claims {count} links, more than {MAX_LINKS}"
            )
        raw = self.fh.read(8 * count)
        links = struct.unpack(f"<{count}Q", raw)
        for link in links:
            if link and (link < 64 or link + 24 > self.size):
                raise _fail(
                    f"truncated or corrupt MDF4 file: the {found.decode()} block at offset "
                    f"{offset} links to offset {link}, outside the file ({self.size} bytes)"
                )
        # The fixed-size data sections used here are short; a data block's payload is not read.
        data = self.fh.read(min(length - 24 - 8 * count, 64))
        return _Block(offset, found, links, data)

    def link_count(self, block: _Block, least: int) -> None:
        if len(block.links) < least:
            raise self.corrupt(block, f"it has {len(block.links)} links, at least {least} needed")

    @staticmethod
    def corrupt(block: _Block, why: str) -> MeasurementError:
        return _fail(
            f"corrupt MDF4 file: the {block.kind.decode()} block at offset {block.offset}: {why}"
        )
