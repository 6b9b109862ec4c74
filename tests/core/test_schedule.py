"""Proving-ground schedules (roadload._schedule): targets, events, whole laps, schedule.json."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from roadload import (
    DEFAULT_VEHICLE,
    SITUATIONS,
    CampaignResult,
    CampaignSettings,
    discretize,
    pseudo_damage,
    read_profile_csv,
    reference_region,
    regenerate_road,
    run_campaign,
    simulate_discrete,
    write_profile_csv,
)
from roadload._schedule import (
    SCHEDULE_KIND,
    SCHEDULE_METHOD,
    event_lap,
    plan_schedule,
    slope_key,
)
from roadload._schedule_events import EventError, EventSpec, event_road, lap_damage, parse_event
from roadload._schedule_solver import ScheduleError

A = reference_region("A")
SMALL = CampaignSettings(
    simulations_per_situation=3,
    profile_length_km=1.0,
    virtual_customers=300,
    bootstrap_replicates=50,
    criteria=("sprung_acceleration", "unsprung_acceleration", "tyre_force"),
)
SEED = 5
ISO_EVENTS = [
    parse_event("smooth=A:1:3@100,payload=0%"),
    parse_event("country=C:1:4@60"),
    parse_event("rough=E:0.5:2@30,payload=100%,lap_km=0.8"),
]


@pytest.fixture(scope="module")
def result() -> CampaignResult:
    return run_campaign(A, DEFAULT_VEHICLE, SMALL, SEED)


def _sum_laps(doc, per_lap):
    """Σ repetitions × per-lap damage, in event order, as a reader of schedule.json adds it."""
    return {
        c: sum(ev["repetitions"] * per_lap[ev["name"]][c] for ev in doc["events"])
        for c in doc["criteria"]
    }


@pytest.fixture(scope="module")
def own_roads(result, tmp_path_factory):
    """The target customer's 15 roads as CSV files, and an event for each at its speed/payload."""
    directory = tmp_path_factory.mktemp("own_roads")
    q = result.settings.design_quantile
    idx = result.quantile_customer(q, result.settings.criteria[0])
    sim = int(result.customer_simulation[idx])
    events = []
    for j, situation in enumerate(SITUATIONS):
        _, _, speed, profile = regenerate_road(A, result.settings, result.seed, sim, j)
        write_profile_csv(directory / f"road{j:02d}.csv", profile.heights, profile.spatial_step_m)
        events.append(EventSpec(f"s{j:02d}", f"road{j:02d}.csv", speed, situation.payload))
    return directory, idx, sim, events


def test_the_target_customers_own_roads_recover_its_target(result, own_roads):
    # The acceptance: in customer mode, a schedule whose events are the target
    # customer's own roads at its speeds and payloads recovers the target within 1 % on every
    # criterion and slope. An exact continuous solution exists (laps = mileage / L × usage of
    # each situation, the customer's own sum), so what is left is the whole-lap rounding and
    # the solver's tolerance; the 1 % is the bound.
    directory, idx, sim, events = own_roads
    schedule = plan_schedule(result, events, directory=directory)
    doc = schedule.to_dict()
    assert doc["target_mode"] == "customer" and doc["quantile"] == result.settings.design_quantile
    assert doc["target_customer"]["index"] == idx
    assert doc["target_customer"]["simulated_customer"] == sim
    assert doc["slopes"].keys() == {"3", "6", "9"} and doc["beta"] == 6.0
    for c in result.settings.criteria:
        assert doc["target"][c] == float(result.customers[c][idx])
        assert abs(doc["ratio"][c] - 1.0) <= 0.01, c
        for key, block in doc["slopes"].items():
            assert abs(block["ratio"][c] - 1.0) <= 0.01, (key, c)
            assert block["target"][c] == float(result.customer_damage_at(float(key))[c][idx])
    # achieved = Σ repetitions × per-lap damage, exactly, at every slope
    per_lap = {ev["name"]: ev["damage"] for ev in doc["events"]}
    assert doc["achieved"] == _sum_laps(doc, per_lap)
    for block in doc["slopes"].values():
        assert block["achieved"] == _sum_laps(doc, block["damage"])
        for c in doc["criteria"]:
            assert block["ratio"][c] == block["achieved"][c] / block["target"][c]
    assert doc["test_km"] == sum(ev["repetitions"] * ev["lap_km"] for ev in doc["events"])
    assert doc["equivalence_ratio"] == result.settings.mileage_km / doc["test_km"]
    assert all(isinstance(ev["repetitions"], int) for ev in doc["events"])
    json.dumps(doc, allow_nan=False)


