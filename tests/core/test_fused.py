"""Fused simulation + rainflow damage: the separate path's numbers, bit for bit, in one pass.

The reference is the definition of the campaign's criterion: ``simulate_discrete`` into memory,
then ``pseudo_damage`` of each column. The fused kernel repeats the recursion's arithmetic term
by term and reuses the rainflow stack, so equality is asserted exactly, not to a tolerance.
"""

import itertools
import math

import numba
import numpy as np
import numpy.typing as npt
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from roadload import (
    DEFAULT_VEHICLE,
    OUTPUTS,
    CampaignSettings,
    DiscreteModel,
    _fused,
    customer_speeds,
    discretize,
    generate_profile,
    pseudo_damage,
    reference_region,
    simulate_customers,
    simulate_discrete,
)
from roadload._campaign import _situation_road, warm_up_kernels
from roadload._fused import simulate_damage
from roadload._rainflow import _BLOCK, _REC_DAMAGE, _finish, _stack_feed
from roadload._situations import SITUATIONS

DX = 0.05  # m
SUBSETS = [c for r in range(1, 5) for c in itertools.combinations(OUTPUTS, r)]
SUBSETS += [tuple(reversed(OUTPUTS)), ("unsprung_acceleration", "suspension_travel")]


def separate(
    model: DiscreteModel, u: np.ndarray, beta: float, outputs: tuple[str, ...]
) -> np.ndarray:
    """The reference: the float64 heights simulated into memory, each column counted."""
    y = simulate_discrete(model, np.asarray(u, dtype=np.float64), outputs=outputs)
    return np.array([pseudo_damage(y[:, k], beta) for k in range(len(outputs))])


def assert_same(model: DiscreteModel, u: np.ndarray, beta: float, outputs: tuple[str, ...]) -> None:
    got = simulate_damage(model, u, beta, outputs=outputs)
    want = separate(model, u, beta, outputs)
    assert got.shape == (len(outputs),) and got.dtype == np.float64
    np.testing.assert_array_equal(got, want, err_msg=f"{outputs}, beta={beta}, {u.dtype}")


def feedthrough(phi: np.ndarray) -> DiscreteModel:
    """A model whose outputs are affine in the input (C = 0): ties and plateaus of u survive."""
    return DiscreteModel(
        phi=phi,
        gamma=np.array([0.3, -0.2, 0.1, 0.4]),
        c=np.zeros((4, 4)),
        d=np.array([1.0, -2.0, 0.5, 3.0]),
        dt=0.01,
        hold="zoh",
    )


def dense_model() -> DiscreteModel:
    # two modes with the same decay rate |z|: no ordering splits them (see test_quarter_car)
    rot = np.array([[math.cos(0.1), -math.sin(0.1)], [math.sin(0.1), math.cos(0.1)]])
    rng = np.random.default_rng(5)
    return DiscreteModel(
        phi=0.99 * scipy.linalg.block_diag(rot, rot.T @ rot.T),
        gamma=rng.standard_normal(4),
        c=rng.standard_normal((4, 4)),
        d=rng.standard_normal(4),
        dt=0.01,
        hold="zoh",
    )


MODAL_TIES = feedthrough(np.diag([0.9, 0.8, 0.3, 0.2]))
DENSE_TIES = feedthrough(0.5 * np.eye(4))  # equal moduli: no block-diagonal form
DENSE = dense_model()


def test_fixture_models_take_the_intended_kernels() -> None:
    assert MODAL_TIES._modal is not None
    assert DENSE_TIES._modal is None and DENSE._modal is None


# ------------------------------------------------------------------------------------------------
# Real roads
# ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def road() -> np.ndarray:
    """A 4 km city road as the campaign makes it: the float32 output of the generator."""
    profile = generate_profile(1.1e-4, 1.28, 4_000.0, np.random.default_rng(11), dtype=np.float32)
    assert profile.heights.dtype == np.float32
    return profile.heights


