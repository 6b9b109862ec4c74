"""Counting a recording's samples and channels before decoding it (CSV pass, MDF4 block walk)."""

from __future__ import annotations

import io
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from roadload import MeasurementError, measurement_extent, read_measurement
from roadload import _measurement_extent as extent_module


def _agrees(data: bytes, **options: object) -> None:
    """The extent is the reader's count, for a file the reader accepts."""
    m = read_measurement(data, **options)  # type: ignore[arg-type]
    e = measurement_extent(data, **options)  # type: ignore[arg-type]
    assert (e.samples, e.channels, e.complete) == (m.n_samples, len(m.channels), True)


def _rows(n: int, width: int = 3, newline: str = "\n") -> str:
    return newline.join(",".join(f"{k * 0.01 + j:.3f}" for j in range(width)) for k in range(n))


@pytest.mark.parametrize(
    ("text", "options"),
    [
        ("time_s,a,b\n" + _rows(40) + "\n", {}),
        ("time_s,a,b\ns,mm,g\n" + _rows(40), {}),  # units row, no final line break
        ("# c\n\ntime,a,b\n  \n" + _rows(40).replace("\n0.2", "\n# end\n\n  \n0.2"), {}),
        ("time_s,a,b\r\n" + _rows(40, newline="\r\n") + "\r\n", {}),
        ("time_s,a,b\r" + _rows(40, newline="\r"), {}),  # old Mac line breaks
        ("\ufefftime_s;a;b\n" + _rows(40).replace(",", ";"), {"delimiter": ";"}),
        ("x,a,b\nms,mm,mm\n" + _rows(40), {}),  # the time column found by its unit
        ("a,b,c\n" + _rows(40), {"sample_rate": 100.0}),  # no time column
        ("zeit,b,c\n" + _rows(40), {}),
        ("t,b,c\n" + _rows(40), {"time_channel": "c"}),
    ],
)
def test_csv_counts_are_the_readers(text: str, options: dict[str, object]) -> None:
    _agrees(text.encode(), **options)


def test_csv_counts_do_not_depend_on_where_chunks_end(monkeypatch: pytest.MonkeyPatch) -> None:
    text = "# c\n\ntime_s,a,b\r\ns,mm,g\r\n" + _rows(60, newline="\r\n") + "\r\n\r\n# x\r\n"
    expected = measurement_extent(text.encode())
    for size in (1, 2, 3, 5, 7, 64):
        monkeypatch.setattr(extent_module, "CHUNK_BYTES", size)
        assert measurement_extent(text.encode()) == expected
    assert expected.samples == 60 and expected.channels == 2


_LINE = st.sampled_from(["data", "blank", "spaces", "comment", "indented comment"])


@settings(max_examples=60, deadline=None)
@given(
    kinds=st.lists(_LINE, min_size=16, max_size=60),
    newline=st.sampled_from(["\n", "\r\n", "\r", "\u2028", "\x0c"]),
    chunk=st.integers(1, 40),
)
def test_csv_counts_match_the_reader_for_any_mix_of_lines(
    kinds: list[str], newline: str, chunk: int
) -> None:
    lines = ["time_s,a"]
    k = 0
    for kind in kinds:
        if kind == "data":
            lines.append(f"{k * 0.01:.2f},{k}")
            k += 1
        else:
            lines.append(
                {"blank": "", "spaces": " \t ", "comment": "#x", "indented comment": "  # y"}[kind]
            )
    lines += [f"{(k + j) * 0.01:.2f},1" for j in range(16)]
    data = newline.join(lines).encode()
    old = extent_module.CHUNK_BYTES
    extent_module.CHUNK_BYTES = chunk
    try:
        _agrees(data)
    finally:
        extent_module.CHUNK_BYTES = old


def test_csv_counting_stops_past_the_sample_limit() -> None:
    data = ("time_s,a\n" + "".join(f"{k},1\n" for k in range(5000))).encode()
    e = measurement_extent(data, max_samples=100)
    assert not e.complete and 100 < e.samples < 5000
    assert measurement_extent(data).samples == 5000


def test_csv_channel_limit_is_known_from_the_header() -> None:
    data = ("time_s," + ",".join(f"c{j}" for j in range(300)) + "\n" + "1," * 300 + "1\n").encode()
    e = measurement_extent(data, max_channels=256)
    assert e.channels == 300 and not e.complete


def test_csv_that_is_not_text_is_left_to_the_reader() -> None:
    assert measurement_extent(b"\x89PNG\r\n\x1a\n\x00\x00" * 100, "csv").samples == 0
    assert measurement_extent(b"   \n\n", "csv").samples == 0
    # latin-1 text is counted, as the reader reads it
    _agrees(("time_s,d\xe9bit\n" + _rows(20, 2)).encode("latin-1"))


