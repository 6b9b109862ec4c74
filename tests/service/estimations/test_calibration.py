"""Estimations that calibrate the vehicle from the recording (issue 16 item 1, the API part).

``calibrate: true`` is stored, shown and passed to `roadload.estimate_road`; the result the API
serves carries the core's calibration (both cars, the identified ratios with their errors, the
body mode both ways, the innovations' whiteness both ways, θ both ways). A recording that
cannot support a calibration fails the estimation at once, with the core's reason.
"""

from __future__ import annotations

import json
import math
from typing import Any

from roadload import DEFAULT_VEHICLE, ChannelMap, estimate_road
from roadload_service.estimations.models import Estimation
from roadload_service.jobs.models import Job
from roadload_service.measurements import parsing
from roadload_service.measurements.models import Measurement
from tests.service.api.conftest import Actor, StrictClient

from .conftest import ESTIMATIONS, upload
from .synthetic import CHANNEL_MAP, recording

CALIBRATION_KEYS = {
    "vehicle_nominal",
    "vehicle_calibrated",
    "parameters",
    "body_nominal",
    "body_calibrated",
    "fit",
    "mass",
}


def _start(client: StrictClient, actor: Actor, content: bytes, **extra: Any) -> dict[str, Any]:
    m = upload(client, actor, content, metadata={"channel_map": CHANNEL_MAP})
    assert m.status_code == 201, m.text
    response = client.post(
        ESTIMATIONS, json={"measurement_id": m.json()["id"], **extra}, headers=actor.headers
    )
    assert response.status_code == 202, response.text
    body: dict[str, Any] = response.json()
    return body


def test_calibrate_is_stored_run_and_reported(
    client: StrictClient, engineer: Actor, settings: Any, run: Any, app: Any
) -> None:
    # 90 s at 40 km/h: long enough for the body-equation fit (the core needs about 21 s here).
    rec = recording(11, speed_kmh=40.0, length_m=1000.0)
    est = _start(client, engineer, rec.content, calibrate=True)
    assert est["calibrate"] is True and est["calibration"] is None
    run(est["id"])
    got = client.get(f"{ESTIMATIONS}/{est['id']}", headers=engineer.headers).json()
    assert got["status"] == "succeeded", got
    assert got["calibrate"] is True
    calibration = got["calibration"]
    assert set(calibration) == CALIBRATION_KEYS
    assert got["result"]["calibrated"] is True and got["result"]["calibration"] == calibration
    params = {p["name"]: p for p in calibration["parameters"]}
    nominal = DEFAULT_VEHICLE.quarter_car("0%")
    ms = nominal.sprung_mass_kg
    # The recording was simulated with the default car at 0 %: the identified ratios are its
    # own, within a few standard errors (and those are small).
    for name, truth in [
        ("ks_over_ms", nominal.suspension_stiffness_n_per_m / ms),
        ("cs_over_ms", nominal.suspension_damping_ns_per_m / ms),
    ]:
        p = params[name]
        assert p["identified"] is True and p["standard_error"] is not None, p
        assert abs(p["value"] - truth) <= max(4 * p["standard_error"], 0.02 * truth), p
        assert p["standard_error"] < 0.05 * p["value"]
    # The wheel side stays nominal, and says why.
    for name in ("mt_over_ms", "kt_over_ms"):
        p = params[name]
        assert p["identified"] is False and p["standard_error"] is None
        assert p["value"] == p["nominal"] and p["source"], p
    for side in ("body_nominal", "body_calibrated"):
        assert {"body_frequency_hz", "body_damping_ratio"} <= set(calibration[side])
    assert calibration["vehicle_nominal"]["sprung_mass_kg"] == ms
    assert set(got["innovation_whiteness"]) == {"nominal", "calibrated"}
    assert got["theta_uncorrected"] is None or math.isfinite(got["theta_uncorrected"])
    # The stored result is the core's own for the same file and options.
    with app.state.sessionmaker() as session:
        row = session.get(Estimation, est["id"])
        assert row is not None and row.calibrate is True and row.result is not None
        stored = row.result
        measurement = session.get(Measurement, got["measurement_id"])
        assert measurement is not None
        path = settings.data_dir / measurement.stored_path
    direct = estimate_road(
        parsing.read_file(path, "csv", {}),
        ChannelMap.parse(CHANNEL_MAP),
        DEFAULT_VEHICLE,
        payload="0%",
        calibrate=True,
    ).to_dict()
    assert json.dumps(stored["calibration"], sort_keys=True) == json.dumps(
        direct["calibration"], sort_keys=True
    )
    assert stored["s0_m3"] == direct["s0_m3"]


def test_calibrate_on_a_recording_too_short_for_it_fails_with_the_reason(
    client: StrictClient, engineer: Actor, run: Any, app: Any
) -> None:
    # 400 m at 50 km/h (29 s): enough for S0 and θ, too short for the calibration's spectra.
    rec = recording(13, speed_kmh=50.0, length_m=400.0)
    plain = _start(client, engineer, rec.content)
    assert plain["calibrate"] is False
    run(plain["id"])
    got = client.get(f"{ESTIMATIONS}/{plain['id']}", headers=engineer.headers).json()
    assert got["status"] == "succeeded" and got["calibration"] is None, got
    assert got["result"]["calibrated"] is False
    assert set(got["innovation_whiteness"]) == {"nominal"}
    est = _start(client, engineer, rec.content, calibrate=True)
    run(est["id"])
    got = client.get(f"{ESTIMATIONS}/{est['id']}", headers=engineer.headers).json()
    assert got["status"] == "failed", got
    assert got["error"].startswith("too short to calibrate"), got["error"]
    assert got["attempts"] == 1 and got["s0_m3"] is None and got["result"] is None
    # Failed for good: running the task again (a redelivery) changes nothing.
    run(est["id"])
    with app.state.sessionmaker() as session:
        row = session.get(Estimation, est["id"])
        assert row is not None and row.job_id is not None and row.profile_path is None
        job = session.get(Job, row.job_id)
        assert job is not None and job.status == "failed" and job.attempts == 1
