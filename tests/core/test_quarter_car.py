"""Quarter car: matrices, discretisation, fast simulation, vehicle parameters (METHOD.md §4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from roadload._quarter_car import (
    DEFAULT_VEHICLE,
    OUTPUTS,
    DiscreteModel,
    QuarterCar,
    Vehicle,
    discretize,
    simulate,
    simulate_discrete,
)

CAR = DEFAULT_VEHICLE.quarter_car("0%")
DX = 0.05  # m, the default spatial step


def _band_limited_road(
    rng: np.random.Generator, n: int, dx: float, s0: float = 100e-6
) -> np.ndarray:
    """ISO 8608 road, Gd(n) = S0 (n/0.1)^-2 on 0.01..10 cycles/m, by FFT shaping of white noise."""
    spectrum = np.fft.rfft(rng.standard_normal(n))
    freq = np.fft.rfftfreq(n, dx)
    gd = np.zeros_like(freq)
    band = (freq >= 0.01) & (freq <= 10.0)
    gd[band] = s0 * (freq[band] / 0.1) ** -2.0
    # unit white noise has the one-sided PSD 2 dx
    return np.asarray(np.fft.irfft(spectrum * np.sqrt(gd / (2.0 * dx)), n), dtype=np.float64)


def _rel_err(actual: np.ndarray, expected: np.ndarray) -> np.ndarray:
    """Max abs error per column relative to the column's max abs value."""
    return np.asarray(np.abs(actual - expected).max(axis=0) / np.abs(expected).max(axis=0))


# --- continuous model -------------------------------------------------------------------------


def test_state_space_is_method_appendix_a() -> None:
    ms, mt, ks, cs, kt = 380.0, 40.0, 22000.0, 1500.0, 200000.0
    a, b, c, d = CAR.state_space()
    expected_a = np.array(
        [
            [-cs / ms, cs / ms, -ks / ms, ks / ms],
            [cs / mt, -cs / mt, ks / mt, -(ks + kt) / mt],
            [1, 0, 0, 0],
            [0, 1, 0, 0],
        ]
    )
    np.testing.assert_array_equal(a, expected_a)
    np.testing.assert_array_equal(b[:, 0], [0, kt / mt, 0, 0])
    np.testing.assert_array_equal(c[:2], [[0, 0, 1, -1], [0, 0, 1, 0]])
    np.testing.assert_array_equal(c[2:], a[:2])  # accelerations are the velocity derivatives
    np.testing.assert_array_equal(d[:, 0], [0, 0, 0, kt / mt])
    assert b.shape == (4, 1) and d.shape == (4, 1)


def test_frequency_response_matches_closed_form() -> None:
    ms, mt, ks, cs, kt = 380.0, 40.0, 22000.0, 1500.0, 200000.0
    f = np.array([0.0, 0.3, 1.16, 5.0, 11.7, 30.0, 200.0])
    h = CAR.frequency_response(f)
    assert h.shape == (f.size, 4) and h.dtype == np.complex128
    # Laplace transform of the two equations of motion, solved by hand (independent of A):
    # P = cs s + ks; Zs = P Zt / (ms s² + P); Zt / U = kt / (mt s² + kt + P ms s² / (ms s² + P))
    s = 2j * np.pi * f
    p = cs * s + ks
    zt = kt / (mt * s**2 + kt + p * ms * s**2 / (ms * s**2 + p))
    zs = p * zt / (ms * s**2 + p)
    expected = np.column_stack([zs - zt, zs, s**2 * zs, s**2 * zt])
    np.testing.assert_allclose(h, expected, rtol=1e-10, atol=1e-12)
    # a constant road only lifts the body
    np.testing.assert_allclose(h[0], [0, 1, 0, 0], atol=1e-12)
    # far above wheel hop the tyre spring alone accelerates the wheel: z̈t/u -> kt/mt
    assert abs(h[-1, 3]) == pytest.approx(5000.0, rel=0.01)
    assert CAR.frequency_response(2.0).shape == (1, 4)


