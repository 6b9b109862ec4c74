"""Upload parsing (issue 4 item 9): every bad file is a 422 with the reader's message and
nothing stored; a good one answers with what was detected; channel maps are checked."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import Engine, func, select
from sqlalchemy.orm import Session

from roadload_service.measurements.models import Measurement
from roadload_service.settings import Settings
from tests.hardening.figures import record
from tests.service.api.conftest import Actor, StrictClient, assert_problem

from .conftest import MEASUREMENTS, upload

N = 64


def _csv(
    rows: int = N,
    *,
    time: list[float] | None = None,
    speed: str = "50.0",
    units: str = "s,km/h,mm,g",
    sep: str = ",",
    dec: str = ".",
) -> bytes:
    t = time if time is not None else [k / 100 for k in range(rows)]
    lines = [sep.join(["time_s", "speed_kmh", "travel", "acc_body"]), sep.join(units.split(","))]
    for k, tk in enumerate(t):
        values = [f"{tk:.3f}", speed if k == 5 else "50.0", f"{10 + np.sin(k):.4f}", "1.01"]
        lines.append(sep.join(v.replace(".", dec) for v in values))
    return ("\n".join(lines) + "\n").encode()


def _mdf4(truncate: int | None = None) -> bytes:
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    t = np.arange(0.0, 1.0, 0.005)
    mdf.append([Signal(np.sin(t), t, name="acc_body", unit="m/s^2")])
    mdf.append([Signal(36.0 + t[::4], t[::4], name="speed_kmh", unit="km/h")])
    buf = io.BytesIO()
    mdf.save(buf)
    data = buf.getvalue()
    return data if truncate is None else data[:truncate]


def _state(engine: Engine, settings: Settings) -> tuple[int, set[Path]]:
    with Session(engine) as session:
        rows = session.scalar(select(func.count()).select_from(Measurement)) or 0
    directory = settings.data_dir / "measurements"
    return rows, set(directory.iterdir()) if directory.exists() else set()


BAD_FILES = {
    "empty": (b"", "drive.csv", {}, "drive.csv: empty file"),
    "binary posing as CSV": (
        b"\x89PNG\r\n\x1a\n\x00\x00" + bytes(range(256)),
        "drive.csv",
        {},
        "binary content, not a csv",
    ),
    "too short": (_csv(8), "drive.csv", {}, "too short: 8 sample(s), at least 16"),
    "duplicate time": (
        _csv(time=[k / 100 for k in range(20)] + [0.19] + [k / 100 for k in range(20, 40)]),
        "drive.csv",
        {},
        "duplicate time",
    ),
    "non-monotonic time": (
        _csv(time=[k / 100 for k in range(20)] + [0.1] + [k / 100 for k in range(21, 40)]),
        "drive.csv",
        {},
        "time is not increasing",
    ),
    "NaN": (_csv(speed="nan"), "drive.csv", {}, "channel 'speed_kmh': sample 5 is NaN"),
    "Inf": (_csv(speed="inf"), "drive.csv", {}, "channel 'speed_kmh': sample 5 is Inf"),
    "unknown unit": (_csv(units="s,mph,mm,g"), "drive.csv", {}, "unknown unit 'mph'"),
    "truncated MDF4": (_mdf4(truncate=600), "run.mf4", {}, "truncated or corrupt MDF4"),
    "missing channel in the map": (
        _csv(),
        "drive.csv",
        {"channel_map": {"speed": "speed_kmh", "sprung_acceleration": "acc_wheel"}},
        "missing channel 'acc_wheel' for role 'sprung_acceleration'",
    ),
    "ill-typed channel in the map": (
        _csv(),
        "drive.csv",
        {"channel_map": {"speed": "travel", "sprung_acceleration": "acc_body"}},
        "channel 'travel' (unit 'mm') measures length; role 'speed' needs velocity",
    ),
    "unknown role in the map": (
        _csv(),
        "drive.csv",
        {"channel_map": {"speed": "speed_kmh", "wheel": "acc_body"}},
        "unknown role 'wheel'",
    ),
    # NUL (U+0000): SQLite would store it in the channel names, PostgreSQL could not; so a
    # 422 naming the channel or line on both backends.
    "NUL in a CSV channel name": (
        _csv().replace(b"speed_kmh", b"speed\x00_kmh", 1),
        "drive.csv",
        {},
        'drive.csv: header column 2 "speed\\u0000_kmh" (a channel name): text must not '
        "contain NUL (U+0000)",
    ),
    "NUL in a CSV unit": (
        _csv(units="s,km/h\x00,mm,g"),
        "drive.csv",
        {},
        "drive.csv: line 2, character 7: text must not contain NUL (U+0000)",
    ),
    "no time column and no rate": (
        b"a,b\n" + b"".join(f"{k},{k}\n".encode() for k in range(40)),
        "drive.csv",
        {},
        "no time column",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_file_is_422_with_the_reader_message_and_nothing_stored(
    case: str, client: StrictClient, engine: Engine, settings: Settings, engineer: Actor
) -> None:
    content, name, metadata, expected = BAD_FILES[case]
    before = _state(engine, settings)
    record("bad inputs tried", 1, context="measurement files")
    body = assert_problem(upload(client, engineer, content, name=name, metadata=metadata), 422)
    assert expected.lower() in body["detail"].lower(), body
    assert "\n" not in body["detail"] and str(settings.data_dir) not in body["detail"]
    # Nothing half-stored: no row, no file (final or temporary).
    assert _state(engine, settings) == before
    record("bad inputs rejected", 1, context="measurement files")


def test_good_csv_reports_channels_units_rate_duration_and_stores_options(
    client: StrictClient, engineer: Actor
) -> None:
    content = _csv(200, sep=";", dec=",")
    meta = {
        "delimiter": ";",
        "decimal": ",",
        "channel_map": {
            "speed": "speed_kmh",
            "sprung_acceleration": {"channel": "acc_body", "invert": True},
        },
    }
    response = upload(client, engineer, content, metadata=meta)
    assert response.status_code == 201, response.text
    body = response.json()
    detected = body["detected"]
    assert detected["format"] == "csv" and detected["time_channel"] == "time_s"
    assert detected["n_samples"] == 200 and detected["uniform"] is True
    assert detected["sample_rate_hz"] == pytest.approx(100.0)
    assert detected["duration_s"] == pytest.approx(1.99)
    units = {c["name"]: (c["unit"], c["original_unit"]) for c in detected["channels"]}
    assert units == {
        "speed_kmh": ("m/s", "km/h"),
        "travel": ("m", "mm"),
        "acc_body": ("m/s²", "g"),
    }
    assert body["read_options"] == {
        "delimiter": ";",
        "decimal": ",",
        "sample_rate_hz": None,
        "time_channel": None,
    }
    assert body["channel_map"]["sprung_acceleration"] == {"channel": "acc_body", "invert": True}
    # The same file read with the comma and point given is not a recording: the options
    # matter (without them they are guessed: tests/service/measurements/test_guess.py).
    wrong = {"delimiter": ",", "decimal": "."}
    assert_problem(upload(client, engineer, content, metadata=wrong), 422)


def test_mdf4_upload_brings_channels_onto_one_time_base(
    client: StrictClient, engineer: Actor
) -> None:
    response = upload(client, engineer, _mdf4(), name="run.mf4")
    assert response.status_code == 201, response.text
    detected = response.json()["detected"]
    assert detected["format"] == "mdf"
    assert {c["name"] for c in detected["channels"]} == {"acc_body", "speed_kmh"}
    assert detected["sample_rate_hz"] == pytest.approx(200.0)


def test_mdf4_names_end_at_a_nul_so_none_is_stored(client: StrictClient, engineer: Actor) -> None:
    """MDF4 text blocks are NUL-terminated: a name written with a NUL reads back cut there.

    So an MDF4 file cannot carry a NUL into the stored channel names; the parsers' NUL check
    (`parsing.check_text`) stays as the guard for any reader that did pass one through.
    """
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    t = np.arange(0.0, 1.0, 0.005)
    mdf.append([Signal(np.sin(t), t, name="acc\x00body", unit="m/s^2")])
    buf = io.BytesIO()
    mdf.save(buf)
    response = upload(client, engineer, buf.getvalue(), name="run.mf4")
    assert response.status_code == 201, response.text
    names = [c["name"] for c in response.json()["detected"]["channels"]]
    assert "acc" in names and not any("\x00" in n for n in names)


def test_sample_rate_option_gives_the_time_base(client: StrictClient, engineer: Actor) -> None:
    content = b"speed_kmh,acc_body\nkm/h,m/s2\n" + b"50,0.1\n" * 40
    body = upload(client, engineer, content, metadata={"sample_rate_hz": 500}).json()
    assert body["detected"]["time_channel"] is None
    assert body["detected"]["sample_rate_hz"] == pytest.approx(500.0)


def test_patch_checks_the_channel_map_against_the_detected_channels(
    client: StrictClient, engineer: Actor, other_engineer: Actor, admin: Actor
) -> None:
    created = upload(client, engineer, _csv()).json()
    url = f"{MEASUREMENTS}/{created['id']}"
    assert created["channel_map"] is None
    bad = client.patch(
        url,
        json={"channel_map": {"speed": "speed", "suspension_travel": "travel"}},
        headers=engineer.headers,
    )
    assert_problem(bad, 422, "missing channel 'speed' for role 'speed'; file has: speed_kmh")
    typed = client.patch(
        url,
        json={"channel_map": {"speed": "speed_kmh", "sprung_acceleration": "travel"}},
        headers=engineer.headers,
    )
    assert_problem(
        typed, 422, "channel 'travel' (unit 'mm') measures length; role 'sprung_acceleration'"
    )
    assert client.get(url, headers=engineer.headers).json()["channel_map"] is None
    forbidden = client.patch(
        url, json={"channel_map": {"speed": "speed_kmh"}}, headers=other_engineer.headers
    )
    assert_problem(forbidden, 403)
    ok = client.patch(
        url,
        json={
            "channel_map": {"speed": "speed_kmh", "suspension_travel": "travel"},
            "region": "A",
            "road_type": "country",
        },
        headers=engineer.headers,
    )
    assert ok.status_code == 200, ok.text
    assert ok.json()["channel_map"] == {"speed": "speed_kmh", "suspension_travel": "travel"}
    assert ok.json()["road_type"] == "country" and ok.json()["region_id"] is not None
    assert_problem(client.patch(url, json={"region": "nowhere"}, headers=admin.headers), 422)
    assert_problem(client.patch(url, json={"bogus": 1}, headers=admin.headers), 422)
    cleared = client.patch(url, json={"channel_map": None}, headers=admin.headers)
    assert cleared.json()["channel_map"] is None and cleared.json()["road_type"] == "country"
