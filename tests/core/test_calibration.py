"""Vehicle calibration from the recording (issue 16) against an independent "truth" car.

The truth car is NOT the filter's discretisation: a continuous quarter car WITH tyre damping
(100 N·s/m), suspension stiffness +10 %, damping −10 %, a 420 kg body, simulated with
scipy.signal.lsim at 500 Hz on a road from roadload's own generator, 2 % sensor noise of each
channel's RMS, the paper's three sensors. The metric is the issue's: S0 = log-mean over the Welch
bins in 0.05–1 m⁻¹ of ``P(n)·(n/n0)²``, of the estimated profile against the true profile's.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
import scipy.signal

from roadload import (
    DEFAULT_VEHICLE,
    CalibrationError,
    ChannelMap,
    Measurement,
    Vehicle,
    calibrate_vehicle,
    estimate_road,
    generate_profile,
    welch_psd,
)
from roadload._calibration import body_mode, innovation_whiteness
from roadload._measurement import Channel
from roadload._road import ISO_CLASS_GEOMETRIC_MEAN
from tests.core.truth_car import continuous_quarter_car

FS_HZ = 500.0
FINE_DX = 0.01
NOISE = 0.02
N0 = 0.1
BAND = (0.05, 1.0)
SPEEDS_KMH = (25.0, 50.0, 90.0)
THREE = ("suspension_travel", "sprung_acceleration", "unsprung_acceleration")
ORDER = ("suspension_travel", "sprung_displacement", "sprung_acceleration", "unsprung_acceleration")
TRUTH = {"ms": 420.0, "mt": 40.0, "ks": 22000.0 * 1.10, "cs": 1500.0 * 0.90, "kt": 2e5, "ct": 100.0}
TRUE_K = TRUTH["ks"] / TRUTH["ms"]
TRUE_C = TRUTH["cs"] / TRUTH["ms"]
TRUE_ZETA = TRUTH["cs"] / (2.0 * math.sqrt(TRUTH["ks"] * TRUTH["ms"]))  # 0.212
CMAP = ChannelMap.parse({"speed": "speed", **{r: r for r in THREE}})


def _truth_system() -> scipy.signal.StateSpace:
    """The truth car, continuous; inputs [u, u̇], outputs in ORDER."""
    return continuous_quarter_car(*(TRUTH[k] for k in ("ms", "mt", "ks", "cs", "kt", "ct")))


@cache
def _road(seed: int, length_m: float, s0: float) -> np.ndarray:
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    profile = generate_profile(
        s0, 1.0, length_m, rng, spatial_step_m=FINE_DX, band_per_m=(0.01, 10.0), precision="double"
    )
    return np.asarray(profile.heights, dtype=np.float64)


@cache
def _recording(
    speed_kmh: float,
    length_m: float = 5000.0,
    seed: int = 1601,
    s0: float = 1e-4,
    absolute_noise: tuple[float, ...] | None = None,
) -> tuple[Measurement, np.ndarray]:
    """Noisy truth-car responses at 500 Hz and the true road on a 0.05 m grid."""
    h = _road(seed, length_m, s0)
    x = np.arange(h.size) * FINE_DX
    v = speed_kmh / 3.6
    t = np.arange(0.0, x[-1] / v, 1.0 / FS_HZ)
    u = np.interp(v * t, x, h)
    u_dot = np.interp(v * t, x, np.gradient(h, FINE_DX)) * v
    _, y, _ = scipy.signal.lsim(
        _truth_system(), np.column_stack([u, u_dot]), t, X0=[0.0, 0.0, u[0], u[0]]
    )
    rng = np.random.default_rng(np.random.SeedSequence([seed, int(speed_kmh)]))
    if absolute_noise is None:
        sigma = NOISE * np.sqrt(np.mean((y - y.mean(axis=0)) ** 2, axis=0))
    else:
        sigma = np.asarray(absolute_noise)
    y = y + sigma * rng.standard_normal(y.shape)
    y[:, 2] += 9.80665  # the body accelerometer reads gravity
    speed = v + NOISE * v * rng.standard_normal(t.size)
    channels = {
        name: Channel(name, y[:, j], "m/s²" if "acc" in name else "m", "", None)
        for j, name in enumerate(ORDER)
    }
    channels["speed"] = Channel("speed", speed, "m/s", "m/s", "velocity")
    return Measurement(t, channels, None, "csv", True), h[:: round(0.05 / FINE_DX)]


def _s0_metric(h: np.ndarray) -> float:
    f, g = welch_psd(h, 0.05, segment_length_m=500.0)
    band = (f >= BAND[0]) & (f <= BAND[1])
    return float(np.exp(np.mean(np.log(g[band] * (f[band] / N0) ** 2))))


def _s0_ratio(vehicle: Vehicle, speed_kmh: float, payload: str, **kw: object) -> float:
    meas, truth = _recording(speed_kmh)
    est = estimate_road(meas, CMAP, vehicle, payload=payload, **kw)  # type: ignore[arg-type]
    n = min(est.heights.size, truth.size)
    return _s0_metric(est.heights[:n]) / _s0_metric(truth[:n])


def _responses(meas: Measurement) -> dict[str, np.ndarray]:
    return dict(CMAP.signals(meas).responses)


def test_body_ratios_and_damping_ratio_identified() -> None:
    """ks/ms and cs/ms within 3 standard errors (and 0.5 %) of the truth; ζ within 5 % (0.212)."""
    meas, _ = _recording(50.0)
    cal = calibrate_vehicle(_responses(meas), 1.0 / FS_HZ, DEFAULT_VEHICLE.quarter_car("0%"))
    k, c = cal.parameter("ks_over_ms"), cal.parameter("cs_over_ms")
    assert k.standard_error is not None and c.standard_error is not None
    print(f"\nks/ms {k.value:.3f} ± {k.standard_error:.3f} (truth {TRUE_K:.3f})")
    print(f"cs/ms {c.value:.4f} ± {c.standard_error:.4f} (truth {TRUE_C:.4f})")
    assert abs(k.value - TRUE_K) <= 3.0 * k.standard_error and abs(k.value / TRUE_K - 1) < 0.005
    assert abs(c.value - TRUE_C) <= 3.0 * c.standard_error and abs(c.value / TRUE_C - 1) < 0.005
    zeta = body_mode(cal.calibrated)["body_damping_ratio"]
    zeta_nominal = body_mode(cal.nominal)["body_damping_ratio"]
    print(f"damping ratio {zeta:.4f} (truth {TRUE_ZETA:.4f}, nominal {zeta_nominal:.4f})")
    assert zeta == pytest.approx(TRUE_ZETA, rel=0.05)
    assert zeta_nominal == pytest.approx(0.259, abs=0.001)  # the nominal 0 % car is not
    assert cal.r_squared > 0.99 and cal.instrument == "unsprung_acceleration"


def test_mass_ratios_left_nominal_and_the_result_says_why() -> None:
    meas, _ = _recording(50.0)
    car = DEFAULT_VEHICLE.quarter_car("0%")
    cal = calibrate_vehicle(_responses(meas), 1.0 / FS_HZ, car)
    for name in ("mt_over_ms", "kt_over_ms"):
        p = cal.parameter(name)
        assert not p.identified and p.standard_error is None and p.value == p.nominal
        assert "road prior" in p.source
    assert cal.calibrated.unsprung_mass_kg == car.unsprung_mass_kg
    assert cal.calibrated.sprung_mass_kg == car.sprung_mass_kg
    scan = cal.mass["bands"]
    # the scan's own numbers show the spread that makes the mass unusable
    masses = [row["sprung_mass_kg"] for row in scan]
    assert len(masses) == 3 and (max(masses) - min(masses)) > 0.05 * car.sprung_mass_kg
    out = cal.to_dict()
    assert out["vehicle_nominal"]["suspension_stiffness_n_per_m"] == 22000.0
    assert out["vehicle_calibrated"]["suspension_stiffness_n_per_m"] == pytest.approx(
        TRUE_K * 380.0, rel=0.005
    )
    assert set(out["body_calibrated"]) == {
        "body_frequency_hz",
        "body_damping_ratio",
        "coupled_body_hz",
        "coupled_body_damping_ratio",
    }


@pytest.mark.slow
def test_s0_with_calibration_right_and_wrong_payload() -> None:
    """The acceptance figures: truth car 420 kg, three sensors, --calibrate, smoother.

    Right payload (50 %, 420 kg): S0 within ±10 % at 25, 50 and 90 km/h. Wrong payload (0 %,
    380 kg): the mass ratios are not identifiable from these channels (docs/estimation.md), so
    the calibrated filter keeps the wrong mt/ms and kt/ms and the ±10 % line is not met at
    50 km/h; those figures are printed, not asserted, and not tuned.
    """
    car = DEFAULT_VEHICLE
    right = [_s0_ratio(car, v, "50%", calibrate=True, smoother=True) for v in SPEEDS_KMH]
    wrong = [_s0_ratio(car, v, "0%", calibrate=True, smoother=True) for v in SPEEDS_KMH]
    nominal = [_s0_ratio(car, v, "0%", smoother=True) for v in SPEEDS_KMH]
    print("\nS0 ratio at 25/50/90 km/h (smoother):")
    print("  right payload, calibrated:", " ".join(f"{r:.3f}" for r in right))
    print("  wrong payload, calibrated:", " ".join(f"{r:.3f}" for r in wrong))
    print("  wrong payload, nominal:   ", " ".join(f"{r:.3f}" for r in nominal))
    assert all(abs(r - 1.0) <= 0.10 for r in right), right


@pytest.mark.slow
def test_truth_car_as_nominal_calibration_moves_s0_by_at_most_2_points() -> None:
    truth = Vehicle(
        {p: TRUTH["ms"] for p in ("0%", "50%", "100%")},
        TRUTH["mt"],
        TRUTH["ks"],
        TRUTH["cs"],
        TRUTH["kt"],
    )
    for v in SPEEDS_KMH:
        plain = _s0_ratio(truth, v, "0%", smoother=True)
        calibrated = _s0_ratio(truth, v, "0%", smoother=True, calibrate=True)
        print(f"\n{v:.0f} km/h: truth car {plain:.3f}, calibrated {calibrated:.3f}")
        assert abs(calibrated - plain) <= 0.02


def test_calibration_whitens_the_innovations() -> None:
    """The filter's own check: the calibrated car's innovations are whiter than the nominal's."""
    meas, _ = _recording(50.0)
    est = estimate_road(meas, CMAP, DEFAULT_VEHICLE, calibrate=True)
    white = est.innovation_whiteness
    for role in THREE:
        nominal = white["nominal"]["channels"][role]["rho_rms"]
        calibrated = white["calibrated"]["channels"][role]["rho_rms"]
        print(f"\n{role}: RMS autocorrelation {nominal:.3f} -> {calibrated:.3f}")
        assert calibrated < nominal
    out = est.to_dict()
    assert out["calibrated"] is True and out["calibration"]["parameters"][0]["identified"]
    assert out["theta"] is not None and out["theta_uncorrected"] is not None
    assert out["theta_uncorrected"] != out["theta"]


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
def test_noisy_class_a_is_calibrated_within_its_errors_or_refused(seed: int) -> None:
    """Class A, 30 km/h, 400 m, absolute noise (travel 0.2 mm, accelerations 0.05 m/s² RMS)."""
    meas, _ = _recording(
        30.0,
        length_m=400.0,
        seed=seed,
        s0=ISO_CLASS_GEOMETRIC_MEAN["A"],
        absolute_noise=(2e-4, 5e-4, 0.05, 0.05),
    )
    try:
        cal = calibrate_vehicle(_responses(meas), 1.0 / FS_HZ, DEFAULT_VEHICLE.quarter_car("0%"))
    except CalibrationError as exc:
        assert "refused" in str(exc) or "too short" in str(exc)
        return
    k, c = cal.parameter("ks_over_ms"), cal.parameter("cs_over_ms")
    assert k.standard_error is not None and c.standard_error is not None
    print(
        f"\nseed {seed}: ks/ms {(k.value - TRUE_K) / k.standard_error:+.2f} SE, "
        f"cs/ms {(c.value - TRUE_C) / c.standard_error:+.2f} SE"
    )
    assert abs(k.value - TRUE_K) <= 3.0 * k.standard_error
    assert abs(c.value - TRUE_C) <= 3.0 * c.standard_error