def test_csv_header_without_end_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(extent_module, "MAX_HEADER_CHARS", 100)
    with pytest.raises(MeasurementError, match=r"^upload: header line longer than 100"):
        measurement_extent(b"a," * 200)


def test_csv_file_is_read_in_chunks(tmp_path: pytest.TempPathFactory) -> None:
    path = tmp_path / "big.csv"  # type: ignore[operator]
    with open(path, "w") as fh:
        fh.write("time_s,a\n")
        for block in range(20):
            fh.write("".join(f"{block * 10000 + k},1\n" for k in range(10000)))
    e = measurement_extent(path)
    assert (e.samples, e.channels) == (200_000, 1)


# ------------------------------------------------------------------------------------------
# MDF4
# ------------------------------------------------------------------------------------------


def _mdf(compression: int = 0) -> bytes:
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    fast = np.arange(0.0, 2.0, 0.002)
    slow = np.arange(0.0, 2.0, 0.01)
    mdf.append(
        [
            Signal(np.sin(fast), fast, name="acc_body", unit="m/s^2"),
            Signal(np.full(fast.size, 12.0), fast, name="travel", unit="mm"),
            Signal(np.array([b"ab"] * fast.size), fast, name="label", encoding="utf-8"),
        ]
    )
    mdf.append([Signal(36.0 + slow, slow, name="speed_kmh", unit="km/h")])
    mdf.append([Signal(slow, slow, name="travel", unit="mm")])  # a repeated name
    buf = io.BytesIO()
    mdf.save(buf, compression=compression)
    return buf.getvalue()


def _link(data: bytes, offset: int, index: int) -> int:
    return int(struct.unpack_from("<Q", data, offset + 24 + 8 * index)[0])


def _set_link(data: bytearray, offset: int, index: int, value: int) -> None:
    struct.pack_into("<Q", data, offset + 24 + 8 * index, value)


@pytest.mark.parametrize("compression", [0, 2])
def test_mdf_counts_bound_the_readers(compression: int) -> None:
    data = _mdf(compression)
    m = read_measurement(data)
    e = measurement_extent(data)
    assert e.format == "mdf" and e.complete
    assert e.channels == len(m.channels) == 3  # the string channel and the repeat not counted
    # the largest cycle count; the reader keeps the span every channel covers
    assert e.samples == 1000 >= m.n_samples


def test_mdf_with_a_self_linked_data_group_is_refused() -> None:
    data = bytearray(_mdf())
    dg = _link(data, 64, 0)
    _set_link(data, dg, 0, dg)
    match = r"^upload: corrupt MDF4.*data group chain links back"
    with pytest.raises(MeasurementError, match=match):
        measurement_extent(bytes(data))


def test_mdf_with_a_channel_chain_cycle_is_refused() -> None:
    data = bytearray(_mdf())
    dg = _link(data, 64, 0)
    cg = _link(data, dg, 1)
    first = _link(data, cg, 1)
    second = _link(data, first, 0)
    _set_link(data, second, 0, first)
    with pytest.raises(MeasurementError, match=r"channel chain of the channel group .*link cycle"):
        measurement_extent(bytes(data))


def test_mdf_link_out_of_the_file_is_refused() -> None:
    data = bytearray(_mdf())
    dg = _link(data, 64, 0)
    _set_link(data, dg, 1, len(data) + 4096)
    with pytest.raises(MeasurementError, match=r"outside the file"):
        measurement_extent(bytes(data))


def test_mdf_link_to_the_wrong_block_is_refused() -> None:
    data = bytearray(_mdf())
    dg = _link(data, 64, 0)
    _set_link(data, dg, 1, dg)  # the first channel group is the data group itself
    with pytest.raises(MeasurementError, match=r"##DG block where a ##CG block belongs"):
        measurement_extent(bytes(data))


def test_mdf_truncated_is_refused() -> None:
    data = _mdf()
    with pytest.raises(MeasurementError, match=r"truncated or corrupt MDF4"):
        measurement_extent(data[: len(data) // 2])


def test_mdf_counts_are_complete_whatever_the_limits() -> None:
    e = measurement_extent(_mdf(), max_channels=1, max_samples=10)
    assert e.complete and (e.samples, e.channels) == (1000, 3)


def test_not_mdf4_is_left_to_the_reader() -> None:
    assert measurement_extent(b"MDF     3.30    ", "mdf").samples == 0
    assert measurement_extent(b"hello", "mdf").channels == 0