@pytest.mark.parametrize("hold", ["foh", "zoh"])
@pytest.mark.parametrize("speed_kmh", [25.0, 50.0, 90.0])
def test_real_road_all_outputs_betas_and_dtypes(
    road: np.ndarray, speed_kmh: float, hold: str
) -> None:
    model = discretize(DEFAULT_VEHICLE.quarter_car("50%"), DX / (speed_kmh / 3.6), hold=hold)
    assert model._modal is not None
    for outputs in SUBSETS:
        for beta in (3.5, 6.0):
            assert_same(model, road, beta, outputs)
            assert_same(model, road.astype(np.float64), beta, outputs)


def test_real_road_dense_kernel(road: np.ndarray) -> None:
    model = discretize(DEFAULT_VEHICLE.quarter_car("0%"), DX / (50 / 3.6))
    model.__dict__["_modal"] = None  # empty the cached modal form: simulate_* take the dense kernel
    for outputs in (OUTPUTS, ("sprung_acceleration", "unsprung_acceleration")):
        for beta in (3.5, 6.0):
            assert_same(model, road, beta, outputs)
            assert_same(model, road.astype(np.float64), beta, outputs)


def test_full_length_profile_float32_equals_float64_path() -> None:
    """A 20 km profile (many blocks): float32 heights give the damage of the float64 ones."""
    kw = dict(s0=2e-4, theta=1.0, length_m=20_000.0)
    h64 = generate_profile(rng=np.random.default_rng(3), **kw).heights
    h32 = generate_profile(rng=np.random.default_rng(3), dtype=np.float32, **kw).heights
    assert h64.dtype == np.float64 and h32.dtype == np.float32
    np.testing.assert_array_equal(h32.astype(np.float64), h64)  # the same values, two storages
    model = discretize(DEFAULT_VEHICLE.quarter_car("100%"), DX / (70 / 3.6))
    outputs = ("sprung_acceleration", "unsprung_acceleration")
    want = separate(model, h64, 6.0, outputs)
    np.testing.assert_array_equal(simulate_damage(model, h32, 6.0, outputs=outputs), want)
    np.testing.assert_array_equal(simulate_damage(model, h64, 6.0, outputs=outputs), want)


def test_generate_profile_dtype_option() -> None:
    p = generate_profile(1e-4, 1.0, 400.0, np.random.default_rng(0), dtype=np.float32)
    assert p.heights.dtype == np.float32 and not p.heights.flags.writeable
    d = generate_profile(
        1e-4, 1.0, 400.0, np.random.default_rng(0), precision="double", dtype="float32"
    )
    assert d.heights.dtype == np.float32
    for bad in (np.int64, "complex128", "nonsense"):
        with pytest.raises(ValueError, match="dtype"):
            generate_profile(1e-4, 1.0, 400.0, np.random.default_rng(0), dtype=bad)


# ------------------------------------------------------------------------------------------------
# The previous kernel
# ------------------------------------------------------------------------------------------------
# The kernel before the split into separate recursion / output / detection / stack loops, kept
# verbatim (docstrings shortened) so that the new one can be checked against it on inputs the
# separate path is not run on. Same signature as `_fused._damage_kernel`, so it is swapped in
# under `simulate_damage`'s own argument preparation.

FloatArray = npt.NDArray[np.float64]
HeightArray = npt.NDArray[np.float32] | npt.NDArray[np.float64]


@numba.njit(cache=True, nogil=True, fastmath=False)
def _old_turn(
    v: float, prev: float, cand: float, d_last: float, k: int, out: FloatArray
) -> tuple[int, float, float]:
    """One sample through the turning-point detector: ``(k, cand, d_last)``."""
    d = v - prev
    out[k] = cand
    k += 1 if d_last * d < 0.0 else 0
    moved = d != 0.0
    return k, (v if moved else cand), (d if moved else d_last)


