"""Load criteria: the dynamic tyre force and suspension force as quarter-car outputs.

The forces are checked against computations that do not use their output rows: the equations of
motion on the simulated accelerations, the tyre spring on the simulated displacements, scipy's
continuous-time simulation, and the steady state of a ramp. The fused kernel's damage of the
forces is asserted equal, bit for bit, to ``pseudo_damage`` of the separately simulated force, and
a campaign counts them like the accelerations.
"""

import math

import numpy as np
import pytest
import scipy.signal

from roadload import (
    DEFAULT_VEHICLE,
    CampaignSettings,
    DiscreteModel,
    discretize,
    generate_profile,
    pseudo_damage,
    reference_region,
    regenerate_road,
    run_campaign,
    simulate_customers,
    simulate_discrete,
)
from roadload._fused import simulate_damage
from roadload._quarter_car import ALL_OUTPUTS, FORCE_OUTPUTS, OUTPUT_UNITS, OUTPUTS, simulate
from roadload._situations import CRITERIA, SITUATIONS

DX = 0.05  # m
CAR = DEFAULT_VEHICLE.quarter_car("50%")
FORCES = ("tyre_force", "suspension_force")


@pytest.fixture(scope="module")
def road() -> np.ndarray:
    """A 2 km country road, float32 as the campaign makes it, lifted off zero (u[0] ≠ 0)."""
    profile = generate_profile(2.0e-5, 2.0, 2_000.0, np.random.default_rng(21), dtype=np.float32)
    return (profile.heights + np.float32(0.12)).astype(np.float32)


def all_outputs(model: DiscreteModel, u: np.ndarray) -> dict[str, np.ndarray]:
    y = simulate_discrete(model, np.asarray(u, dtype=np.float64), outputs=ALL_OUTPUTS)
    return {name: y[:, k] for k, name in enumerate(ALL_OUTPUTS)}


def test_names_units_and_criteria() -> None:
    assert FORCE_OUTPUTS == FORCES
    assert ALL_OUTPUTS == (*OUTPUTS, *FORCES)
    assert OUTPUT_UNITS["tyre_force"] == OUTPUT_UNITS["suspension_force"] == "N"
    assert set(OUTPUT_UNITS) == set(ALL_OUTPUTS)
    assert set(FORCES) <= set(CRITERIA) and set(CRITERIA) <= set(ALL_OUTPUTS)
    settings = CampaignSettings(criteria=("tyre_force", "suspension_force"))
    assert settings.criteria == FORCES


def test_force_rows_are_the_spring_and_damper_laws() -> None:
    cf, df = CAR.force_matrices()
    ks, cs = CAR.suspension_stiffness_n_per_m, CAR.suspension_damping_ns_per_m
    kt = CAR.tyre_stiffness_n_per_m
    x = np.array([0.3, -0.7, 0.011, -0.004])  # żs, żt (m/s), zs, zt (m)
    u = 0.02  # m
    zs_dot, zt_dot, zs, zt = x
    tyre, suspension = cf @ x + df[:, 0] * u
    assert tyre == pytest.approx(kt * (u - zt), rel=1e-15)
    assert suspension == pytest.approx(ks * (zt - zs) + cs * (zt_dot - zs_dot), rel=1e-15)


def test_continuous_response_obeys_the_equations_of_motion() -> None:
    f = np.geomspace(0.05, 80.0, 60)
    h = CAR.frequency_response(f, outputs=("sprung_acceleration", "unsprung_acceleration", *FORCES))
    ms, mt = CAR.sprung_mass_kg, CAR.unsprung_mass_kg
    # ms z̈s = suspension force on the body; ms z̈s + mt z̈t = tyre force (the spring and damper
    # forces cancel between the masses). Each side is a few products of one solve: 1e-12.
    np.testing.assert_allclose(h[:, 3], ms * h[:, 0], rtol=1e-12)
    np.testing.assert_allclose(h[:, 2], ms * h[:, 0] + mt * h[:, 1], rtol=1e-12)
    # The default stays the four OUTPUTS, in their order, and a selection is a column choice.
    full = CAR.frequency_response(f)
    assert full.shape == (f.size, 4)
    np.testing.assert_array_equal(CAR.frequency_response(f, outputs=OUTPUTS), full)