@pytest.mark.parametrize("payload", ["0%", "50%", "100%"])
def test_default_vehicle_modes(payload: str) -> None:
    car = DEFAULT_VEHICLE.quarter_car(payload)
    modes = car.modes()
    # METHOD.md §4: body ≈ 1.1–1.2 Hz, damping ≈ 0.25, wheel hop ≈ 12 Hz. Measured (eigenvalues
    # of A): body 1.16 / 1.10 / 1.05 Hz for 380 / 420 / 460 kg, so the heaviest payload sits just
    # under the range; wheel hop 11.73–11.75 Hz.
    assert 1.04 <= modes.body_hz <= 1.2
    assert 11.5 <= modes.wheel_hop_hz <= 12.2
    # The coupled body mode has ζ = 0.20–0.22; the "≈ 0.25" of METHOD.md is the classical
    # one-degree-of-freedom figure cs / (2 sqrt(ks ms)) = 0.24–0.26. Both are checked.
    assert 0.19 <= modes.body_damping_ratio <= 0.23
    classical = car.suspension_damping_ns_per_m / (
        2 * math.sqrt(car.suspension_stiffness_n_per_m * car.sprung_mass_kg)
    )
    assert classical == pytest.approx(0.25, abs=0.015)
    assert 0.2 <= modes.wheel_hop_damping_ratio <= 0.3
    assert modes.body_damped_hz < modes.body_hz


@pytest.mark.parametrize("damping", [1500.0, 50_000.0])
def test_modes_are_the_roots_of_the_characteristic_polynomial(damping: float) -> None:
    # 50 kN·s/m locks the suspension: both masses bounce together on the tyre (a conjugate
    # pair, 3.4 Hz) and the damper gives two real roots (an overdamped "mode")
    stiff_damper = QuarterCar(sprung_mass_kg=400.0, suspension_damping_ns_per_m=damping)
    modes = stiff_damper.modes()
    if damping > 10_000:
        assert modes.wheel_hop_damping_ratio > 1.0 and modes.wheel_hop_damped_hz == 0.0
        assert modes.body_hz == pytest.approx(math.sqrt(200000 / 440) / (2 * math.pi), rel=0.01)
    # the eigenvalues are the roots of the two quadratics the modes describe
    eig = np.sort_complex(np.linalg.eigvals(stiff_damper.state_space()[0]))
    roots: list[complex] = []
    for f, z in (
        (modes.body_hz, modes.body_damping_ratio),
        (modes.wheel_hop_hz, modes.wheel_hop_damping_ratio),
    ):
        w = 2 * math.pi * f
        roots.extend(np.roots([1.0, 2 * z * w, w * w]))
    np.testing.assert_allclose(np.sort_complex(np.array(roots)), eig, rtol=1e-9)


# --- discretisation -------------------------------------------------------------------------