@numba.njit(cache=True, nogil=True, fastmath=False)
def _old_modal_block(
    blocks: FloatArray,
    beta: FloatArray,
    cm: FloatArray,
    dm: FloatArray,
    m: int,
    u: HeightArray,
    start: int,
    stop: int,
    u_ref: float,
    y_ref: FloatArray,
    bound: float,
    state: FloatArray,
    det: FloatArray,
    tps: FloatArray,
    counts: npt.NDArray[np.int64],
) -> bool:
    """Block-diagonal recursion over ``u[start:stop]``, detecting turning points per sample."""
    a00 = blocks[0, 0, 0]
    a01 = blocks[0, 0, 1]
    a10 = blocks[0, 1, 0]
    a11 = blocks[0, 1, 1]
    b00 = blocks[1, 0, 0]
    b01 = blocks[1, 0, 1]
    b10 = blocks[1, 1, 0]
    b11 = blocks[1, 1, 1]
    g0 = beta[0]
    g1 = beta[1]
    g2 = beta[2]
    g3 = beta[3]
    c00, c01, c02, c03 = cm[0, 0], cm[0, 1], cm[0, 2], cm[0, 3]
    c10, c11, c12, c13 = cm[1, 0], cm[1, 1], cm[1, 2], cm[1, 3]
    c20, c21, c22, c23 = cm[2, 0], cm[2, 1], cm[2, 2], cm[2, 3]
    c30, c31, c32, c33 = cm[3, 0], cm[3, 1], cm[3, 2], cm[3, 3]
    d0, d1, d2, d3 = dm[0], dm[1], dm[2], dm[3]
    y0, y1, y2, y3 = y_ref[0], y_ref[1], y_ref[2], y_ref[3]
    s0 = state[0]
    s1 = state[1]
    s2 = state[2]
    s3 = state[3]
    p0, q0, l0 = det[0, 0], det[0, 1], det[0, 2]
    p1, q1, l1 = det[1, 0], det[1, 1], det[1, 2]
    p2, q2, l2 = det[2, 0], det[2, 1], det[2, 2]
    p3, q3, l3 = det[3, 0], det[3, 1], det[3, 2]
    k0 = k1 = k2 = k3 = 0
    ok = True
    for k in range(start, stop):
        uk = u[k] - u_ref  # a float32 height is widened (exactly) before the subtraction
        # NaN fails the comparison too; one flag, as in _modal_kernel, but with a finite bound
        ok = ok & (abs(uk) < bound)
        v = ((c00 * s0 + c01 * s1) + (c02 * s2 + c03 * s3)) + (d0 * uk + y0)
        k0, q0, l0 = _old_turn(v, p0, q0, l0, k0, tps[0])
        p0 = v
        if m > 1:
            v = ((c10 * s0 + c11 * s1) + (c12 * s2 + c13 * s3)) + (d1 * uk + y1)
            k1, q1, l1 = _old_turn(v, p1, q1, l1, k1, tps[1])
            p1 = v
        if m > 2:
            v = ((c20 * s0 + c21 * s1) + (c22 * s2 + c23 * s3)) + (d2 * uk + y2)
            k2, q2, l2 = _old_turn(v, p2, q2, l2, k2, tps[2])
            p2 = v
        if m > 3:
            v = ((c30 * s0 + c31 * s1) + (c32 * s2 + c33 * s3)) + (d3 * uk + y3)
            k3, q3, l3 = _old_turn(v, p3, q3, l3, k3, tps[3])
            p3 = v
        t0 = a00 * s0 + a01 * s1 + g0 * uk
        t1 = a10 * s0 + a11 * s1 + g1 * uk
        t2 = b00 * s2 + b01 * s3 + g2 * uk
        t3 = b10 * s2 + b11 * s3 + g3 * uk
        s0 = t0
        s1 = t1
        s2 = t2
        s3 = t3
    state[0] = s0
    state[1] = s1
    state[2] = s2
    state[3] = s3
    det[0, 0], det[0, 1], det[0, 2] = p0, q0, l0
    det[1, 0], det[1, 1], det[1, 2] = p1, q1, l1
    det[2, 0], det[2, 1], det[2, 2] = p2, q2, l2
    det[3, 0], det[3, 1], det[3, 2] = p3, q3, l3
    counts[0] = k0
    counts[1] = k1
    counts[2] = k2
    counts[3] = k3
    return ok