@pytest.mark.parametrize("hold", ["foh", "zoh"])
def test_simulated_forces_obey_the_equations_of_motion(road: np.ndarray, hold: str) -> None:
    """Per sample: suspension force = ms z̈s, tyre force = ms z̈s + mt z̈t, from the same run."""
    model = discretize(CAR, DX / (60 / 3.6), hold=hold)
    y = all_outputs(model, road)
    ms, mt = CAR.sprung_mass_kg, CAR.unsprung_mass_kg
    scale = float(np.abs(y["tyre_force"]).max())
    assert scale > 100.0  # a real load, N
    # The rows differ only by the rounding of ms·(ks/ms) etc. (~1e-16 relative) on states of
    # the size of the response: 1e-9 of the largest force is far above that, far below a wrong row.
    np.testing.assert_allclose(
        y["suspension_force"], ms * y["sprung_acceleration"], rtol=0, atol=1e-9 * scale
    )
    np.testing.assert_allclose(
        y["tyre_force"],
        ms * y["sprung_acceleration"] + mt * y["unsprung_acceleration"],
        rtol=0,
        atol=1e-9 * scale,
    )


def test_tyre_force_is_the_tyre_spring_on_the_simulated_positions(road: np.ndarray) -> None:
    """kt (u − zt), zt = zs − (zs − zt) from the travel and body displacement outputs."""
    model = discretize(CAR, DX / (60 / 3.6))
    y = all_outputs(model, road)
    u = road.astype(np.float64)
    zt = y["sprung_displacement"] - y["suspension_travel"]
    tyre = CAR.tyre_stiffness_n_per_m * (u - zt)
    scale = float(np.abs(y["tyre_force"]).max())
    # u − zt cancels heights of 0.12 m down to deflections of ~1e-3 m: the cancellation costs
    # ~1e-16 · 0.12 m · kt ≈ 3e-12 N per sample; 1e-9 of the largest force is ample and tight.
    np.testing.assert_allclose(y["tyre_force"], tyre, rtol=0, atol=1e-9 * scale)


def test_forces_equal_scipy_continuous_simulation() -> None:
    """scipy.signal.lsim interpolates the input linearly: the FOH model is exact for that."""
    heights = generate_profile(1e-4, 1.5, 200.0, np.random.default_rng(4)).heights + 0.05
    dt = DX / (50 / 3.6)
    model = discretize(CAR, dt)
    y = simulate_discrete(model, heights, outputs=FORCES)
    a, b, _, _ = CAR.state_space()
    cf, df = CAR.force_matrices()
    t = dt * np.arange(heights.size)
    x0 = np.array([0.0, 0.0, heights[0], heights[0]])  # at rest on the first height
    _, ref, _ = scipy.signal.lsim((a, b, cf, df), heights, t, X0=x0)
    scale = float(np.abs(ref).max(axis=0).min())
    # lsim's own matrix exponential and recursion differ from ours in rounding only; the
    # response is ~1e3 N, its rounding ~1e-10 N per step accumulated over 4 000 samples.
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-8 * scale)


