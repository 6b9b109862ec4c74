"""Readers (CSV, ASAM MDF4), unit normalisation and the channel map."""

from __future__ import annotations

import io

import numpy as np
import pytest

from roadload import ChannelMap, MeasurementError, read_measurement
from roadload._measurement import STANDARD_GRAVITY, to_si

N = 200


def _csv(rows: int = N, *, sep: str = ",", dec: str = ".", units: bool = True) -> bytes:
    t = np.arange(rows) * 0.002
    lines = [sep.join(["time_s", "speed_kmh", "travel", "acc_body", "acc_wheel"])]
    if units:
        lines.append(sep.join(["s", "km/h", "mm", "g", "m/s²"]))
    for k in range(rows):
        vals = [t[k], 50.0, 10.0 + np.sin(k / 7), 1.0 + 0.1 * np.cos(k / 5), np.sin(k / 3)]
        lines.append(sep.join(f"{v:.6f}".replace(".", dec) for v in vals))
    return ("\n".join(lines) + "\n").encode()


def _mdf(truncate: int | None = None) -> bytes:
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    t_fast = np.arange(0.0, 2.0, 0.002)
    t_slow = np.arange(0.0, 2.0, 0.01)
    mdf.append(
        [
            Signal(np.sin(t_fast), t_fast, name="acc_body", unit="m/s^2"),
            Signal(np.full(t_fast.size, 12.0), t_fast, name="travel", unit="mm"),
        ]
    )
    mdf.append([Signal(36.0 + t_slow, t_slow, name="speed_kmh", unit="km/h")])
    buf = io.BytesIO()
    mdf.save(buf)
    data = buf.getvalue()
    return data if truncate is None else data[:truncate]


def test_csv_units_are_normalised_to_si_keeping_the_original() -> None:
    m = read_measurement(_csv())
    assert m.time_channel == "time_s"
    assert m.n_samples == N and m.uniform
    assert m.sample_rate_hz == pytest.approx(500.0)
    assert m.channels["speed_kmh"].values[0] == pytest.approx(50.0 / 3.6)
    assert m.channels["travel"].unit == "m" and m.channels["travel"].original_unit == "mm"
    assert m.channels["acc_body"].values[0] == pytest.approx(1.1 * STANDARD_GRAVITY)
    assert m.summary()["channels"][0]["name"] == "speed_kmh"


def test_csv_semicolon_and_decimal_comma_read_the_same() -> None:
    a = read_measurement(_csv())
    b = read_measurement(_csv(sep=";", dec=","), delimiter=";", decimal=",")
    for name in a.channels:
        np.testing.assert_array_equal(a.channels[name].values, b.channels[name].values)


def test_csv_without_time_column_uses_the_sample_rate() -> None:
    text = b"travel,acc\n" + b"".join(f"{k},{k % 3}\n".encode() for k in range(50))
    m = read_measurement(text, "csv", sample_rate=100.0)
    assert m.time_channel is None
    assert m.duration_s == pytest.approx(0.49)


def test_bytes_and_path_read_the_same(tmp_path) -> None:
    path = tmp_path / "rec.csv"
    path.write_bytes(_csv())
    a, b = read_measurement(path), read_measurement(_csv())
    np.testing.assert_array_equal(a.time_s, b.time_s)


@pytest.mark.parametrize(
    ("unit", "factor"),
    [
        ("m", 1.0),
        ("mm", 1e-3),
        ("m/s", 1.0),
        ("km/h", 1 / 3.6),
        ("m/s^2", 1.0),
        ("m/s²", 1.0),
        ("m/s2", 1.0),
        ("g", 9.80665),
        ("s", 1.0),
        ("ms", 1e-3),
    ],
)
def test_unit_table(unit: str, factor: float) -> None:
    assert to_si(unit)[2] == pytest.approx(factor, rel=1e-15)


def test_mdf4_channels_at_different_rates_share_the_fastest_time_base() -> None:
    m = read_measurement(_mdf())
    assert m.format == "mdf"
    assert m.sample_rate_hz == pytest.approx(500.0)
    speed = m.channels["speed_kmh"]
    np.testing.assert_allclose(speed.values, (36.0 + m.time_s) / 3.6, rtol=1e-12)
    assert m.channels["travel"].values[0] == pytest.approx(0.012)