@pytest.mark.parametrize("dt", [DX / (25 / 3.6), DX / (90 / 3.6), 1e-3])
def test_foh_matrices_equal_cont2discrete(dt: float) -> None:
    a, b, c, d = CAR.state_space()
    ad, bd, cd, dd, _ = scipy.signal.cont2discrete((a, b, c, d), dt, method="foh")
    model = discretize(CAR, dt)
    assert model.hold == "foh" and model.dt == dt
    # the same block exponential on both sides: agreement to rounding
    np.testing.assert_allclose(model.phi, ad, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(model.gamma, bd[:, 0], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(model.c, cd, rtol=1e-12, atol=0)
    np.testing.assert_allclose(model.d, dd[:, 0], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("dt", [DX / (25 / 3.6), 1e-3])
def test_zoh_matrices_are_the_papers_form(dt: float) -> None:
    a, b, c, d = CAR.state_space()
    ad = scipy.linalg.expm(a * dt)
    bd = (ad - np.eye(4)) @ np.linalg.solve(a, b)  # Appendix B: Bd = (Ad − I) A⁻¹ B
    model = discretize(CAR, dt, hold="zoh")
    np.testing.assert_allclose(model.phi, ad, rtol=1e-12, atol=1e-15)
    # A⁻¹ amplifies rounding by cond(A) ~ 1e4, hence 1e-10 rather than 1e-12
    np.testing.assert_allclose(model.gamma, bd[:, 0], rtol=1e-10, atol=1e-14)
    np.testing.assert_array_equal(model.c, c)
    np.testing.assert_array_equal(model.d, d[:, 0])
    np.testing.assert_array_equal(model.state_shift, np.zeros(4))


def test_discrete_model_is_read_only_and_validated() -> None:
    model = discretize(CAR, 0.01)
    with pytest.raises(ValueError):
        model.phi[0, 0] = 1.0
    with pytest.raises(ValueError, match="hold"):
        discretize(CAR, 0.01, hold="tustin")
    for dt in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="dt"):
            discretize(CAR, dt)
    with pytest.raises(ValueError, match="phi"):
        DiscreteModel(np.eye(3), np.zeros(4), np.eye(4), np.zeros(4), 0.01, "zoh")


def test_equilibrium_state_is_rest_in_discrete_coordinates() -> None:
    u0 = 0.042
    foh = discretize(CAR, 0.005)
    x_rest = np.array([0.0, 0.0, u0, u0])  # both masses at the road height, springs unloaded
    # The zero velocities come out of a linear solve with entries of ~1e5 (stiffness / mass):
    # rounding leaves ~1e-15 m/s (seen 1.2e-15 with one BLAS build), i.e. 1e-13 of u0.
    atol = 1e-12 * u0
    np.testing.assert_allclose(
        foh.equilibrium_state(u0), x_rest - foh.state_shift * u0, rtol=1e-10, atol=atol
    )
    zoh = discretize(CAR, 0.005, hold="zoh")
    np.testing.assert_allclose(zoh.equilibrium_state(u0), x_rest, rtol=1e-10, atol=atol)
    np.testing.assert_allclose(foh.dc_gain(), [0, 1, 0, 0], atol=1e-9)


# --- simulation -------------------------------------------------------------------------------


@pytest.mark.parametrize("hold", ["foh", "zoh"])
def test_fast_path_equals_dlsim(hold: str) -> None:
    rng = np.random.default_rng(11)
    u = _band_limited_road(rng, 20_000, DX)
    model = discretize(CAR, DX / (40 / 3.6), hold=hold)
    system = (model.phi, model.gamma[:, None], model.c, model.d[:, None], model.dt)
    # default start = equilibrium on u[0]
    _, ref, _ = scipy.signal.dlsim(system, u, x0=model.equilibrium_state(u[0]))
    out = simulate_discrete(model, u)
    assert out.shape == (u.size, 4)
    # both evaluate the same recursion; only the order of rounding differs (≈1e-12 measured)
    assert np.all(_rel_err(out, ref) < 1e-9)
    # an explicit initial state, a subset of outputs in another order
    x0 = rng.standard_normal(4) * [0.1, 0.1, 0.01, 0.01]
    _, ref, _ = scipy.signal.dlsim(system, u, x0=x0)
    sub = simulate_discrete(model, u, outputs=("unsprung_acceleration", "suspension_travel"), x0=x0)
    assert np.all(_rel_err(sub, ref[:, [3, 0]]) < 1e-9)


def test_dense_fallback_equals_dlsim() -> None:
    # two modes with the same decay rate |z|: no ordering splits them, so the dense kernel runs
    rot = np.array([[math.cos(0.1), -math.sin(0.1)], [math.sin(0.1), math.cos(0.1)]])
    phi = 0.99 * scipy.linalg.block_diag(rot, rot.T @ rot.T)
    rng = np.random.default_rng(5)
    model = DiscreteModel(
        phi=phi,
        gamma=rng.standard_normal(4),
        c=rng.standard_normal((4, 4)),
        d=rng.standard_normal(4),
        dt=0.01,
        hold="zoh",
    )
    assert model._modal is None
    u = rng.standard_normal(5_000)
    system = (model.phi, model.gamma[:, None], model.c, model.d[:, None], model.dt)
    _, ref, _ = scipy.signal.dlsim(system, u, x0=model.equilibrium_state(u[0]))
    assert np.all(_rel_err(simulate_discrete(model, u), ref) < 1e-9)


def _steady_amplitude(y: np.ndarray, f: float, fs: float, window_s: float) -> np.ndarray:
    """Complex amplitude of the last whole periods within ``window_s``, by least squares."""
    periods = max(1, math.floor(window_s * f))
    n = round(periods * fs / f)
    t = np.arange(y.shape[0] - n, y.shape[0]) / fs
    basis = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t)])
    coef, *_ = np.linalg.lstsq(basis, y[-n:], rcond=None)
    # y ≈ a sin + b cos = Im((a + j b) e^{jωt}) for the input sin ωt
    return np.asarray(coef[0] + 1j * coef[1])