def test_forces_vanish_at_rest_and_on_a_steady_ramp() -> None:
    """Static checks: a level road or a constant gradient needs no dynamic force."""
    model = discretize(CAR, DX / (50 / 3.6))
    kt = CAR.tyre_stiffness_n_per_m
    flat = simulate_discrete(model, np.full(1_000, 0.3), outputs=FORCES)
    # dc_gain · u0 of the force rows: kt (1 − ...) cancels to rounding, 1e-16 · kt · 0.3 m.
    assert np.abs(flat).max() < 1e-9
    # A 1 % gradient: both masses follow at the same speed, no spring deflects. After the
    # transient (body mode ≈ 1 Hz, ζ ≈ 0.3: e-folds in ~0.5 s, here 30 s of driving) what is left
    # is rounding: states and heights of up to 4.5 m carry ulps of 4.5 m · 2.2e-16, times kt,
    # accumulated over the recursion; 500 such ulps is 1e-7 N, still 1e-10 of the road loads.
    rounding = 500 * np.finfo(float).eps * kt * 4.5
    ramp = 0.01 * DX * np.arange(8_000)
    y = simulate_discrete(model, ramp, outputs=FORCES)
    assert np.abs(y[-500:]).max() < rounding
    # The transient itself is real: the start on a flat state feels the gradient's onset.
    assert np.abs(y[:200]).max() > 1e-3
    # Lifting the whole road changes no force (translation invariance), to rounding.
    lifted = simulate_discrete(model, ramp + 0.5, outputs=FORCES)
    np.testing.assert_allclose(lifted, y, rtol=0, atol=rounding)


def test_more_than_four_outputs_are_the_columns_of_smaller_selections(road: np.ndarray) -> None:
    model = discretize(CAR, DX / (80 / 3.6))
    both = simulate_discrete(model, road, outputs=ALL_OUTPUTS)
    assert both.shape == (road.size, 6)
    for k, name in enumerate(ALL_OUTPUTS):
        np.testing.assert_array_equal(
            both[:, k], simulate_discrete(model, road, outputs=[name])[:, 0]
        )
    np.testing.assert_array_equal(both[:, :4], simulate_discrete(model, road, outputs=OUTPUTS))


@pytest.mark.parametrize(
    "outputs",
    [
        FORCES,
        ("suspension_force",),
        ("tyre_force", "sprung_acceleration"),
        ("sprung_acceleration", "unsprung_acceleration", *FORCES),
        ALL_OUTPUTS,
        tuple(reversed(ALL_OUTPUTS)),
    ],
)
@pytest.mark.parametrize("hold", ["foh", "zoh"])
def test_fused_damage_of_the_forces_is_that_of_the_separate_path(
    road: np.ndarray, outputs: tuple[str, ...], hold: str
) -> None:
    model = discretize(CAR, DX / (50 / 3.6), hold=hold)
    y = simulate_discrete(model, road.astype(np.float64), outputs=outputs)
    for beta in (3.0, 6.0, 3.5):
        want = np.array([pseudo_damage(y[:, k], beta) for k in range(len(outputs))])
        # Same rows, same arithmetic, same rainflow: equal to the last bit, float32 or float64.
        np.testing.assert_array_equal(simulate_damage(model, road, beta, outputs=outputs), want)
        np.testing.assert_array_equal(
            simulate_damage(model, road.astype(np.float64), beta, outputs=outputs), want
        )


def test_fused_damage_of_the_forces_on_the_dense_kernel(road: np.ndarray) -> None:
    model = discretize(CAR, DX / (50 / 3.6))
    model.__dict__["_modal"] = None  # no block-diagonal form: both paths run the dense recursion
    y = simulate_discrete(model, road, outputs=ALL_OUTPUTS)
    want = np.array([pseudo_damage(y[:, k], 6.0) for k in range(6)])
    np.testing.assert_array_equal(simulate_damage(model, road, 6.0, outputs=ALL_OUTPUTS), want)


def test_force_damage_is_in_newtons_to_the_beta(road: np.ndarray) -> None:
    """N^β: the damage of the force equals (ms)^β times the damage of ms z̈s's acceleration."""
    model = discretize(CAR, DX / (50 / 3.6))
    beta = 6.0
    force, acc = simulate_damage(
        model, road, beta, outputs=("suspension_force", "sprung_acceleration")
    )
    # suspension force = ms z̈s to 1e-9 relative per sample (above); the damage, a sum of
    # sixth powers of ranges, then agrees to ~6e-9 relative.
    assert force == pytest.approx(CAR.sprung_mass_kg**beta * acc, rel=1e-7)