def _bad_csv_cases() -> dict[str, tuple[bytes, str]]:
    good = _csv().decode().splitlines()
    nan = good.copy()
    nan[10] = nan[10].replace("50.000000", "nan", 1)
    inf = good.copy()
    inf[11] = inf[11].replace("50.000000", "inf", 1)
    dup = good.copy()
    dup[12] = dup[11]
    back = good.copy()
    back[12], back[13] = back[13], back[12]
    unit = good.copy()
    unit[1] = unit[1].replace("km/h", "furlong/fortnight")
    join = lambda lines: ("\n".join(lines) + "\n").encode()  # noqa: E731
    return {
        "nan": (join(nan), "is NaN"),
        "inf": (join(inf), "is Inf"),
        # The times as a reader of the file would write them (not a numpy repr).
        "duplicate time": (join(dup), r"duplicate time \d[\d.e-]* s at samples"),
        "non-monotonic time": (join(back), r"not increasing \(sample \d+ at \d[\d.e-]* s"),
        "unknown unit": (join(unit), "unknown unit"),
        "empty": (b"", "empty file"),
        "header only": (b"time_s,speed\n", "no data rows"),
        "too short": (join(good[:6]), "too short"),
        "binary": (bytes(range(256)) * 8, "binary content"),
        "mdf posing as csv": (_mdf(), "binary content"),
    }


@pytest.mark.parametrize("case", list(_bad_csv_cases()))
def test_bad_csv_is_one_specific_line(case: str) -> None:
    data, expected = _bad_csv_cases()[case]
    with pytest.raises(MeasurementError, match=expected) as info:
        read_measurement(data, "csv")
    assert "\n" not in str(info.value)


def test_truncated_mdf4_is_one_specific_line(capsys) -> None:
    data = _mdf()
    for cut in (len(data) // 2, len(data) - 8, 64):
        with pytest.raises(MeasurementError, match="truncated or corrupt MDF4") as info:
            read_measurement(data[:cut], "mdf")
        assert "\n" not in str(info.value)
    assert "Exception ignored" not in capsys.readouterr().err


def test_csv_posing_as_mdf_is_refused() -> None:
    with pytest.raises(MeasurementError, match="not an MDF4 file"):
        read_measurement(_csv(), "mdf")


def test_channel_map_roles_units_and_inversion() -> None:
    m = read_measurement(_csv())
    cmap = ChannelMap.parse(
        {
            "time": "time_s",
            "speed": "speed_kmh",
            "suspension_travel": {"channel": "travel", "invert": True},
            "sprung_acceleration": "acc_body",
            "unsprung_acceleration": {"channel": "acc_wheel", "unit": "g"},
        }
    )
    sig = cmap.signals(m)
    assert set(sig.responses) == {
        "suspension_travel",
        "sprung_acceleration",
        "unsprung_acceleration",
    }
    raw_travel = -m.channels["travel"].values
    np.testing.assert_allclose(sig.responses["suspension_travel"], raw_travel - raw_travel.mean())
    # gravity (and any bias) leaves with the mean
    assert sig.removed_mean["sprung_acceleration"] == pytest.approx(STANDARD_GRAVITY, rel=0.02)
    assert abs(np.mean(sig.responses["sprung_acceleration"])) < 1e-12
    # the map's unit reinterprets the file's numbers: m/s² read as g
    wheel = m.channels["acc_wheel"].values * STANDARD_GRAVITY
    np.testing.assert_allclose(sig.responses["unsprung_acceleration"], wheel - wheel.mean())
    assert ChannelMap.parse(cmap.to_json()) == cmap


@pytest.mark.parametrize(
    ("obj", "expected"),
    [
        ({"speed": "nope", "suspension_travel": "travel"}, "missing channel 'nope'"),
        ({"speed": "travel", "suspension_travel": "travel"}, "needs velocity"),
        ({"suspension_travel": "travel"}, "'speed' is required"),
        ({"speed": "speed_kmh"}, "no response channel"),
        ({"speed": "speed_kmh", "wheel": "travel"}, "unknown role"),
        ({"speed": {"channel": "speed_kmh", "unit": "mm"}}, "needs a unit of velocity"),
        ({"speed": {"channel": "speed_kmh", "invert": "yes"}}, "true or false"),
    ],
)
def test_channel_map_errors(obj: dict, expected: str) -> None:
    m = read_measurement(_csv())
    with pytest.raises(MeasurementError, match=expected):
        ChannelMap.parse(obj).validate(m)