@pytest.mark.parametrize("fs", [400.0, 1000.0])
def test_steady_state_sinusoid_matches_continuous_response(fs: float) -> None:
    car = DEFAULT_VEHICLE.quarter_car("50%")
    speed = DX * fs  # m/s: fs = v / Δx
    model = discretize(car, DX / speed)
    freqs = np.unique(np.r_[np.geomspace(0.5, 30.0, 13), car.modes().body_hz, 11.74])
    # Steady state: starting at rest on u[0] = 0, the transient decays like exp(−ζω t); the
    # slowest is the body mode (ζω = 1.5 1/s), so after 16 s it is below e^−20 ≈ 2e-9 of its
    # start. The amplitude is then fitted on the last whole periods (≥ 4 s) by least squares
    # on sin/cos, exact for a pure sinusoid.
    t = np.arange(round(20.0 * fs)) / fs
    measured = np.empty((freqs.size, 4), dtype=complex)
    for i, f in enumerate(freqs):
        y = simulate(car, np.sin(2 * np.pi * f * t), DX, speed)
        measured[i] = _steady_amplitude(y, f, fs, window_s=4.0)
    # 1) the simulation reaches the sampled model's own steady state, H_d(e^{jωΔt})
    h_d = model.frequency_response(freqs)
    assert np.all(np.abs(measured - h_d) <= 1e-8 * np.abs(h_d))  # measured 6.5e-12
    # 2) which is within 2 % of the continuous |H(j2πf)|. The FOH is exact for the linear
    # interpolation of the samples; what remains is that interpolation's own loss on a sampled
    # sine, sinc²(fΔt): 1.84 % at 30 Hz and fs = 400 Hz (the worst case here; measured 1.85 %
    # for the three low-pass outputs, 0.3 % for the wheel acceleration), 0.3 % at 1 kHz.
    h = car.frequency_response(freqs)
    ratio = np.abs(measured) / np.abs(h)
    assert np.all(np.abs(ratio - 1.0) < 0.02), ratio
    # the linear interpolation is symmetric (zero phase): phase error below 1° at 30 Hz too
    phase_err = np.degrees(np.abs(np.angle(measured / h)))
    assert np.all(phase_err < 1.0), phase_err


@pytest.mark.parametrize("hold", ["foh", "zoh"])
def test_constant_road_gives_constant_outputs(hold: str) -> None:
    u0 = 0.0371
    out = simulate(CAR, np.full(5_000, u0), DX, 10.0, hold=hold)
    # equilibrium start in the model's own coordinates: every sample equals the first exactly
    assert np.array_equal(out, np.broadcast_to(out[0], out.shape))
    # and the first is rest on the road: no travel, no acceleration, body at u0 (rounding of
    # the model's DC gain only, ~1e-12 per metre)
    np.testing.assert_allclose(out[0], [0.0, u0, 0.0, 0.0], atol=1e-12)


def test_a_height_offset_changes_only_the_body_displacement() -> None:
    rng = np.random.default_rng(3)
    u = _band_limited_road(rng, 10_000, DX)
    base = simulate(CAR, u, DX, 15.0)
    lifted = simulate(CAR, u + 1000.0, DX, 15.0)
    # The recursion runs on u − u[0], so the state never carries the 1 km. What remains is
    # u + 1000 itself: it rounds each height by up to 5.7e-14 m, which the wheel's direct gain
    # kt/mt = 5000 (m/s²)/m turns into ~1e-9 m/s² (measured 1.4e-9; 4.5e-9 for dlsim started
    # at the lifted equilibrium). Relative to the ~10 m/s² signal that is 1e-10.
    np.testing.assert_allclose(lifted[:, [0, 2, 3]], base[:, [0, 2, 3]], rtol=0, atol=1e-8)
    np.testing.assert_allclose(lifted[:, 1] - 1000.0, base[:, 1], rtol=0, atol=1e-9)


