"""Road estimation round trip (issue 4 acceptance) with the test's own vehicle simulator.

The responses come from a continuous quarter car simulated here with scipy.signal.lsim, which
has what the product's model lacks (tyre damping 100 N·s/m) and a perturbed suspension
(ks +10 %, cs −10 %); the estimate uses the nominal vehicle and the default tuning.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
import scipy.signal

from roadload import (
    DEFAULT_VEHICLE,
    ChannelMap,
    Measurement,
    MeasurementError,
    RoadKalmanFilter,
    estimate_road,
    fit_s0,
    generate_profile,
    time_to_distance,
    welch_psd,
)
from roadload._identification import estimate_theta
from roadload._measurement import Channel
from tests.core.truth_car import continuous_quarter_car

FS_HZ = 500.0
LENGTH_M = 5000.0
S0_TRUE = 1e-4
FINE_DX = 0.01  # the simulator's road grid: 10 samples per shortest generated wavelength
NOISE = 0.02  # of each channel's RMS
SPEEDS_KMH = (25.0, 50.0, 90.0)
THETAS = (0.8, 1.5)
BAND = (0.05, 1.0)
THREE = ("suspension_travel", "sprung_acceleration", "unsprung_acceleration")
FOUR = (*THREE, "sprung_displacement")
ORDER = ("suspension_travel", "sprung_displacement", "sprung_acceleration", "unsprung_acceleration")


def _truth_system() -> scipy.signal.StateSpace:
    """Perturbed quarter car with tyre damping; inputs [u, u̇], outputs in ORDER."""
    return continuous_quarter_car(380.0, 40.0, 22000.0 * 1.10, 1500.0 * 0.90, 200000.0, 100.0)


@cache
def _road(theta: float) -> np.ndarray:
    seed = {0.8: 801, 1.5: 1501}[theta]
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    profile = generate_profile(
        S0_TRUE,
        theta,
        LENGTH_M,
        rng,
        spatial_step_m=FINE_DX,
        band_per_m=(0.01, 10.0),
        precision="double",
    )
    return np.asarray(profile.heights, dtype=np.float64)


@cache
def _recording(theta: float, speed_kmh: float) -> tuple[Measurement, np.ndarray, np.ndarray]:
    """Noisy responses at 500 Hz, the true road on a 0.05 m grid, the true road per sample."""
    h = _road(theta)
    x_fine = np.arange(h.size) * FINE_DX
    v = speed_kmh / 3.6
    t = np.arange(0.0, x_fine[-1] / v, 1.0 / FS_HZ)
    u = np.interp(v * t, x_fine, h)
    u_dot = np.interp(v * t, x_fine, np.gradient(h, FINE_DX)) * v
    _, y, _ = scipy.signal.lsim(
        _truth_system(), np.column_stack([u, u_dot]), t, X0=[0.0, 0.0, u[0], u[0]]
    )
    rng = np.random.default_rng(np.random.SeedSequence([int(theta * 10), int(speed_kmh)]))
    rms = np.sqrt(np.mean((y - y.mean(axis=0)) ** 2, axis=0))
    y = y + NOISE * rms * rng.standard_normal(y.shape)
    y[:, 2] += 9.80665  # the body accelerometer reads gravity; the estimator removes it
    speed = v + NOISE * v * rng.standard_normal(t.size)
    channels = {
        name: Channel(name, y[:, j], "m/s²" if "acc" in name else "m", "", None)
        for j, name in enumerate(ORDER)
    }
    channels["speed"] = Channel("speed", speed, "m/s", "m/s", "velocity")
    meas = Measurement(t, channels, None, "csv", True)
    truth = h[:: round(0.05 / FINE_DX)]
    return meas, truth, u


def _estimate(theta: float, speed_kmh: float, roles: tuple[str, ...], smoother: bool = False):
    meas, truth, _ = _recording(theta, speed_kmh)
    cmap = ChannelMap.parse({"speed": "speed", **{r: r for r in roles}})
    est = estimate_road(meas, cmap, DEFAULT_VEHICLE, smoother=smoother)
    return est, truth


def _psd_ratio(est_h: np.ndarray, truth: np.ndarray) -> float:
    """Band-averaged PSD ratio estimate/truth over 0.05–1 m⁻¹ (500 m Welch segments)."""
    n = min(est_h.size, truth.size)
    f, g_est = welch_psd(est_h[:n], 0.05, segment_length_m=500.0)
    _, g_true = welch_psd(truth[:n], 0.05, segment_length_m=500.0)
    band = (f >= BAND[0]) & (f <= BAND[1])
    return float(np.mean(g_est[band] / g_true[band]))


CASES = [(theta, v) for theta in THETAS for v in SPEEDS_KMH]


def _round_trip(roles: tuple[str, ...], smoother: bool) -> tuple[float, str]:
    rows = []
    for theta, v in CASES:
        est, truth = _estimate(theta, v, roles, smoother=smoother)
        s0_true = fit_s0(truth, 0.05, band_per_m=BAND).s0
        theta_true = estimate_theta(truth, 0.05).theta
        ratio = _psd_ratio(est.heights, truth)
        rows.append((theta, v, est.s0_m3 / s0_true - 1.0, ratio, est.theta - theta_true))
        assert est.mean_speed_kmh == pytest.approx(v, rel=0.01)
        assert len(est.sections) >= 20
    report = "\n".join(
        f"  theta={t:.1f} v={v:4.0f} km/h: S0 error {e:+.1%}, PSD ratio {r:.3f}, "
        f"theta error {dt:+.2f}"
        for t, v, e, r, dt in rows
    )
    label = f"{len(roles)} sensors, {'smoother' if smoother else 'filter'}"
    print(f"\nround trip, {label}:\n{report}")
    return max(abs(r[2]) for r in rows), report


@pytest.mark.slow  # a statistically resolved check of about ten seconds
def test_round_trip_three_sensors_filter_s0_within_15_percent() -> None:
    """The paper's sensors, default filter: S0 within ±15 % of S0 fitted on the true profile.

    ±15 % is the issue's acceptance line. Comparing with S0 fitted on the true profile cancels the
    Welch sampling error of a 5 km road (≈ 3 %) that both share.
    """
    worst, report = _round_trip(THREE, smoother=False)
    assert worst <= 0.15, report


@pytest.mark.slow  # seconds of one test: the full suite runs it, the quick loop not
def test_round_trip_four_sensors_filter_s0_within_10_percent() -> None:
    """With sprung displacement as a fourth channel, default filter: ±10 % (the acceptance line).

    Measured worst case −5.9 % (θ = 0.8, 50 km/h) with the road linear between samples, which the
    filter uses when the channels see the road's level (docs/estimation.md); −10.1 % before, with
    the zero-order hold.
    """
    worst, report = _round_trip(FOUR, smoother=False)
    assert worst <= 0.10, report


def test_round_trip_four_sensors_smoother_s0_within_10_percent() -> None:
    """Four channels with the RTS smoother: ±10 % (the acceptance line)."""
    worst, report = _round_trip(FOUR, smoother=True)
    assert worst <= 0.10, report


def test_smoother_gain_over_filter_is_measured() -> None:
    """The RTS smoother's error PSD in the band against the filter's (three sensors).

    The error is taken per time sample against the true road under the tyre, so the distance
    mapping's small misalignment (speed noise) does not enter; the band 0.05–1 m⁻¹ maps to
    ``[0.05 v, v]`` Hz. The smoother also uses future samples, so its error is smaller on
    average; the figure itself is the deliverable (printed, and in docs/estimation.md).
    """
    gains = []
    for theta, v in CASES:
        meas, _, u = _recording(theta, v)
        cmap = ChannelMap.parse({"speed": "speed", **{r: r for r in THREE}})
        sig = cmap.signals(meas)
        kf = RoadKalmanFilter(DEFAULT_VEHICLE.quarter_car("0%"), 1.0 / FS_HZ, THREE)
        res = kf.run(sig.responses, v / 3.6, smoother=True)
        lo, hi = BAND[0] * v / 3.6, BAND[1] * v / 3.6
        nper = round(FS_HZ * 500.0 / (v / 3.6))  # 500 m segments
        figures = []
        for est in (res.filtered[:, 4], res.states[:, 4]):
            err = est - u - np.mean(est - u)
            f, g_err = scipy.signal.welch(err, fs=FS_HZ, nperseg=nper)
            _, g_true = scipy.signal.welch(u - u.mean(), fs=FS_HZ, nperseg=nper)
            band = (f >= lo) & (f <= hi)
            figures.append(float(np.mean(g_err[band] / g_true[band])))
        gains.append((theta, v, *figures))
    print("\nsmoother gain (error PSD / true PSD, mean over 0.05–1 m⁻¹, three sensors):")
    for theta, v, ef, es in gains:
        print(
            f"  theta={theta:.1f} v={v:4.0f} km/h: filter {ef:.4f}, smoother {es:.4f}, "
            f"gain {10 * math.log10(ef / es):.1f} dB"
        )
    assert all(ef > es for _, _, ef, es in gains)


def test_time_to_distance_bridges_a_stop() -> None:
    """A stop adds no distance; the samples during it are left out and the grid stays uniform."""
    t = np.arange(0.0, 30.0, 0.01)
    v = np.where((t > 10.0) & (t < 15.0), 0.0, 10.0)
    distance = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.01)))
    road = np.sin(2 * np.pi * 0.05 * distance)
    out = time_to_distance(t, v, road, spatial_step_m=0.05)
    assert out.travelled_m == pytest.approx(250.0, abs=0.2)
    assert out.heights.size == pytest.approx(250.0 / 0.05, abs=3)
    assert out.moving_time_s == pytest.approx(25.0, abs=0.05)
    x = np.arange(out.heights.size) * 0.05
    # linear interpolation of a 20 m wave sampled every 0.1 m: error ≤ (π 0.1 / 20)² / 2 ≈ 1e-4
    assert np.max(np.abs(out.heights - np.sin(2 * np.pi * 0.05 * x))) < 1e-3


def test_too_short_recording_is_one_line_error() -> None:
    meas, _, _ = _recording(0.8, 90.0)
    short = Measurement(
        meas.time_s[:5000],
        {
            k: Channel(k, c.values[:5000], c.unit, c.original_unit, c.dimension)
            for k, c in meas.channels.items()
        },
        None,
        "csv",
        True,
    )
    cmap = ChannelMap.parse({"speed": "speed", **{r: r for r in THREE}})
    with pytest.raises(MeasurementError, match="too short") as info:
        estimate_road(short, cmap, DEFAULT_VEHICLE)
    assert "\n" not in str(info.value)