def test_each_events_damage_is_pseudo_damage_of_its_simulated_response(result, own_roads):
    # Through the public API only: read the event's road, simulate the campaign's quarter car
    # at the event's speed and payload, count it. The fused kernel is the separate path bit
    # for bit (roadload._fused), so the comparison is exact; and a CSV step within the
    # uniform-spacing tolerance is the campaign's step, so each event is also exactly the
    # campaign's own profile damage.
    directory, _, sim, events = own_roads
    doc = plan_schedule(result, events, directory=directory).to_dict()
    criteria = result.settings.criteria
    beta = result.settings.basquin_beta
    for j, (spec, ev) in enumerate(zip(events, doc["events"], strict=True)):
        assert ev["spatial_step_m"] == result.settings.spatial_step_m
        assert ev["lap_km"] == pytest.approx(result.settings.profile_length_km, rel=1e-12)
        _, heights = read_profile_csv(directory / spec.road)
        dt = ev["spatial_step_m"] / (ev["speed_kmh"] / 3.6)
        model = discretize(result.vehicle.quarter_car(ev["payload"]), dt, hold="foh")
        y = simulate_discrete(model, heights, outputs=criteria)
        for k, c in enumerate(criteria):
            assert ev["damage"][c] == pseudo_damage(y[:, k], beta), (spec.name, c)
            assert ev["damage"][c] == result.simulations.damage[c][sim, j], (spec.name, c)


def test_iso_events_give_a_deterministic_schedule(result):
    first = plan_schedule(result, ISO_EVENTS)
    again = plan_schedule(result, ISO_EVENTS)
    doc = first.to_dict()
    assert doc == again.to_dict()
    assert doc["kind"] == SCHEDULE_KIND and doc["method"] == SCHEDULE_METHOD
    assert json.loads(json.dumps(doc, allow_nan=False)) == doc
    assert [ev["name"] for ev in doc["events"]] == ["smooth", "country", "rough"]
    assert doc["events"][2]["lap_km"] == 0.8 and doc["events"][1]["lap_km"] == pytest.approx(1.0)
    assert all(ev["repetitions"] >= 0 for ev in doc["events"])
    assert doc["test_km"] > 0 and math.isfinite(doc["equivalence_ratio"])
    # Each event's exact damage is lap_damage's (the damage-only kernel), and its damage at
    # the other slopes that of its one-lap spectrum.
    for e, (spec, lap) in enumerate(zip(ISO_EVENTS, first.events, strict=True)):
        road = event_road(spec, result.settings)
        exact = lap_damage(road, spec, result.vehicle, result.settings.criteria, 6.0)
        assert list(doc["events"][e]["damage"].values()) == list(exact)
        for key, block in doc["slopes"].items():
            if key == "6":
                assert block["damage"][spec.name] == doc["events"][e]["damage"]
                continue
            for k, c in enumerate(result.settings.criteria):
                assert block["damage"][spec.name][c] == lap.spectra[k].damage(float(key))
    # The overlay: cumulative exceedance of target and schedule on the campaign's bins.
    for c in result.settings.criteria:
        sp = doc["spectra"][c]
        edges = result.spectrum_bins[c].edges
        assert sp["edges"] == edges.tolist()
        assert len(sp["target_exceedance"]) == len(sp["schedule_exceedance"]) == edges.size
        assert np.all(np.diff(sp["schedule_exceedance"]) <= 0)
        laps = np.array([ev["repetitions"] for ev in doc["events"]], dtype=float)
        k = result.settings.criteria.index(c)
        expected = sum(
            n * lap.spectra[k].exceedance()[1] for n, lap in zip(laps, first.events, strict=True)
        )
        np.testing.assert_allclose(sp["schedule_exceedance"], expected, rtol=1e-12)