def test_simulate_is_discretize_then_simulate_discrete() -> None:
    rng = np.random.default_rng(4)
    u = _band_limited_road(rng, 4_000, DX)
    speed = 70 / 3.6
    for hold in ("foh", "zoh"):
        direct = simulate(CAR, u, DX, speed, outputs=("sprung_acceleration",), hold=hold)
        model = discretize(CAR, DX / speed, hold=hold)
        via = simulate_discrete(model, u, outputs=["sprung_acceleration"])
        np.testing.assert_array_equal(direct, via)
    assert simulate(CAR, u, DX, speed, outputs="sprung_acceleration").shape == (u.size, 1)


def test_simulation_input_errors() -> None:
    u = np.zeros(100)
    bad = u.copy()
    bad[37] = np.nan
    with pytest.raises(ValueError, match="sample 37"):
        simulate(CAR, bad, DX, 10.0)
    bad[37] = np.inf
    with pytest.raises(ValueError, match="finite"):
        simulate(CAR, bad, DX, 10.0)
    first_bad = u.copy()
    first_bad[0] = np.nan
    with pytest.raises(ValueError, match="sample 0"):
        simulate(CAR, first_bad, DX, 10.0)
    with pytest.raises(ValueError, match="empty"):
        simulate(CAR, [], DX, 10.0)
    with pytest.raises(ValueError, match="1-D"):
        simulate(CAR, np.zeros((3, 3)), DX, 10.0)
    for speed in (0.0, -3.0, math.nan):
        with pytest.raises(ValueError, match="speed_m_s"):
            simulate(CAR, u, DX, speed)
    with pytest.raises(ValueError, match="spatial_step_m"):
        simulate(CAR, u, 0.0, 10.0)
    with pytest.raises(ValueError, match="unknown output 'body_roll'"):
        simulate(CAR, u, DX, 10.0, outputs=("sprung_acceleration", "body_roll"))
    with pytest.raises(ValueError, match="duplicate"):
        simulate(CAR, u, DX, 10.0, outputs=("sprung_acceleration", "sprung_acceleration"))
    with pytest.raises(ValueError, match="no outputs"):
        simulate(CAR, u, DX, 10.0, outputs=())
    with pytest.raises(ValueError, match="hold"):
        simulate(CAR, u, DX, 10.0, hold="linear")
    with pytest.raises(ValueError, match="x0"):
        simulate_discrete(discretize(CAR, 0.01), u, x0=[0.0, 0.0, 0.0])


def test_zoh_overstates_the_unsprung_response() -> None:
    # METHOD.md §4: the ZOH delays the wheel acceleration's direct term kt/mt·u by half a sample
    # against the state. On a band-limited random road at 25 km/h (fs = 139 Hz) the ZOH wheel
    # acceleration RMS is 16 % above the FOH one (seed 2015, 20 km: rainflow pseudo-damage 2.4×,
    # see docs/vehicle.md); the body acceleration moves by < 1 %.
    rng = np.random.default_rng(2015)
    u = _band_limited_road(rng, 100_000, DX)
    speed = 25 / 3.6
    rms = {
        hold: simulate(
            CAR, u, DX, speed, outputs=("sprung_acceleration", "unsprung_acceleration"), hold=hold
        ).std(axis=0)
        for hold in ("foh", "zoh")
    }
    sprung, unsprung = rms["zoh"] / rms["foh"]
    assert unsprung > 1.1
    assert abs(sprung - 1.0) < 0.02


# --- vehicle parameters -----------------------------------------------------------------------


def test_payload_changes_only_the_sprung_mass() -> None:
    cars = {p: DEFAULT_VEHICLE.quarter_car(p) for p in ("0%", "50%", "100%")}
    assert [c.sprung_mass_kg for c in cars.values()] == [380.0, 420.0, 460.0]
    for car in cars.values():
        assert car == QuarterCar(sprung_mass_kg=car.sprung_mass_kg)  # all else: the defaults
    with pytest.raises(ValueError, match="payload '75%'"):
        DEFAULT_VEHICLE.quarter_car("75%")