@numba.njit(cache=True, nogil=True, fastmath=False)
def _old_dense_block(
    phi: FloatArray,
    gamma: FloatArray,
    cm: FloatArray,
    dm: FloatArray,
    m: int,
    u: HeightArray,
    start: int,
    stop: int,
    u_ref: float,
    y_ref: FloatArray,
    bound: float,
    state: FloatArray,
    det: FloatArray,
    tps: FloatArray,
    counts: npt.NDArray[np.int64],
) -> bool:
    """As `_old_modal_block` with the full Φ."""
    p00, p01, p02, p03 = phi[0, 0], phi[0, 1], phi[0, 2], phi[0, 3]
    p10, p11, p12, p13 = phi[1, 0], phi[1, 1], phi[1, 2], phi[1, 3]
    p20, p21, p22, p23 = phi[2, 0], phi[2, 1], phi[2, 2], phi[2, 3]
    p30, p31, p32, p33 = phi[3, 0], phi[3, 1], phi[3, 2], phi[3, 3]
    g0, g1, g2, g3 = gamma[0], gamma[1], gamma[2], gamma[3]
    c00, c01, c02, c03 = cm[0, 0], cm[0, 1], cm[0, 2], cm[0, 3]
    c10, c11, c12, c13 = cm[1, 0], cm[1, 1], cm[1, 2], cm[1, 3]
    c20, c21, c22, c23 = cm[2, 0], cm[2, 1], cm[2, 2], cm[2, 3]
    c30, c31, c32, c33 = cm[3, 0], cm[3, 1], cm[3, 2], cm[3, 3]
    d0, d1, d2, d3 = dm[0], dm[1], dm[2], dm[3]
    y0, y1, y2, y3 = y_ref[0], y_ref[1], y_ref[2], y_ref[3]
    s0 = state[0]
    s1 = state[1]
    s2 = state[2]
    s3 = state[3]
    p0, q0, l0 = det[0, 0], det[0, 1], det[0, 2]
    p1, q1, l1 = det[1, 0], det[1, 1], det[1, 2]
    p2, q2, l2 = det[2, 0], det[2, 1], det[2, 2]
    p3, q3, l3 = det[3, 0], det[3, 1], det[3, 2]
    k0 = k1 = k2 = k3 = 0
    ok = True
    for k in range(start, stop):
        uk = u[k] - u_ref
        ok = ok & (abs(uk) < bound)
        v = ((c00 * s0 + c01 * s1) + (c02 * s2 + c03 * s3)) + (d0 * uk + y0)
        k0, q0, l0 = _old_turn(v, p0, q0, l0, k0, tps[0])
        p0 = v
        if m > 1:
            v = ((c10 * s0 + c11 * s1) + (c12 * s2 + c13 * s3)) + (d1 * uk + y1)
            k1, q1, l1 = _old_turn(v, p1, q1, l1, k1, tps[1])
            p1 = v
        if m > 2:
            v = ((c20 * s0 + c21 * s1) + (c22 * s2 + c23 * s3)) + (d2 * uk + y2)
            k2, q2, l2 = _old_turn(v, p2, q2, l2, k2, tps[2])
            p2 = v
        if m > 3:
            v = ((c30 * s0 + c31 * s1) + (c32 * s2 + c33 * s3)) + (d3 * uk + y3)
            k3, q3, l3 = _old_turn(v, p3, q3, l3, k3, tps[3])
            p3 = v
        t0 = (p00 * s0 + p01 * s1) + (p02 * s2 + p03 * s3) + g0 * uk
        t1 = (p10 * s0 + p11 * s1) + (p12 * s2 + p13 * s3) + g1 * uk
        t2 = (p20 * s0 + p21 * s1) + (p22 * s2 + p23 * s3) + g2 * uk
        t3 = (p30 * s0 + p31 * s1) + (p32 * s2 + p33 * s3) + g3 * uk
        s0 = t0
        s1 = t1
        s2 = t2
        s3 = t3
    state[0] = s0
    state[1] = s1
    state[2] = s2
    state[3] = s3
    det[0, 0], det[0, 1], det[0, 2] = p0, q0, l0
    det[1, 0], det[1, 1], det[1, 2] = p1, q1, l1
    det[2, 0], det[2, 1], det[2, 2] = p2, q2, l2
    det[3, 0], det[3, 1], det[3, 2] = p3, q3, l3
    counts[0] = k0
    counts[1] = k1
    counts[2] = k2
    counts[3] = k3
    return ok