def test_the_campaign_beta_among_the_slopes_is_the_exact_one(result):
    doc = plan_schedule(result, ISO_EVENTS, slopes=(6.0, 4.0, 4.0)).to_dict()
    assert list(doc["slopes"]) == ["6", "4"]
    assert doc["slopes"]["6"]["from"] == "exact rainflow"
    assert doc["slopes"]["6"]["target"] == doc["target"]
    assert doc["slopes"]["4"]["from"] == "spectra"
    assert slope_key(4.5) == "4.5" and slope_key(9.0) == "9"
    assert slope_key(3.0000001) != slope_key(3.0)


def test_envelope_targets_each_criterions_own_quantile(result):
    q = 0.99
    env = plan_schedule(result, ISO_EVENTS, target="envelope", quantile=q).to_dict()
    cust = plan_schedule(result, ISO_EVENTS, target="customer", quantile=q).to_dict()
    assert env["target_mode"] == "envelope" and env["target_customer"] is None
    for c in result.settings.criteria:
        # numpy's linear quantile, the campaign's quantile table's own
        assert env["target"][c] == result.quantiles[c]["0.99"]
        for key, block in env["slopes"].items():
            values = result.customer_damage_at(float(key))[c]
            assert block["target"][c] == float(np.quantile(values, q))
    # The customer at the first criterion's quantile need not be at that quantile of the
    # others: criteria are not perfectly rank-correlated. Here (seed 5) it ranks below 99 % on
    # the wheel's criteria, so the envelope asks more of them; were it above, the envelope
    # would be the lower target there, which is why this is checked with the rank.
    idx = cust["target_customer"]["index"]
    first = result.settings.criteria[0]
    assert cust["target"][first] == float(result.customers[first][idx])
    for c in result.settings.criteria[1:]:
        values = np.asarray(result.customers[c])
        assert np.mean(values <= values[idx]) < q, c
        assert env["target"][c] > cust["target"][c], c


def test_weights_steer_the_match_and_are_reported(result):
    only_first = {"sprung_acceleration": 1.0, "unsprung_acceleration": 0.0, "tyre_force": 0.0}
    weighted = plan_schedule(result, ISO_EVENTS, weights=only_first).to_dict()
    plain = plan_schedule(result, ISO_EVENTS).to_dict()
    assert weighted["weights"] == only_first
    assert plain["weights"] == dict.fromkeys(SMALL.criteria, 1.0)

    def log_error(doc, criterion):
        return sum(math.log(b["ratio"][criterion]) ** 2 for b in doc["slopes"].values())

    # Three ISO roads cannot match this customer's spectrum shape on every criterion (the
    # plain fit misses by tens of %); weighted on one criterion only, the fit serves it better
    # and the others worse.
    first = "sprung_acceleration"
    assert log_error(weighted, first) < 0.5 * log_error(plain, first)
    assert log_error(weighted, "tyre_force") > log_error(plain, "tyre_force")


def test_a_schedule_without_spectra_is_refused(result):
    bare = dataclasses.replace(
        result,
        simulations=dataclasses.replace(result.simulations, spectra={}, spectrum_bins={}),
    )
    assert not bare.has_spectra
    with pytest.raises(ScheduleError, match="re-run the campaign"):
        plan_schedule(bare, ISO_EVENTS)