def test_vehicle_json_round_trip_and_defaults() -> None:
    data = DEFAULT_VEHICLE.to_dict()
    assert data == {
        "sprung_mass_kg": {"0%": 380.0, "50%": 420.0, "100%": 460.0},
        "unsprung_mass_kg": 40.0,
        "suspension_stiffness_n_per_m": 22000.0,
        "suspension_damping_ns_per_m": 1500.0,
        "tyre_stiffness_n_per_m": 200000.0,
    }
    assert Vehicle.from_dict(data) == DEFAULT_VEHICLE
    assert Vehicle.from_dict({}) == DEFAULT_VEHICLE
    partial = Vehicle.from_dict({"sprung_mass_kg": {"100%": 500}, "unsprung_mass_kg": 45})
    assert dict(partial.sprung_mass_kg) == {"0%": 380.0, "50%": 420.0, "100%": 500.0}
    assert partial.unsprung_mass_kg == 45.0
    assert hash(partial) == hash(Vehicle.from_dict(partial.to_dict()))


def test_with_overrides() -> None:
    stiffer = DEFAULT_VEHICLE.with_overrides({"tyre_stiffness_factor": 1.25})
    assert stiffer.tyre_stiffness_n_per_m == 250000.0
    assert stiffer.sprung_mass_kg == DEFAULT_VEHICLE.sprung_mass_kg
    both = DEFAULT_VEHICLE.with_overrides(
        {"tyre_stiffness_n_per_m": 180000, "tyre_stiffness_factor": 2.0}
    )
    assert both.tyre_stiffness_n_per_m == 360000.0  # value first, then the factor
    masses = DEFAULT_VEHICLE.with_overrides({"sprung_mass_kg": {"0%": 350}})
    assert dict(masses.sprung_mass_kg) == {"0%": 350.0, "50%": 420.0, "100%": 460.0}
    assert DEFAULT_VEHICLE.with_overrides({}) == DEFAULT_VEHICLE
    with pytest.raises(ValueError, match="'tyre_stiffness'") as err:
        DEFAULT_VEHICLE.with_overrides({"tyre_stiffness": 1.0})
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="tyre_stiffness_factor"):
        DEFAULT_VEHICLE.with_overrides({"tyre_stiffness_factor": 0.0})
    with pytest.raises(ValueError, match="sprung_mass_kg"):
        DEFAULT_VEHICLE.with_overrides({"sprung_mass_kg": 400.0})


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({"colour": "red"}, "colour"),
        ({"unsprung_mass_kg": "40"}, "unsprung_mass_kg"),
        ({"unsprung_mass_kg": True}, "unsprung_mass_kg"),
        ({"suspension_damping_ns_per_m": -1500}, "suspension_damping_ns_per_m"),
        ({"suspension_stiffness_n_per_m": 0}, "suspension_stiffness_n_per_m"),
        ({"tyre_stiffness_n_per_m": math.inf}, "tyre_stiffness_n_per_m"),
        ({"tyre_stiffness_n_per_m": math.nan}, "tyre_stiffness_n_per_m"),
        ({"sprung_mass_kg": {"75%": 400}}, "sprung_mass_kg.75%"),
        ({"sprung_mass_kg": {"0%": None}}, "sprung_mass_kg['0%']"),
        ({"sprung_mass_kg": [380, 420, 460]}, "sprung_mass_kg"),
    ],
)
def test_from_dict_errors_name_the_key(data: dict[str, object], key: str) -> None:
    with pytest.raises(ValueError) as err:
        Vehicle.from_dict(data)
    message = str(err.value)
    assert key in message and "\n" not in message


def test_quarter_car_rejects_bad_parameters() -> None:
    with pytest.raises(ValueError, match="sprung_mass_kg"):
        QuarterCar(sprung_mass_kg=0.0)
    with pytest.raises(ValueError, match="tyre_stiffness_n_per_m"):
        QuarterCar(sprung_mass_kg=400.0, tyre_stiffness_n_per_m=math.nan)
    with pytest.raises(ValueError, match="lacks payload"):
        Vehicle(sprung_mass_kg={"0%": 380.0})


def test_outputs_order() -> None:
    assert OUTPUTS == (
        "suspension_travel",
        "sprung_displacement",
        "sprung_acceleration",
        "unsprung_acceleration",
    )
