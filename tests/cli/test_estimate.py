"""``roadload estimate``: a recording in, a profile and statistics out; bad files in one line."""

from __future__ import annotations

import io
import json
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from roadload import DEFAULT_VEHICLE, generate_profile, read_opencrg, read_profile_csv, simulate
from roadload_cli.main import main

FS = 500.0
SPEED_KMH = 72.0
ROLES = ("suspension_travel", "sprung_acceleration", "unsprung_acceleration")
MAP = {
    "time": "t",
    "speed": "v",
    "suspension_travel": {"channel": "travel", "unit": "mm"},
    "sprung_acceleration": {"channel": "acc_body", "invert": True},
    "unsprung_acceleration": "acc_wheel",
}


@cache
def _signals() -> tuple[np.ndarray, np.ndarray]:
    """1 km at 72 km/h, 500 Hz (0.04 m per sample); responses of the product's own model.

    The CLI test checks plumbing (files, units, flags, messages), not accuracy: that is
    tests/core/test_estimation.py's round trip with an independent simulator.
    """
    v = SPEED_KMH / 3.6
    rng = np.random.default_rng(np.random.SeedSequence(4))
    road = generate_profile(1e-4, 1.0, 1000.0, rng, spatial_step_m=v / FS).heights
    y = simulate(DEFAULT_VEHICLE.quarter_car("0%"), road, v / FS, v, outputs=ROLES)
    t = np.arange(road.size) / FS
    return t, y


def _write_csv(path: Path, *, sep: str = ",", dec: str = ".") -> None:
    t, y = _signals()
    lines = [
        sep.join(["t", "v", "travel", "acc_body", "acc_wheel"]),
        sep.join(["s", "km/h", "", "g", "m/s^2"]),
    ]
    for k in range(t.size):
        vals = (t[k], SPEED_KMH, 1000 * y[k, 0], -(y[k, 1] / 9.80665 + 1.0), y[k, 2])
        lines.append(sep.join(f"{x:.7g}".replace(".", dec) for x in vals))
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture()
def files(tmp_path: Path) -> Path:
    _write_csv(tmp_path / "rec.csv")
    (tmp_path / "map.json").write_text(json.dumps(MAP))
    return tmp_path


def _one_line_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def test_estimate_csv_to_crg_prints_the_statistics(files: Path, capsys) -> None:
    out = files / "profile.crg"
    code = main(
        [
            "estimate",
            str(files / "rec.csv"),
            "--channels",
            str(files / "map.json"),
            "--out",
            str(out),
        ]
    )
    text, err = capsys.readouterr()
    assert code == 0, err
    for word in ("S0", "m^3", "theta", "mean speed 72.0 km/h", "IRI", "class"):
        assert word in text
    distance, heights = read_opencrg(out)
    assert distance[-1] > 900.0 and np.all(np.isfinite(heights))


def test_estimate_semicolon_decimal_comma_smoother_to_csv(tmp_path: Path, capsys) -> None:
    _write_csv(tmp_path / "rec.csv", sep=";", dec=",")
    (tmp_path / "map.json").write_text(json.dumps(MAP))
    out = tmp_path / "profile.csv"
    code = main(
        [
            "estimate",
            str(tmp_path / "rec.csv"),
            "--format",
            "csv",
            "--delimiter",
            ";",
            "--decimal",
            ",",
            "--channels",
            str(tmp_path / "map.json"),
            "--smoother",
            "--out",
            str(out),
        ]
    )
    _, err = capsys.readouterr()
    assert code == 0, err
    distance, _ = read_profile_csv(out)
    assert distance[1] - distance[0] == pytest.approx(0.05)


def test_estimate_mdf4(tmp_path: Path, capsys) -> None:
    from asammdf import MDF, Signal

    t, y = _signals()
    mdf = MDF(version="4.10")
    mdf.append(
        [
            Signal(1000 * y[:, 0], t, name="travel", unit="mm"),
            Signal(y[:, 1] / 9.80665 + 1.0, t, name="acc_body", unit="g"),
            Signal(y[:, 2], t, name="acc_wheel", unit="m/s2"),
        ]
    )
    slow = t[::10]
    mdf.append([Signal(np.full(slow.size, SPEED_KMH), slow, name="v", unit="km/h")])
    buf = io.BytesIO()
    mdf.save(buf)
    (tmp_path / "rec.mf4").write_bytes(buf.getvalue())
    (tmp_path / "map.json").write_text(
        json.dumps(
            {
                "speed": "v",
                "suspension_travel": "travel",
                "sprung_acceleration": "acc_body",
                "unsprung_acceleration": "acc_wheel",
            }
        )
    )
    code = main(
        [
            "estimate",
            str(tmp_path / "rec.mf4"),
            "--format",
            "mdf",
            "--channels",
            str(tmp_path / "map.json"),
            "--out",
            str(tmp_path / "p.crg"),
        ]
    )
    text, err = capsys.readouterr()
    assert code == 0, err
    assert "mean speed 72.0 km/h" in text