def test_calibration_refuses_what_the_data_cannot_support() -> None:
    meas, _ = _recording(50.0)
    resp = _responses(meas)
    car = DEFAULT_VEHICLE.quarter_car("0%")
    dt = 1.0 / FS_HZ
    short = {k: v[: int(15 * FS_HZ)] for k, v in resp.items()}
    with pytest.raises(CalibrationError, match="too short to calibrate"):
        calibrate_vehicle(short, dt, car)
    flipped = {**resp, "sprung_acceleration": -resp["sprung_acceleration"]}
    with pytest.raises(CalibrationError, match="must be positive"):
        calibrate_vehicle(flipped, dt, car)
    rng = np.random.default_rng(7)
    noise = {**resp, "suspension_travel": rng.standard_normal(resp["suspension_travel"].size)}
    with pytest.raises(CalibrationError, match="refused"):
        calibrate_vehicle(noise, dt, car)
    with pytest.raises(CalibrationError, match="needs suspension_travel"):
        calibrate_vehicle({"sprung_acceleration": resp["sprung_acceleration"]}, dt, car)
    with pytest.raises(CalibrationError) as info:
        estimate_road(
            Measurement(
                meas.time_s[: int(15 * FS_HZ)],
                {
                    k: Channel(
                        k, ch.values[: int(15 * FS_HZ)], ch.unit, ch.original_unit, ch.dimension
                    )
                    for k, ch in meas.channels.items()
                },
                None,
                "csv",
                True,
            ),
            CMAP,
            DEFAULT_VEHICLE,
            calibrate=True,
        )
    assert "\n" not in str(info.value)