@numba.njit(cache=True, nogil=True, fastmath=False)
def _old_damage_kernel(
    modal: bool,
    blocks: FloatArray,
    phi: FloatArray,
    g: FloatArray,
    cm: FloatArray,
    dm: FloatArray,
    m: int,
    u: HeightArray,
    u_ref: float,
    y_ref: FloatArray,
    bound: float,
    code: int,
    beta: float,
    damage: FloatArray,
) -> bool:
    """The previous kernel: recursion and detection in one loop per block of 2048."""
    n = u.shape[0]
    state = np.zeros(4)
    det = np.zeros((4, 3))
    tps = np.empty((4, _BLOCK))
    counts = np.zeros(4, dtype=np.int64)
    stacks = np.empty((m, n + 2))
    lo = np.zeros(m, dtype=np.int64)
    hi = np.ones(m, dtype=np.int64)
    none = np.empty(0)
    uk0 = u[0] - u_ref
    for j in range(m):
        # Output sample 0, evaluated as the loop evaluates it from the zero state.
        y_first = ((cm[j, 0] * 0.0 + cm[j, 1] * 0.0) + (cm[j, 2] * 0.0 + cm[j, 3] * 0.0)) + (
            dm[j] * uk0 + y_ref[j]
        )
        stacks[j, 0] = y_first  # the first sample is always a turning point
        det[j, 0] = y_first
        det[j, 1] = y_first
        det[j, 2] = 0.0
        damage[j] = 0.0
    s = 0
    while s < n:
        e = min(n, s + _BLOCK)
        if modal:
            ok = _old_modal_block(
                blocks, g, cm, dm, m, u, s, e, u_ref, y_ref, bound, state, det, tps, counts
            )
        else:
            ok = _old_dense_block(
                phi, g, cm, dm, m, u, s, e, u_ref, y_ref, bound, state, det, tps, counts
            )
        for i in range(4):
            ok = ok and abs(state[i]) < bound
        if not ok:
            return False
        for j in range(m):
            lo[j], hi[j], _, damage[j] = _stack_feed(
                tps[j], counts[j], stacks[j], lo[j], hi[j], _REC_DAMAGE, code, beta,
                none, none, none, 0, damage[j],
            )  # fmt: skip
        s = e
    for j in range(m):
        # det[j, 0] is the last output sample: push it and count the residue as half cycles.
        _, _, _, _, damage[j] = _finish(
            stacks[j], lo[j], hi[j], det[j, 0], True, _REC_DAMAGE, code, beta,
            none, none, none, 0, damage[j],
        )  # fmt: skip
    return True


