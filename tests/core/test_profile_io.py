"""Road-profile writers and readers: CSV and ASAM OpenCRG ASCII (LRFI)."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from roadload._profile_io import (
    read_opencrg,
    read_profile_csv,
    write_opencrg,
    write_profile_csv,
)

DATA = Path(__file__).parent / "data"

# The profile behind tests/core/data/golden_profile.crg, which was typed by hand from the ASAM
# layout (not produced by the writer): rounding to 7 decimals, a tiny negative that must not
# print as "-0.0000000", and -12.25, which needs the 6-decimal fallback to fit 10 characters.
GOLDEN_HEIGHTS = [0.0, 0.00123456789, -0.0023456, -3e-8, 1.5, -12.25]
GOLDEN_STEP = 0.05
GOLDEN_COMMENT = "roadload golden profile: 6 samples at 0.05 m"


# --- OpenCRG ----------------------------------------------------------------------------------


def test_opencrg_writer_matches_the_hand_written_golden_file(tmp_path: Path) -> None:
    golden = (DATA / "golden_profile.crg").read_text(encoding="ascii")
    buffer = io.StringIO()
    write_opencrg(buffer, GOLDEN_HEIGHTS, GOLDEN_STEP, comment=GOLDEN_COMMENT)
    assert buffer.getvalue() == golden
    # and through a path: LF line ends, ASCII
    path = tmp_path / "profile.crg"
    write_opencrg(path, GOLDEN_HEIGHTS, GOLDEN_STEP, comment=GOLDEN_COMMENT)
    assert path.read_bytes() == golden.encode("ascii")


def test_opencrg_reads_the_golden_file() -> None:
    distance, heights = read_opencrg(DATA / "golden_profile.crg")
    np.testing.assert_allclose(distance, np.arange(6) * 0.05, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(heights, [0.0, 0.0012346, -0.0023456, 0.0, 1.5, -12.25])


def test_opencrg_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(8608)
    heights = 0.02 * rng.standard_normal(2_000)
    path = tmp_path / "road.crg"
    write_opencrg(path, heights, 0.05)
    distance, back = read_opencrg(path)
    # u = start + i · increment, the same float arithmetic as the writer's grid
    np.testing.assert_array_equal(distance, np.arange(heights.size) * 0.05)
    # LRFI keeps 7 decimals: rounding error at most half of 1e-7 m (plus the float's own ulp)
    assert np.max(np.abs(back - heights)) <= 0.5e-7 + 1e-15
    for line in path.read_text(encoding="ascii").splitlines():
        assert len(line) <= 80
    header = path.read_text(encoding="ascii").split("$$$$\n")[0].splitlines()
    assert all(len(line) <= 72 for line in header)


def test_opencrg_reads_asam_style_headers() -> None:
    # Written for this test in the style of ASAM's hand-made examples: "!" in-line comments,
    # "*" comment records, "$!" block ends, a virtual U: channel, upper/lower case keywords,
    # seven sections numbered right to left, a long "$$$$…" separator.
    text = "\n".join(
        [
            "$CT                                   ! free text",
            "a 7-column straight road, 3 m wide",
            "$!*************************************",
            "$ROAD_CRG                             ! road parameters",
            "reference_line_start_u   = 10.0",
            "REFERENCE_LINE_INCREMENT = 0.25       ! u step",
            "LONG_SECTION_V_RIGHT     =-1.50",
            "LONG_SECTION_V_LEFT      = 1.50",
            "LONG_SECTION_V_INCREMENT = 0.50",
            "$!*************************************",
            "$KD_DEFINITION",
            "#:LRFI                                ! text, real",
            "U:reference line u,m,10.0,0.25",
            *[f"D:long section {k},m" for k in range(1, 8)],
            "$",
            "* the centre column (section 4) is on the reference line",
            "$$$$$$$$10$$$$$$$$20$$$$$$$$30$$$$$$$$40$$$$$$$$50$$$$$$$$60$$$$$$$$70$$",
            " 0.0000000 0.0000000 0.0000000 0.0100000 0.0000000 0.0000000 0.0000000",
            " *missing* 0.0000000 0.0000000-0.0200000 0.0000000 0.0000000 *missing*",
            " 0.0000000 0.0000000 0.0000000 0.0300000 0.0000000 0.0000000 0.0000000",
            "",
        ]
    )
    distance, heights = read_opencrg(io.StringIO(text))
    np.testing.assert_array_equal(distance, [10.0, 10.25, 10.5])
    np.testing.assert_array_equal(heights, [0.01, -0.02, 0.03])


def test_opencrg_reads_wrapped_rows_and_positioned_sections() -> None:
    # nine channels: 8 fields in the first record of a row, the ninth wraps to the next;
    # sections named by position, the one at v = 0 is the sixth
    positions = [-1.25, -1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75]
    header = [
        "$CT",
        "$",
        "$ROAD_CRG",
        "REFERENCE_LINE_INCREMENT = 1.0",
        "$",
        "$KD_Definition",
        "#:LRFI",
        *[f"D:long section at v = {v:.3f},m" for v in positions],
        "$",
        "$$$$",
    ]
    rows = []
    for i in range(3):
        values = [f"{(10 * i + k) / 1000:10.7f}" for k in range(9)]
        rows += ["".join(values[:8]), values[8]]
    distance, heights = read_opencrg(io.StringIO("\n".join(header + rows) + "\n"))
    np.testing.assert_array_equal(distance, [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(heights, [0.005, 0.015, 0.025])


def test_opencrg_long_comment_is_wrapped_and_width_is_used() -> None:
    buffer = io.StringIO()
    comment = "word " * 40 + "\nsecond paragraph"
    write_opencrg(buffer, [0.0, 0.001], 0.1, comment=comment, half_width_m=1.25)
    text = buffer.getvalue()
    ct = text.split("\n$\n", 1)[0].splitlines()[1:]
    assert len(ct) == 4 and all(len(line) <= 72 for line in ct)
    assert ct[-1] == "second paragraph"
    assert "LONG_SECTION_V_RIGHT     = -1.25" in text
    assert "LONG_SECTION_V_INCREMENT = 1.25" in text
    # the default comment is valid too
    write_opencrg(io.StringIO(), [0.0], 0.1)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"heights": []}, "empty"),
        ({"heights": [0.0, math.nan]}, "sample 1"),
        ({"heights": [[0.0, 1.0]]}, "1-D"),
        ({"heights": [2e10]}, "10-character"),
        ({"heights": [-2e9]}, "10-character"),
        ({"spatial_step_m": 0.0}, "spatial_step_m"),
        ({"spatial_step_m": "0.05"}, "spatial_step_m"),
        ({"half_width_m": -1.0}, "half_width_m"),
        ({"comment": "$ROAD_CRG"}, r"start with '\$'"),
        ({"comment": "route de Gérardmer"}, "ASCII"),
        ({"comment": "tab\there"}, "control"),
    ],
)
def test_opencrg_writer_errors(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"heights": [0.0, 0.01], "spatial_step_m": 0.05}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        write_opencrg(io.StringIO(), **args)  # type: ignore[arg-type]


def _crg(layout: str = "LRFI", data: str = " 0.0100000 0.0100000 0.0100000\n") -> str:
    golden = (DATA / "golden_profile.crg").read_text(encoding="ascii")
    head = golden.split("$$$$\n")[0].replace("#:LRFI", f"#:{layout}")
    return head + "$$$$\n" + data


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (_crg("KRBI"), "not supported"),
        (_crg().replace("$$$$\n", ""), r"\$\$\$\$"),
        (_crg().replace("#:LRFI\n", ""), "layout"),
        (
            _crg().replace("D:long section 1,m\nD:long section 2,m\nD:long section 3,m\n", ""),
            "long section",
        ),
        (_crg().replace("REFERENCE_LINE_INCREMENT = 0.05\n", ""), "INCREMENT"),
        (_crg().replace("= 0.05", "= zero"), "not a number"),
        (_crg(data=" 0.0100000 *missing* 0.0100000\n"), "missing value"),
        (_crg(data=" 0.0100000 0.01abc00 0.0100000\n"), "not a number"),
        (_crg(data=""), "no data"),
        (_crg().replace("$KD_Definition", "$ROAD_CRG_OPTS\n$KD_Definition"), "inside"),
    ],
)
def test_opencrg_reader_errors(text: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        read_opencrg(io.StringIO(text))


# --- CSV --------------------------------------------------------------------------------------


def test_csv_layout(tmp_path: Path) -> None:
    path = tmp_path / "road.csv"
    write_profile_csv(path, [0.1, -0.2, 1 / 3], 0.05)
    assert path.read_text(encoding="ascii").splitlines() == [
        "distance_m,height_m",
        "0.0,0.1",
        "0.05,-0.2",
        "0.1,0.3333333333333333",
    ]


def test_csv_to_an_open_file_leaves_it_open() -> None:
    buffer = io.StringIO()
    write_profile_csv(buffer, [0.0], 1.0)
    assert not buffer.closed
    buffer.seek(0)
    distance, heights = read_profile_csv(buffer)
    assert distance.tolist() == [0.0] and heights.tolist() == [0.0]


@settings(max_examples=40, deadline=None)
@given(
    heights=st.lists(
        st.floats(allow_nan=False, allow_infinity=False, width=64), min_size=1, max_size=50
    ),
    step=st.floats(min_value=1e-4, max_value=10.0),
)
def test_csv_round_trip_is_exact(heights: list[float], step: float) -> None:
    buffer = io.StringIO()
    write_profile_csv(buffer, heights, step)
    buffer.seek(0)
    distance, back = read_profile_csv(buffer)
    # repr is the shortest text that parses back to the same float64: bit-for-bit equality
    assert back.tolist() == heights
    assert distance.tolist() == (np.arange(len(heights)) * step).tolist()


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "empty"),
        ("x,y\n0,0\n", "header"),
        ("distance_m,height_m\n", "no samples"),
        ("distance_m,height_m\n0.0,0.1,7\n", "line 2: expected 2 values"),
        ("distance_m,height_m\n0.0,0.1\n0.05,abc\n", "line 3: not numbers"),
        ("distance_m,height_m\n0.0,inf\n", "line 2: values must be finite"),
        ("distance_m,height_m\n0.1,0.0\n0.1,0.0\n", "line 3: distance"),
    ],
)
def test_csv_reader_errors(text: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        read_profile_csv(io.StringIO(text))


def test_csv_reader_accepts_a_byte_order_mark_and_blank_tail(tmp_path: Path) -> None:
    path = tmp_path / "excel.csv"
    path.write_bytes(b"\xef\xbb\xbfdistance_m,height_m\r\n0,0.5\r\n1,0.25\r\n\r\n")
    distance, heights = read_profile_csv(path)
    assert distance.tolist() == [0.0, 1.0] and heights.tolist() == [0.5, 0.25]


@pytest.mark.parametrize(
    ("heights", "step", "match"),
    [
        ([], 0.05, "empty"),
        ([0.0, math.inf], 0.05, "sample 1"),
        ([0.0], -0.05, "spatial_step_m"),
        ([0.0], math.nan, "spatial_step_m"),
    ],
)
def test_csv_writer_errors(heights: list[float], step: float, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        write_profile_csv(io.StringIO(), heights, step)


def test_a_path_or_a_file_is_required() -> None:
    with pytest.raises(ValueError, match="path or a text file"):
        write_profile_csv(42, [0.0], 0.05)  # type: ignore[arg-type]