def test_innovation_whiteness_of_white_and_correlated_noise() -> None:
    rng = np.random.default_rng(3)
    n = 20000
    white = rng.standard_normal(n)
    ar = scipy.signal.lfilter([1.0], [1.0, -0.8], rng.standard_normal(n))
    e = np.column_stack([white, ar, np.zeros(n)])
    out = innovation_whiteness(e, np.array([1.0, 1.0, 1.0]), ["a", "b", "pseudo_x"])
    a, b = out["channels"]["a"], out["channels"]["b"]
    assert "pseudo_x" not in out["channels"]
    assert a["rho_rms"] < 3.0 / math.sqrt(n) and a["nis"] == pytest.approx(1.0, abs=0.05)
    assert a["ljung_box"] < 45.0  # χ²(20) 99.9 % quantile
    assert b["rho1"] == pytest.approx(0.8, abs=0.02) and b["ljung_box"] > 1e4


def test_filter_depends_on_the_car_only_through_its_ratios() -> None:
    """Why the payload matters only via mt/ms and kt/ms: the same four ratios, any ms, one road."""
    from roadload import QuarterCar, RoadKalmanFilter

    meas, _ = _recording(50.0, length_m=400.0)
    resp = {k: v[: int(20 * FS_HZ)] for k, v in _responses(meas).items()}
    roads = []
    for scale in (1.0, 420.0 / 380.0):
        car = QuarterCar(380.0 * scale, 40.0 * scale, 22000.0 * scale, 1500.0 * scale, 2e5 * scale)
        roads.append(RoadKalmanFilter(car, 1.0 / FS_HZ, THREE).run(resp, 50.0 / 3.6).road)
    # equal up to the Riccati solver's rounding (measured 1.6e-9 of the RMS)
    assert np.max(np.abs(roads[0] - roads[1])) <= 1e-7 * np.std(roads[0])