def old_simulate_damage(
    model: DiscreteModel, u: np.ndarray, beta: float, outputs: tuple[str, ...]
) -> np.ndarray:
    """`simulate_damage` with the previous kernel in place of the current one."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(_fused, "_damage_kernel", _old_damage_kernel)
        return simulate_damage(model, u, beta, outputs=outputs)


def old_kernel_roads() -> list[tuple[str, np.ndarray]]:
    """Float64 roads: generated profiles, plateaus, block edges and very short signals."""
    rng = np.random.default_rng(2024)
    roads = []
    for seed in range(3):  # 20 000 to 48 000 samples: many blocks of either kernel
        p = generate_profile(
            1.1e-4 * (seed + 1),
            1.0 + 0.2 * seed,
            1000.0 + 700.0 * seed,
            np.random.default_rng(seed),
        )
        roads.append((f"profile{seed}", np.asarray(p.heights, dtype=np.float64)))
    base = roads[0][1]
    # every height repeated 1-4 times: plateaus in u, and in the outputs of the C = 0 models
    roads.append(("repeated", np.repeat(base[:3000], rng.integers(1, 5, size=3000))))
    # at rest for more than a block (a plateau in every output), then on the road
    roads.append(("rest_first", np.concatenate([np.zeros(700), base[:5000]])))
    # heights on a 1 cm grid: ties between samples and between ranges
    roads.append(("ties", np.round(rng.standard_normal(4000) * 3.0) * 0.01))
    for n in (2, 3, 5, 17, 511, 512, 513, 1025, 2047, 2048, 2049):  # short and block edges
        roads.append((f"n{n}", base[1000 : 1000 + n]))
    return roads


OLD_KERNEL_ROADS = old_kernel_roads()


@pytest.mark.parametrize("name_u", OLD_KERNEL_ROADS, ids=[name for name, _ in OLD_KERNEL_ROADS])
def test_kernel_equals_the_previous_kernel(name_u: tuple[str, np.ndarray]) -> None:
    """Bit for bit: both kernels do the same arithmetic in the same order (see _fused)."""
    _, u64 = name_u
    for dtype in (np.float32, np.float64):
        u = u64.astype(dtype)
        for model in (
            discretize(DEFAULT_VEHICLE.quarter_car("0%"), DX / (50 / 3.6), hold="foh"),
            discretize(DEFAULT_VEHICLE.quarter_car("100%"), DX / (90 / 3.6), hold="zoh"),
            DENSE,
            MODAL_TIES,
            DENSE_TIES,
        ):
            for outputs in (OUTPUTS, ("sprung_acceleration", "unsprung_acceleration")):
                for beta in (3.0, 6.0, 9.0, 2.7):
                    got = simulate_damage(model, u, beta, outputs=outputs)
                    want = old_simulate_damage(model, u, beta, outputs)
                    np.testing.assert_array_equal(
                        got, want, err_msg=f"{outputs}, beta={beta}, {u.dtype}"
                    )
                    # the comparison is not vacuous: a road moves every output
                    assert u.size < 3 or np.all(want > 0.0) or np.ptp(u) == 0.0


# ------------------------------------------------------------------------------------------------
# Short and degenerate signals
# ------------------------------------------------------------------------------------------------

tie_ints = st.integers(min_value=-3, max_value=3).map(lambda k: 0.01 * k)
smooth = st.floats(min_value=-0.25, max_value=0.25, allow_nan=False)
heights = st.one_of(
    st.lists(tie_ints, min_size=1, max_size=60),  # plateaus and ties
    st.lists(smooth, min_size=1, max_size=60),
    st.lists(st.one_of(tie_ints, smooth), min_size=1, max_size=5),  # 1–5 samples
    st.builds(lambda v, n: [v] * n, smooth, st.integers(1, 30)),  # constant signals
    st.builds(
        lambda a, b: a + b,
        st.lists(tie_ints, max_size=20).map(lambda v: [0.0] * 5 + v),
        st.lists(smooth, max_size=20),
    ),  # at rest first: a plateau in every output
)
models = st.sampled_from(
    [
        MODAL_TIES,
        DENSE_TIES,
        DENSE,
        discretize(DEFAULT_VEHICLE.quarter_car("0%"), DX / (25 / 3.6), hold="foh"),
        discretize(DEFAULT_VEHICLE.quarter_car("100%"), DX / (90 / 3.6), hold="zoh"),
    ]
)


@settings(max_examples=400, deadline=None)
@given(
    heights,
    models,
    st.sampled_from(SUBSETS),
    st.sampled_from([0.0, 1.0, 2.7, 3.5, 6.0]),
    st.sampled_from([np.float32, np.float64]),
)
def test_random_short_signals(
    u: list[float], model: DiscreteModel, outputs: tuple[str, ...], beta: float, dtype: type
) -> None:
    assert_same(model, np.array(u, dtype=dtype), beta, outputs)


def test_constant_road_gives_zero_damage() -> None:
    model = discretize(DEFAULT_VEHICLE.quarter_car("50%"), DX / (50 / 3.6))
    u = np.full(5000, 0.37)
    np.testing.assert_array_equal(simulate_damage(model, u, 6.0, outputs=OUTPUTS), np.zeros(4))
    np.testing.assert_array_equal(simulate_damage(model, u[:1], 6.0, outputs=OUTPUTS), np.zeros(4))


def test_input_conversions() -> None:
    model = discretize(DEFAULT_VEHICLE.quarter_car("50%"), DX / (50 / 3.6))
    u = np.sin(np.arange(300) * 0.3) * 0.01
    want = separate(model, u, 6.0, ("sprung_acceleration",))
    for given_u in (list(u), u[::-1][::-1].copy(), np.repeat(u, 2)[::2]):  # list, non-contiguous
        got = simulate_damage(model, given_u, 6.0, outputs=("sprung_acceleration",))
        np.testing.assert_array_equal(got, want)
    ints = np.arange(50) % 7
    np.testing.assert_array_equal(
        simulate_damage(model, ints, 3.5, outputs=OUTPUTS), separate(model, ints, 3.5, OUTPUTS)
    )


# ------------------------------------------------------------------------------------------------
# Errors and the separate-path fallback
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("where", [0, 1, 2500, 4999])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_non_finite_heights_raise_as_simulate_discrete(bad: float, where: int, dtype: type) -> None:
    model = discretize(DEFAULT_VEHICLE.quarter_car("50%"), DX / (50 / 3.6))
    u = np.zeros(5000, dtype=dtype)
    u[where] = bad
    with pytest.raises(ValueError, match=f"road heights must be finite: sample {where}"):
        simulate_damage(model, u, 6.0, outputs=("sprung_acceleration",))


def test_bad_arguments_raise() -> None:
    model = discretize(DEFAULT_VEHICLE.quarter_car("50%"), DX / (50 / 3.6))
    u = np.zeros(10)
    with pytest.raises(ValueError, match="empty"):
        simulate_damage(model, np.zeros(0), 6.0, outputs=OUTPUTS)
    with pytest.raises(ValueError, match="1-D"):
        simulate_damage(model, np.zeros((3, 3)), 6.0, outputs=OUTPUTS)
    with pytest.raises(ValueError, match="unknown output"):
        simulate_damage(model, u, 6.0, outputs=("body",))
    with pytest.raises(ValueError, match="duplicate"):
        simulate_damage(model, u, 6.0, outputs=("suspension_travel", "suspension_travel"))
    with pytest.raises(ValueError, match="no outputs"):
        simulate_damage(model, u, 6.0, outputs=())
    for beta in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="beta"):
            simulate_damage(model, u, beta, outputs=OUTPUTS)


@pytest.mark.parametrize("scale", [1e140, 1e200, 1e300])
def test_huge_heights_take_the_separate_path(scale: float) -> None:
    """Heights at which an output may overflow: the result (inf damage, or the error) is its own."""
    model = discretize(DEFAULT_VEHICLE.quarter_car("50%"), DX / (50 / 3.6))
    u = np.sin(np.arange(3000) * 0.2) * scale
    try:
        want = separate(model, u, 6.0, OUTPUTS)
    except ValueError as exc:
        with pytest.raises(ValueError, match=str(exc)[:30]):
            simulate_damage(model, u, 6.0, outputs=OUTPUTS)
    else:
        np.testing.assert_array_equal(simulate_damage(model, u, 6.0, outputs=OUTPUTS), want)


def test_unstable_model_overflow_is_reported_as_the_separate_path_does() -> None:
    model = DiscreteModel(
        phi=np.diag([1.5, 1.4, 0.5, 0.3]),
        gamma=np.ones(4),
        c=np.eye(4),
        d=np.zeros(4),
        dt=0.01,
        hold="zoh",
    )
    u = np.sin(np.arange(5000) * 0.3)
    with pytest.raises(ValueError, match="non-finite"):
        separate(model, u, 6.0, ("suspension_travel",))
    with pytest.raises(ValueError, match="non-finite"):
        simulate_damage(model, u, 6.0, outputs=("suspension_travel",))
    short = u[:200]  # grows to ~1e35: still finite, counted by the kernel
    assert_same(model, short, 6.0, OUTPUTS)


# ------------------------------------------------------------------------------------------------
# Campaign
# ------------------------------------------------------------------------------------------------


def test_campaign_numbers_equal_the_separate_path() -> None:
    region = reference_region("A")
    s = CampaignSettings(
        simulations_per_situation=2,
        profile_length_km=0.4,
        criteria=("sprung_acceleration", "unsprung_acceleration", "suspension_travel"),
    )
    warm_up_kernels(DEFAULT_VEHICLE, s)
    block = simulate_customers(region, DEFAULT_VEHICLE, s, 7, range(2))
    for c in range(2):
        speeds = customer_speeds(region, s, 7, c)
        np.testing.assert_array_equal(block.speed_kmh[c], speeds)
        for j, situation in enumerate(SITUATIONS):
            s0, theta, profile = _situation_road(region, s, 7, c, j)  # float64, as before
            assert (block.s0[c, j], block.theta[c, j]) == (s0, theta)
            model = discretize(
                DEFAULT_VEHICLE.quarter_car(situation.payload),
                s.spatial_step_m / (speeds[j] / 3.6),
                hold="foh",
            )
            y = simulate_discrete(model, profile.heights, outputs=s.criteria)
            for k, criterion in enumerate(s.criteria):
                assert block.damage[criterion][c, j] == pseudo_damage(y[:, k], s.basquin_beta)


@pytest.mark.parametrize("theta", [0.3, 1.3])
def test_single_precision_road_gives_the_double_precision_damage(theta: float) -> None:
    """Damage of the float32 generator (the campaign's) vs a float64 FFT path of the same draws.

    Both paths draw the same ratios and the same float32 normals; only the FFT filter's precision
    differs. Its error is at most ~2e-6 of the profile's standard deviation (measured: 1.1–2.1e-6
    over 9 seeds and θ = 0.3–1.3), passed linearly to the accelerations. A pseudo-damage Σ Δ^β
    with β = 6 moves by at most β times the relative error of its largest ranges, ≈ 6 · 2e-6 /
    (ranges of several σ) < 1e-5, the tolerance; measured ≤ 2.2e-7.
    """
    outputs = ("sprung_acceleration", "unsprung_acceleration")
    model = discretize(DEFAULT_VEHICLE.quarter_car("50%"), DX / (50 / 3.6), hold="foh")
    args = (1.1e-4, theta, 20_000.0)
    single = generate_profile(
        *args,
        np.random.default_rng(1),
        noise_rng=np.random.default_rng(2),
        dtype=np.float32,
    )
    double = generate_profile(
        *args, np.random.default_rng(1), noise_rng=np.random.default_rng(2), precision="double"
    )
    np.testing.assert_array_equal(single.section_ratios, double.section_ratios)
    d32 = simulate_damage(model, single.heights, 6.0, outputs=outputs)
    d64 = simulate_damage(model, double.heights, 6.0, outputs=outputs)
    np.testing.assert_allclose(d32, d64, rtol=1e-5)