def _bad_files(tmp: Path) -> dict[str, tuple[Path, list[str], str]]:
    _write_csv(tmp / "good.csv")
    good = (tmp / "good.csv").read_text().splitlines()
    cases: dict[str, tuple[Path, list[str], str]] = {}

    def put(name: str, lines: list[str], expected: str, extra: list[str] | None = None) -> None:
        path = tmp / f"{name}.csv"
        path.write_text("\n".join(lines) + "\n")
        cases[name] = (path, extra or [], expected)

    nan = good.copy()
    nan[50] = nan[50].replace(",72,", ",nan,")
    put("nan", nan, "is NaN")
    dup = good.copy()
    dup[60] = dup[59]
    put("duplicate-time", dup, "duplicate time")
    back = good.copy()
    back[60], back[61] = back[61], back[60]
    put("non-monotonic", back, "not increasing")
    unit = good.copy()
    unit[1] = unit[1].replace("km/h", "mph")
    put("unknown-unit", unit, "unknown unit 'mph'")
    put("too-short", good[:10], "too short")
    put("short-drive", good[:2000], "too short")
    put(
        "missing-channel",
        [good[0].replace("acc_wheel", "acc_w"), *good[1:]],
        "missing channel 'acc_wheel'",
    )
    (tmp / "empty.csv").write_bytes(b"")
    cases["empty"] = (tmp / "empty.csv", [], "empty file")
    (tmp / "binary.csv").write_bytes(bytes(range(256)) * 16)
    cases["binary-as-csv"] = (tmp / "binary.csv", [], "binary content")
    return cases


BAD = [
    "nan",
    "duplicate-time",
    "non-monotonic",
    "unknown-unit",
    "too-short",
    "short-drive",
    "missing-channel",
    "empty",
    "binary-as-csv",
]


@pytest.mark.parametrize("case", BAD)
def test_bad_file_is_one_specific_line(case: str, files: Path, capsys) -> None:
    path, extra, expected = _bad_files(files)[case]
    line = _one_line_error(
        [
            "estimate",
            str(path),
            "--channels",
            str(files / "map.json"),
            *extra,
            "--out",
            str(files / "p.crg"),
        ],
        capsys,
    )
    assert expected in line, line
    assert not (files / "p.crg").exists()


def test_truncated_mdf4_is_one_line(tmp_path: Path, capsys) -> None:
    from asammdf import MDF, Signal

    t = np.arange(0.0, 1.0, 0.002)
    mdf = MDF(version="4.10")
    mdf.append([Signal(np.sin(t), t, name="acc_body", unit="g")])
    buf = io.BytesIO()
    mdf.save(buf)
    data = buf.getvalue()
    (tmp_path / "cut.mf4").write_bytes(data[: len(data) // 2])
    line = _one_line_error(
        [
            "estimate",
            str(tmp_path / "cut.mf4"),
            "--format",
            "mdf",
            "--out",
            str(tmp_path / "p.crg"),
        ],
        capsys,
    )
    assert "truncated or corrupt MDF4" in line


def test_wrong_output_suffix_and_missing_file(files: Path, capsys) -> None:
    line = _one_line_error(["estimate", str(files / "rec.csv"), "--out", "p.txt"], capsys)
    assert ".csv or .crg" in line
    line = _one_line_error(["estimate", str(files / "nope.csv"), "--out", "p.crg"], capsys)
    assert "no such file" in line


def test_unobservable_channel_set_is_one_line(files: Path, capsys) -> None:
    (files / "bad.json").write_text(json.dumps({"time": "t", "speed": "v"}))
    line = _one_line_error(
        [
            "estimate",
            str(files / "rec.csv"),
            "--channels",
            str(files / "bad.json"),
            "--out",
            str(files / "p.crg"),
        ],
        capsys,
    )
    assert "no response channel" in line


def test_estimate_calibrate_prints_the_calibration(files: Path, capsys) -> None:
    """``--calibrate`` identifies ks/ms and cs/ms (the product's own car here) and says the rest.

    The recording comes from the nominal 0 % car, so the identified ratios must be its own
    (22000/380 1/s², 1500/380 1/s) within the fit's accuracy; the mass ratios stay nominal.
    """
    out = files / "profile.csv"
    argv = ["estimate", str(files / "rec.csv"), "--channels", str(files / "map.json")]
    code = main([*argv, "--calibrate", "--out", str(out)])
    text, err = capsys.readouterr()
    assert code == 0, err
    values = {}
    for line in text.splitlines():
        if line.startswith("calibrated "):
            name, value = line.split()[1:3]
            values[name] = float(value)
    assert values["ks_over_ms"] == pytest.approx(22000.0 / 380.0, rel=0.02), text
    assert values["cs_over_ms"] == pytest.approx(1500.0 / 380.0, rel=0.02), text
    assert "nominal mt_over_ms" in text and "rests on the road" in text
    assert "damping ratio 0.259 (nominal)" in text
    assert "innovation autocorrelation" in text and "calibrated:" in text
    # without the flag nothing is calibrated
    code = main([*argv, "--out", str(out)])
    text, _ = capsys.readouterr()
    assert code == 0 and "calibrated" not in text


def test_estimate_calibrate_without_body_acceleration_is_one_line(tmp_path: Path, capsys) -> None:
    _write_csv(tmp_path / "rec.csv")
    cmap = {k: v for k, v in MAP.items() if k != "sprung_acceleration"}
    (tmp_path / "map.json").write_text(json.dumps(cmap))
    line = _one_line_error(
        [
            "estimate",
            str(tmp_path / "rec.csv"),
            "--channels",
            str(tmp_path / "map.json"),
            "--calibrate",
            "--out",
            str(tmp_path / "p.csv"),
        ],
        capsys,
    )
    assert "calibration needs suspension_travel and sprung_acceleration" in line