def test_a_result_read_without_its_directory_is_refused_with_the_reason(result, tmp_path):
    result.save(tmp_path / "result.json")
    doc = json.loads((tmp_path / "result.json").read_text())
    unmapped = CampaignResult.from_dict(doc)
    with pytest.raises(ScheduleError, match="read without base_dir"):
        plan_schedule(unmapped, ISO_EVENTS)
    loaded = plan_schedule(CampaignResult.load(tmp_path / "result.json"), ISO_EVENTS).to_dict()
    direct = plan_schedule(result, ISO_EVENTS).to_dict()
    # A loaded result's usage is its stored percent / 100, which can differ from the drawn
    # fractions in the last bit: the target spectra (usage-weighted sums) agree to rounding,
    # everything else exactly.
    for c in direct["criteria"]:
        np.testing.assert_allclose(
            loaded["spectra"][c].pop("target_exceedance"),
            direct["spectra"][c].pop("target_exceedance"),
            rtol=1e-13,
        )
    assert loaded == direct


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"events": []}, "at least one event"),
        ({"events": [ISO_EVENTS[0], ISO_EVENTS[0]]}, "'smooth' is used twice"),
        ({"quantile": 0.0}, "strictly between 0 and 1"),
        ({"quantile": 1.0}, "strictly between 0 and 1"),
        ({"quantile": float("nan")}, "strictly between 0 and 1"),
        ({"target": "worst"}, "'customer' or 'envelope'"),
        ({"slopes": (3.0, -1.0)}, "positive"),
        ({"weights": {"travel": 1.0}}, "not a criterion of the campaign"),
        ({"weights": dict.fromkeys(SMALL.criteria, 0.0)}, "above 0"),
        ({"weights": {"tyre_force": -1.0}}, ">= 0"),
    ],
)
def test_refusals_say_why(result, kwargs, words):
    args = {"events": ISO_EVENTS} | kwargs
    events = args.pop("events")
    with pytest.raises(ScheduleError, match=words) as info:
        plan_schedule(result, events, **args)
    assert "\n" not in str(info.value)


def test_flat_roads_and_missing_files_are_refused(result, tmp_path):
    write_profile_csv(tmp_path / "flat.csv", np.zeros(2000), 0.05)
    flat = [EventSpec("flat", "flat.csv", 50.0)]
    with pytest.raises(ScheduleError, match="damage is zero on every criterion"):
        plan_schedule(result, flat, directory=tmp_path)
    with pytest.raises(EventError, match="no such file"):
        plan_schedule(result, [EventSpec("gone", "gone.csv", 50.0)], directory=tmp_path)


def test_a_coarser_road_is_driven_at_its_own_step(result, tmp_path):
    # A profile at twice the campaign's step is accepted and simulated at dt = 0.1 m / v.
    road = event_road(ISO_EVENTS[1], result.settings)
    write_profile_csv(tmp_path / "coarse.csv", road.heights[::2], 0.1)
    spec = EventSpec("coarse", "coarse.csv", 60.0)
    doc = plan_schedule(result, [spec, ISO_EVENTS[2]], directory=tmp_path).to_dict()
    ev = doc["events"][0]
    assert ev["spatial_step_m"] == pytest.approx(0.1, rel=1e-12)
    coarse = event_road(spec, result.settings, tmp_path)
    lap = event_lap(
        spec, coarse, result.vehicle, result.settings.criteria, 6.0,
        [result.spectrum_bins[c] for c in result.settings.criteria],
    )  # fmt: skip
    assert list(ev["damage"].values()) == list(lap.damage)


def test_pre_read_roads_are_used_by_name(result):
    road = event_road(ISO_EVENTS[1], result.settings)
    # the same road handed in under another spec's name: that spec's road text is not read
    spec = EventSpec("uploaded", "upload-123.csv", 60.0)
    doc = plan_schedule(result, [spec, ISO_EVENTS[2]], roads={"uploaded": road}).to_dict()
    via_spec = plan_schedule(result, [ISO_EVENTS[1], ISO_EVENTS[2]]).to_dict()
    assert doc["events"][0]["damage"] == via_spec["events"][0]["damage"]
    assert doc["events"][0]["road"] == "upload-123.csv"
    with pytest.raises(ScheduleError, match="'ghost', which names no event"):
        plan_schedule(result, [ISO_EVENTS[2]], roads={"ghost": road})


def test_progress_rises_to_one_and_an_exception_from_it_stops_the_planning(result):
    events = ISO_EVENTS
    seen = []
    plan_schedule(result, events, progress=seen.append)
    # The target, one step per event, the solve.
    assert len(seen) == len(events) + 2
    assert seen == sorted(seen) and seen[0] > 0 and seen[-1] == 1.0

    class Stop(Exception):
        pass

    def stop_after_the_first_event(fraction):
        if fraction > seen[0]:
            raise Stop

    with pytest.raises(Stop):
        plan_schedule(result, events, progress=stop_after_the_first_event)
