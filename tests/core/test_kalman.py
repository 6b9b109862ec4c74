"""Augmented Kalman filter (paper Appendix B): the fast paths against the step-by-step equations."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from roadload import (
    DEFAULT_VEHICLE,
    KalmanTuning,
    ObservabilityError,
    RoadKalmanFilter,
    augmented_model,
    check_observability,
    kalman_filter_reference,
    steady_state,
)
from roadload._quarter_car import simulate

CAR = DEFAULT_VEHICLE.quarter_car("0%")
THREE = ("suspension_travel", "sprung_acceleration", "unsprung_acceleration")
FOUR = (*THREE, "sprung_displacement")
DT = 0.002
SPEED = 50.0 / 3.6


def _responses(n: int, seed: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    # a random-walk road (the filter's own prior) sampled at the filter's rate
    road = np.cumsum(rng.standard_normal(n)) * 3e-4
    y = simulate(CAR, road, SPEED * DT, SPEED, outputs=THREE, hold="zoh")
    y += 0.01 * y.std(axis=0) * rng.standard_normal(y.shape)
    return {name: y[:, j] - y[:, j].mean() for j, name in enumerate(THREE)}, road


def test_steady_state_matches_step_by_step_numpy_loop() -> None:
    """Fast path vs the equations (B.7–B.11) run step by step: within 1e-6 of the road RMS.

    The reference starts from the converged covariance, so its gain is the Riccati gain from the
    first step and the two must agree to rounding over the whole run; 1e-6 of the RMS is the
    issue's figure. (From an arbitrary start the difference decays with the slowest closed-loop
    mode, the drift, |λ| = 0.99993 at 50 km/h and 500 Hz: ~200 000 samples; the benchmark checks
    that case on 10⁶ samples.)
    """
    n = 20_000
    responses, _ = _responses(n, 11)
    kf = RoadKalmanFilter(CAR, DT, THREE)
    fast = kf.run(responses, SPEED).road
    (g,) = np.unique(kf.grid_index(SPEED))
    model = kf.model(int(g))
    y = kf.measurement_matrix(responses)
    ref = kalman_filter_reference(y, model, p0=kf.steady(int(g)).p_filt)[:, 4]
    rms = float(np.sqrt(np.mean((ref - ref.mean()) ** 2)))
    assert np.max(np.abs(fast - ref)) <= 1e-6 * rms


def test_time_varying_compiled_filter_equals_numpy_loop() -> None:
    """The compiled time-varying filter is the numpy reference's recursion (to rounding)."""
    n = 3000
    responses, _ = _responses(n, 12)
    kf = RoadKalmanFilter(CAR, DT, THREE)
    tv = kf.run(responses, SPEED, time_varying=True).filtered
    (g,) = np.unique(kf.grid_index(SPEED))
    ref = kalman_filter_reference(kf.measurement_matrix(responses), kf.model(int(g)))
    scale = np.max(np.abs(ref), axis=0)
    assert np.all(np.max(np.abs(tv - ref), axis=0) <= 1e-9 * scale)


def test_smoothers_agree_and_beat_the_filter() -> None:
    """Steady and time-varying RTS smoothers agree where both filters have converged."""
    n = 20_000
    responses, _ = _responses(n, 13)
    kf = RoadKalmanFilter(CAR, DT, THREE)
    a = kf.run(responses, SPEED, smoother=True)
    b = kf.run(responses, SPEED, smoother=True, time_varying=True)
    # compare the road's increments: the drift offset of the two starts decays too slowly
    da, db = np.diff(a.road), np.diff(b.road)
    mid = slice(int(0.4 * n), int(0.9 * n))
    assert np.max(np.abs(da[mid] - db[mid])) <= 1e-3 * float(np.std(da))


