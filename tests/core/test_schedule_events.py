"""Proving-ground events (roadload._schedule_events): specs, roads, damage per lap."""

from __future__ import annotations

import numpy as np
import pytest

from roadload import (
    DEFAULT_VEHICLE,
    ISO_CLASS_GEOMETRIC_MEAN,
    CampaignSettings,
    discretize,
    iso8608_class,
    pseudo_damage,
    simulate_discrete,
    write_profile_csv,
)
from roadload._schedule_events import (
    EventError,
    EventSpec,
    event_road,
    lap_damage,
    parse_event,
)

SETTINGS = CampaignSettings()


def test_parse_event_reads_every_part():
    spec = parse_event("belgian=C:2:7@40,payload=100%,lap_km=3.5")
    assert spec == EventSpec("belgian", "C:2:7", 40.0, "100%", 3.5)
    assert spec.iso_class == "C"
    spec = parse_event("track=roads/belgian.crg@25")
    assert spec == EventSpec("track", "roads/belgian.crg", 25.0, "50%", None)
    assert spec.iso_class is None


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("C@40", "must read NAME=ROAD@SPEED_KMH"),
        ("a b=C@40", "must read NAME"),
        ("x=C", "ROAD@SPEED_KMH"),
        ("x=C@fast", "not a number"),
        ("x=C@-5", "positive"),
        ("x=C@40,payload=75%", "payload must be one of"),
        ("x=C@40,lap_km=0", "positive"),
        ("x=C@40,laps=3", "unknown option 'laps'"),
        ("x=C@40,payload", "key=value"),
    ],
)
def test_parse_event_refuses_with_the_reason(text, words):
    with pytest.raises(EventError, match=words):
        parse_event(text)


def test_an_iso_road_is_its_class_and_reproducible():
    spec = parse_event("c=C:2:5@50")
    road = event_road(spec, SETTINGS)
    assert road.heights.size == 40_000 and road.length_km == pytest.approx(2.0)
    again = event_road(spec, SETTINGS)
    np.testing.assert_array_equal(road.heights, again.heights)
    other = event_road(parse_event("c=C:2:6@50"), SETTINGS)
    assert not np.array_equal(road.heights, other.heights)
    assert "class C" in road.source and "seed 5" in road.source
    # Its identified roughness is the class's: the generated S0 is the geometric mean.
    from roadload import identify_profile

    stats = identify_profile(road.heights, road.spatial_step_m)
    assert iso8608_class(stats.s0) == "C"
    assert stats.s0 == pytest.approx(ISO_CLASS_GEOMETRIC_MEAN["C"], rel=0.2)


def test_defaults_of_an_iso_spec():
    road = event_road(parse_event("c=B@50"), SETTINGS)
    assert road.length_km == pytest.approx(1.0)
    assert "seed 1" in road.source


def test_a_profile_file_is_read(tmp_path):
    heights = np.random.default_rng(0).normal(0, 1e-3, 2000)
    path = tmp_path / "track.csv"
    write_profile_csv(path, heights, 0.05)
    road = event_road(parse_event(f"t={path}@30"), SETTINGS)
    np.testing.assert_allclose(road.heights, heights, rtol=1e-12, atol=0)
    assert road.spatial_step_m == pytest.approx(0.05, rel=1e-9)
    # A relative path resolves against the directory given.
    road = event_road(parse_event("t=track.csv@30"), SETTINGS, tmp_path)
    assert road.heights.size == 2000


def test_bad_roads_are_refused(tmp_path):
    with pytest.raises(EventError, match="no such file"):
        event_road(parse_event(f"t={tmp_path / 'none.csv'}@30"), SETTINGS)
    with pytest.raises(EventError, match=r"neither a \.csv/\.crg"):
        event_road(parse_event("t=road.txt@30"), SETTINGS)
    bumpy = tmp_path / "uneven.csv"
    bumpy.write_text("distance_m,height_m\n0,0\n0.05,0.001\n0.2,0\n0.25,0.001\n")
    with pytest.raises(EventError, match="not uniform"):
        event_road(parse_event(f"t={bumpy}@30"), SETTINGS)


@pytest.mark.parametrize("payload", ["0%", "100%"])
def test_lap_damage_is_the_pseudo_damage_of_the_simulated_response(payload):
    # The acceptance check, through the public API: simulate the event's quarter car on its
    # road (FOH at dt = Δx / v, as campaigns do) and count each criterion separately.
    spec = parse_event(f"c=C:0.5:3@45,payload={payload}")
    road = event_road(spec, SETTINGS)
    criteria = ("sprung_acceleration", "unsprung_acceleration", "tyre_force")
    got = lap_damage(road, spec, DEFAULT_VEHICLE, criteria, 6.0)
    model = discretize(DEFAULT_VEHICLE.quarter_car(payload), 0.05 / (45 / 3.6), hold="foh")
    response = simulate_discrete(model, road.heights, outputs=criteria)
    for k, criterion in enumerate(criteria):
        # The fused kernel is the separate path bit for bit (tests/core/test_fused.py).
        assert got[k] == pseudo_damage(response[:, k], 6.0), criterion
