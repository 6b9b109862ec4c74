"""Intake that guesses well over HTTP (issue 15 §5): a European spreadsheet export uploaded
with no options is split right, its suffixed names give the units, a channel map is proposed,
another recording's map is reused, and the raw channels are plotted before any mapping.
"""

from __future__ import annotations

import math
from typing import Any

from tests.service.api.conftest import Actor, StrictClient, assert_problem
from tests.service.estimations.conftest import (
    MEASUREMENTS,
    admin,
    app,
    client,
    engine,
    engineer,
    migrated_settings,
    other_engineer,
    settings,
    upload,
    viewer,
)

__all__ = [  # the API tests' fixtures, found by pytest as module globals
    "admin",
    "app",
    "client",
    "engine",
    "engineer",
    "migrated_settings",
    "other_engineer",
    "settings",
    "viewer",
]

HEADER = "time_s;speed_kmh;travel_mm;acc_body [m/s^2];acc_wheel_g"


def _european(n: int = 200) -> bytes:
    """A ';'-separated file with decimal commas and units only in the names."""
    lines = [HEADER]
    for k in range(n):
        t = k / 100
        row = [t, 50.0 + math.sin(t), 35.0 + 2 * math.sin(7 * t), 0.5 * math.sin(3 * t), 0.02]
        lines.append(";".join(f"{v:.5f}".replace(".", ",") for v in row))
    return ("\n".join(lines) + "\n").encode()


def _uploaded(client: StrictClient, actor: Actor, **metadata: Any) -> dict[str, Any]:
    response = upload(client, actor, _european(), metadata=metadata)
    assert response.status_code == 201, response.text
    body: dict[str, Any] = response.json()
    return body


def test_a_european_export_is_detected_and_mapped_without_typing(
    client: StrictClient, engineer: Actor
) -> None:
    body = _uploaded(client, engineer)
    detected = body["detected"]
    guessed = ["delimiter", "decimal"]
    assert detected["csv"] == {"delimiter": ";", "decimal": ",", "guessed": guessed}
    # the row stores what was used, so the estimation reads the file the same way
    assert body["read_options"]["delimiter"] == ";" and body["read_options"]["decimal"] == ","
    units = {c["name"]: c["original_unit"] for c in detected["channels"]}
    assert units == {
        "speed_kmh": "km/h",
        "travel_mm": "mm",
        "acc_body [m/s^2]": "m/s^2",
        "acc_wheel_g": "g",
    }
    assert detected["time_channel"] == "time_s"
    proposal = body["proposed_channel_map"]
    assert proposal == {
        "speed": "speed_kmh",
        "suspension_travel": "travel_mm",
        "sprung_acceleration": "acc_body [m/s^2]",
        "unsprung_acceleration": "acc_wheel_g",
    }
    # the proposal is a map the service accepts as it is
    url = f"{MEASUREMENTS}/{body['id']}"
    stored = client.patch(url, json={"channel_map": proposal}, headers=engineer.headers)
    assert stored.status_code == 200, stored.text
    assert stored.json()["channel_map"] == proposal


def test_a_given_option_is_kept_and_only_the_other_is_guessed(
    client: StrictClient, engineer: Actor
) -> None:
    body = _uploaded(client, engineer, delimiter=";")
    assert body["detected"]["csv"] == {"delimiter": ";", "decimal": ",", "guessed": ["decimal"]}
    # a wrong explicit choice is not second-guessed: the reader says what did not fit
    wrong = upload(client, engineer, _european(), metadata={"decimal": "."})
    assert_problem(wrong, 422, "unknown unit '0,00000'")  # a comma number read as words


def test_the_map_of_another_recording_is_reused_and_checked(
    client: StrictClient, engineer: Actor
) -> None:
    first = _uploaded(client, engineer)
    second = _uploaded(client, engineer)
    url = f"{MEASUREMENTS}/{second['id']}"
    empty = client.patch(url, json={"channel_map_from": first["id"]}, headers=engineer.headers)
    assert_problem(empty, 422, f"recording #{first['id']} (drive.csv) has no channel map")
    cmap = {"speed": "speed_kmh", "suspension_travel": {"channel": "travel_mm", "invert": True}}
    set_first = client.patch(
        f"{MEASUREMENTS}/{first['id']}", json={"channel_map": cmap}, headers=engineer.headers
    )
    assert set_first.status_code == 200, set_first.text
    reused = client.patch(url, json={"channel_map_from": first["id"]}, headers=engineer.headers)
    assert reused.status_code == 200, reused.text
    assert reused.json()["channel_map"] == cmap
    # a map naming channels this file lacks is refused, saying whose map it was
    other = b"time_s,speed_kmh,acc_x_g\n" + b"".join(
        f"{k / 100},50,0.1\n".encode() for k in range(40)
    )
    made = upload(client, engineer, other, name="other.csv")
    assert made.status_code == 201, made.text
    misfit = client.patch(
        f"{MEASUREMENTS}/{made.json()['id']}",
        json={"channel_map_from": first["id"]},
        headers=engineer.headers,
    )
    assert_problem(misfit, 422, f"the map of recording #{first['id']} does not fit this file")
    assert_problem(
        client.patch(url, json={"channel_map_from": 999_999}, headers=engineer.headers), 422
    )
    both = client.patch(
        url, json={"channel_map_from": first["id"], "channel_map": cmap}, headers=engineer.headers
    )
    assert_problem(both, 422, "not both")


def test_the_raw_channels_are_plotted_in_file_units(
    client: StrictClient, engineer: Actor, viewer: Actor
) -> None:
    body = _uploaded(client, engineer)
    response = client.get(f"{MEASUREMENTS}/{body['id']}/plots/raw", headers=viewer.headers)
    assert response.status_code == 200, response.text
    figure = response.json()
    names = [t["name"] for t in figure["data"]]
    assert names == ["speed_kmh", "travel_mm", "acc_body [m/s^2]", "acc_wheel_g"]
    speed = figure["data"][0]
    # file units, not SI: the speed reads about 50 (km/h), not 13.9 (m/s)
    assert 48.0 < min(speed["y"]) and max(speed["y"]) < 52.0
    assert figure["layout"]["yaxis"]["title"]["text"] == "speed_kmh (km/h)"
    assert [t["yaxis"] for t in figure["data"]] == ["y", "y2", "y3", "y4"]
    # 200 samples are below the envelope's 2 x 1000 points: every sample is kept
    assert len(speed["x"]) == 200
    assert_problem(client.get(f"{MEASUREMENTS}/999999/plots/raw", headers=viewer.headers), 404)