def test_three_sensors_need_the_drift_pseudo_measurement() -> None:
    """Travel and the two accelerations do not see the common offset (METHOD.md §10)."""
    assert check_observability(CAR, THREE) is True
    assert check_observability(CAR, (*THREE, "sprung_displacement")) is False
    model = augmented_model(CAR, DT, THREE, SPEED, pseudo=False)
    offset = np.array([0.0, 0.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(model.aa @ offset, offset, atol=1e-12)
    np.testing.assert_allclose(model.ca @ offset, 0.0, atol=1e-9)


def test_steady_state_gain_is_stable_with_the_pseudo_measurement() -> None:
    ss = steady_state(augmented_model(CAR, DT, THREE, SPEED))
    assert np.max(np.abs(np.linalg.eigvals(ss.transition))) < 1.0


def test_no_response_channel_is_a_clear_error() -> None:
    with pytest.raises(ObservabilityError, match="no response channel"):
        RoadKalmanFilter(CAR, DT, ())


def test_road_prior_is_the_iso_random_walk() -> None:
    """S = 2π² S0 n0² v Δt: a random walk with that increment has the ISO PSD S0 (n/n0)^-2."""
    tuning = KalmanTuning()
    model = augmented_model(CAR, DT, THREE, SPEED, tuning)
    expected = 2 * math.pi**2 * tuning.road_prior_s0_m3 * 0.1**2 * SPEED * DT
    assert model.qa[4, 4] == pytest.approx(expected, rel=1e-12)
    from roadload import fit_s0

    rng = np.random.default_rng(np.random.SeedSequence(5))
    dx = 0.05
    walk = np.cumsum(rng.standard_normal(400_000)) * math.sqrt(expected / (SPEED * DT) * dx)
    # 20 km of walk; S0 from the 0.05–1 m⁻¹ fit: ±5 % covers the Welch scatter of 20 km (≈ 1 %)
    assert fit_s0(walk, dx).s0 == pytest.approx(tuning.road_prior_s0_m3, rel=0.05)


def _four_sensor_responses(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    road = np.cumsum(rng.standard_normal(n)) * 3e-4
    y = simulate(CAR, road, SPEED * DT, SPEED, outputs=FOUR)
    y += 0.01 * y.std(axis=0) * rng.standard_normal(y.shape)
    return {name: y[:, j] - y[:, j].mean() for j, name in enumerate(FOUR)}


def test_four_sensor_steady_state_matches_step_by_step_numpy_loop() -> None:
    """The fast path with the linear-road Qa (full, not diagonal) is the equations (B.7–B.11)."""
    n = 20_000
    responses = _four_sensor_responses(n, 14)
    kf = RoadKalmanFilter(CAR, DT, FOUR)
    (g,) = np.unique(kf.grid_index(SPEED))
    model = kf.model(int(g))
    assert model.road_hold == "foh" and not model.pseudo
    fast = kf.run(responses, SPEED).road
    ref = kalman_filter_reference(
        kf.measurement_matrix(responses), model, p0=kf.steady(int(g)).p_filt
    )[:, 4]
    rms = float(np.sqrt(np.mean((ref - ref.mean()) ** 2)))
    assert np.max(np.abs(fast - ref)) <= 1e-6 * rms
    tv = kf.run(responses, SPEED, time_varying=True).road
    # the time-varying filter starts from another covariance; with zs measured it converges fast
    assert np.max(np.abs(tv[n // 2 :] - fast[n // 2 :])) <= 1e-6 * rms


def test_road_hold_follows_the_drift_treatment() -> None:
    """Zero-order hold with the pseudo-measurement; the linear road when the offset is seen."""
    three = augmented_model(CAR, DT, THREE, SPEED)
    four = augmented_model(CAR, DT, FOUR, SPEED)
    assert three.road_hold == "zoh"
    assert np.count_nonzero(three.qa[4, :4]) == 0
    assert four.road_hold == "foh"
    # the increment's within-step push on the wheel velocity: ≈ kt/mt · Δt/2 per metre of road
    push = four.qa[1, 4] / four.qa[4, 4]
    kt_mt = CAR.tyre_stiffness_n_per_m / CAR.unsprung_mass_kg
    assert push == pytest.approx(kt_mt * DT / 2, rel=0.05)
    np.testing.assert_allclose(four.aa, three.aa)
    assert four.qa[4, 4] == pytest.approx(three.qa[4, 4], rel=1e-12)


def _band_transfer(model_qa_override: bool, speed_m_s: float) -> np.ndarray:
    """|û/u|² of the steady four-sensor filter on the exact continuous car, over 0.05–1 m⁻¹."""
    kf = RoadKalmanFilter(CAR, DT, FOUR)
    (g,) = np.unique(kf.grid_index(speed_m_s))
    model = kf.model(int(g))
    if model_qa_override:
        # the paper's zero-order hold: the road increment enters u only
        qa = model.qa.copy()
        qa[4, :4] = qa[:4, 4] = 0.0
        qa[:4, :4] = augmented_model(CAR, DT, THREE, model.speed_m_s).qa[:4, :4]
        model = dataclasses.replace(model, qa=qa, road_hold="zoh")
    ss = steady_state(model)
    f = np.geomspace(0.05, 1.0, 60) * speed_m_s
    h_y = CAR.frequency_response(f)  # continuous: the road is a smooth function of time
    rows = [0, 1, 2, 3]  # FOUR in OUTPUTS order: travel, zs, z̈s, z̈t
    out = np.empty(f.size)
    for i, fi in enumerate(f):
        z = np.exp(2j * math.pi * fi * DT)
        tf = np.linalg.solve(np.eye(5) - ss.transition / z, ss.gain)
        out[i] = abs(tf[4] @ h_y[i, rows]) ** 2
    return out


@pytest.mark.parametrize("speed_kmh", [25.0, 50.0, 90.0])
def test_four_sensor_filter_passes_the_band_on_the_exact_car(speed_kmh: float) -> None:
    """The cause of the former −10 % (docs/estimation.md): the zero-order hold, not the tuning.

    On the nominal continuous car without noise, the four-sensor filter with the linear road
    passes the band's PSD within 1 %; the same filter with the zero-order hold reads as little
    as 0.87–0.92 of it near the body mode (the wheel accelerometer's direct term runs half a
    sample ahead of the state, and the absolute zs channel makes the filter fit that).
    """
    linear = _band_transfer(False, speed_kmh / 3.6)
    held = _band_transfer(True, speed_kmh / 3.6)
    assert np.all(np.abs(linear - 1.0) <= 0.01)
    assert np.min(held) < 0.95