def test_models_without_force_rows_refuse_the_forces() -> None:
    model = DiscreteModel(np.eye(4) * 0.5, np.ones(4), np.eye(4), np.zeros(4), 0.01, "zoh")
    u = np.linspace(0.0, 1.0, 50)
    for call in (
        lambda: simulate_discrete(model, u, outputs=["tyre_force"]),
        lambda: simulate_damage(model, u, 6.0, outputs=["sprung_acceleration", "tyre_force"]),
        lambda: model.frequency_response([1.0], outputs=["suspension_force"]),
    ):
        with pytest.raises(ValueError, match="force rows"):
            call()
    with pytest.raises(ValueError, match="force_c and force_d"):
        DiscreteModel(
            np.eye(4), np.ones(4), np.eye(4), np.zeros(4), 0.01, "zoh", force_c=np.eye(2, 4)
        )
    with pytest.raises(ValueError, match="unknown output 'wheel_force'"):
        simulate(CAR, u, DX, 10.0, outputs=["wheel_force"])


def test_discrete_frequency_response_of_the_forces() -> None:
    """The sampled model's force response tends to the continuous one well below Nyquist."""
    dt = DX / (50 / 3.6)
    model = discretize(CAR, dt)
    f = np.geomspace(0.1, 5.0, 20)  # ≤ 5 Hz against a sample rate of 278 Hz
    h_d = model.frequency_response(f, outputs=FORCES)
    h_c = CAR.frequency_response(f, outputs=FORCES)
    # The FOH model is exact for piecewise-linear roads; a sampled sinusoid differs from one by
    # O((2π f dt)²) ≈ 1.3e-2 at 5 Hz, relative.
    np.testing.assert_allclose(h_d, h_c, rtol=2e-2)
    np.testing.assert_array_equal(model.frequency_response(f)[:, :4].shape, (f.size, 4))


# ------------------------------------------------------------------------------------------------
# Campaigns
# ------------------------------------------------------------------------------------------------

A = reference_region("A")
SMALL = CampaignSettings(
    simulations_per_situation=3,
    profile_length_km=0.3,
    virtual_customers=40,
    bootstrap_replicates=20,
)
WITH_FORCES = CampaignSettings(
    simulations_per_situation=3,
    profile_length_km=0.3,
    virtual_customers=40,
    bootstrap_replicates=20,
    criteria=("sprung_acceleration", "unsprung_acceleration", "tyre_force", "suspension_force"),
)


def test_campaign_counts_the_forces_as_pseudo_damage_of_the_simulated_force() -> None:
    block = simulate_customers(A, DEFAULT_VEHICLE, WITH_FORCES, 7, [1])
    for j in (0, 7, 14):
        _, _, speed, profile = regenerate_road(A, WITH_FORCES, 7, 1, j)
        car = DEFAULT_VEHICLE.quarter_car(SITUATIONS[j].payload)
        model = discretize(car, WITH_FORCES.spatial_step_m / (speed / 3.6))
        for criterion in FORCES:
            y = simulate_discrete(model, profile.heights, outputs=[criterion])[:, 0]
            # float32 heights in the campaign, their exact float64 widening here: same bits.
            assert block.damage[criterion][0, j] == pseudo_damage(y, WITH_FORCES.basquin_beta)


def test_campaign_with_forces_runs_and_leaves_the_accelerations_unchanged() -> None:
    plain = run_campaign(A, DEFAULT_VEHICLE, SMALL, 5).to_dict()
    loads = run_campaign(A, DEFAULT_VEHICLE, WITH_FORCES, 5).to_dict()
    for criterion in WITH_FORCES.criteria:
        quantiles = loads["quantiles"][criterion]
        assert quantiles and all(math.isfinite(v) and v > 0 for v in quantiles.values())
    for criterion in SMALL.criteria:
        # Each output is counted on its own: asking for more criteria changes no number.
        assert loads["quantiles"][criterion] == plain["quantiles"][criterion]
    # A force's damage in N^6 dwarfs an acceleration's in (m/s²)^6: ~(ms)^6 ≈ 1e15 times.
    ratio = (
        loads["quantiles"]["suspension_force"]["0.5"]
        / loads["quantiles"]["sprung_acceleration"]["0.5"]
    )
    assert 1e14 < ratio < 1e17
