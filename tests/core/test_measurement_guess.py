"""Intake guesses (issue 15 §5): units from channel names, the CSV dialect, a proposed map."""

from __future__ import annotations

import numpy as np
import pytest

from roadload import (
    ChannelMap,
    guess_csv_dialect,
    propose_channel_map,
    read_measurement,
    unit_from_name,
)


@pytest.mark.parametrize(
    ("name", "unit"),
    [
        ("travel_m", "m"),
        ("travel_mm", "mm"),
        ("speed_kmh", "km/h"),
        ("speed_KPH", "km/h"),
        ("speed_mps", "m/s"),
        ("acc_body_mps2", "m/s^2"),
        ("acc_wheel_g", "g"),
        ("time_s", "s"),
        ("acc body [m/s^2]", "m/s^2"),
        ("acc body [m/s²]", "m/s²"),
        ("speed [km/h]", "km/h"),
        ("travel (mm)", "mm"),
        ("Weg [MM]", "mm"),
        ("height(m)", "m"),
    ],
)
def test_a_unit_is_read_from_a_suffix_or_brackets(name: str, unit: str) -> None:
    assert unit_from_name(name) == unit


@pytest.mark.parametrize(
    "name",
    # "_ms" is milliseconds or metres per second; a bare unit is a name, not a suffix; an
    # unknown bracketed unit and a word ending are no units
    ["time_ms", "speed_ms", "g", "m", "travel", "temp [°C]", "speedkmh", "acc_body_xyz"],
)
def test_names_without_a_known_unit_give_none(name: str) -> None:
    assert unit_from_name(name) is None


def test_a_european_export_is_detected_and_read_in_si() -> None:
    rows = "".join(
        f"{k / 100:.2f};{50 + k % 3:.1f};{35 + k % 5:.2f};{0.1 * (k % 4):.3f}\n".replace(".", ",")
        for k in range(40)
    )
    data = ("time_s;speed_kmh;travel_mm;acc_body [g]\n" + rows).encode()
    dialect = guess_csv_dialect(data)
    assert (dialect.delimiter, dialect.decimal, dialect.columns) == (";", ",", 4)
    m = read_measurement(data, delimiter=dialect.delimiter, decimal=dialect.decimal)
    assert m.time_channel == "time_s" and m.sample_rate_hz == pytest.approx(100.0)
    assert m.original_units == {"speed_kmh": "km/h", "travel_mm": "mm", "acc_body [g]": "g"}
    # values are scaled by the named unit: 50 km/h, 35 mm, 0.1 g at sample 0 / 1
    assert m.channels["speed_kmh"].values[0] == pytest.approx(50.0 / 3.6, rel=1e-12)
    assert m.channels["travel_mm"].values[0] == pytest.approx(0.035, rel=1e-12)
    assert m.channels["acc_body [g]"].values[1] == pytest.approx(0.1 * 9.80665)  # standard gravity


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("t,x\n0.0,1.5\n0.1,2.5\n", (",", ".")),
        ("t;x\n0.0;1.5\n0.1;2.5\n", (";", ".")),
        ("t;x\n0,0;1,5\n0,1;2,5\n", (";", ",")),
        ("t\tx\ns\tmm\n0,0\t1,5\n0,1\t2,5\n", ("\t", ",")),
        ("t|x\n0.0|1\n0.1|2\n", ("|", ".")),
        # integers fit both marks: the point wins the tie
        ("t;x\n0;1\n1;2\n", (";", ".")),
        # a cut last line of a longer head is ignored
        ("t;x\n0,0;1,5\n0,1;2,5\n0,2;3", (";", ",")),
    ],
)
def test_the_dialect_guess(text: str, expected: tuple[str, str]) -> None:
    dialect = guess_csv_dialect(text.encode())
    assert (dialect.delimiter, dialect.decimal) == expected


def test_nothing_consistent_falls_back_to_the_defaults() -> None:
    dialect = guess_csv_dialect(b"only one column\n1\n2\n")
    assert (dialect.delimiter, dialect.decimal, dialect.columns) == (",", ".", 0)


def test_a_units_row_wins_over_the_name() -> None:
    data = b"time_s,travel_mm\ns,m\n" + b"".join(f"{k / 10},{k}\n".encode() for k in range(20))
    m = read_measurement(data)
    assert m.original_units == {"travel_mm": "m"}
    np.testing.assert_array_equal(m.channels["travel_mm"].values, np.arange(20.0))


def _channels(*pairs: tuple[str, str | None]) -> list[dict[str, str | None]]:
    return [{"name": n, "dimension": d} for n, d in pairs]


def test_a_map_is_proposed_from_names_and_dimensions() -> None:
    proposal = propose_channel_map(
        _channels(
            ("speed_kmh", "velocity"),
            ("travel_mm", "length"),
            ("acc_body [m/s^2]", "acceleration"),
            ("acc_wheel_g", "acceleration"),
            ("temp", None),
        )
    )
    assert proposal == {
        "speed": "speed_kmh",
        "suspension_travel": "travel_mm",
        "sprung_acceleration": "acc_body [m/s^2]",
        "unsprung_acceleration": "acc_wheel_g",
    }
    ChannelMap.parse(proposal)  # the JSON form a map is stored in


def test_the_only_velocity_is_the_speed_and_ambiguity_is_left_out() -> None:
    proposal = propose_channel_map(
        _channels(
            ("v_vehicle", "velocity"),
            ("a1", "acceleration"),
            ("acc_body_left", "acceleration"),
            ("acc_body_right", "acceleration"),
        )
    )
    # two body accelerometers: neither is guessed; an unnamed acceleration is not placed
    assert proposal == {"speed": "v_vehicle"}


def test_a_name_word_of_the_wrong_dimension_is_not_taken() -> None:
    # "speed" in the name but no unit: without a dimension the role is not guessed
    assert propose_channel_map(_channels(("speed", None), ("travel_mm", "length"))) == {
        "suspension_travel": "travel_mm"
    }
