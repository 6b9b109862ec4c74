"""Augmented Kalman filter that estimates the road under the tyre (paper Appendix B).

The quarter car's state ``x = [żs, żt, zs, zt]`` is augmented with the road height ``u`` under a
random-walk prior ``u[k+1] = u[k] + η[k]`` (variance S)::

    Aa = [[Ad, Bd], [0, 1]]      Ca = [C D] (rows of the measured channels)    Qa = diag(Q, S)

with the paper's zero-order hold ``Ad = e^(AΔt)``, ``Bd = (Ad − I) A⁻¹ B`` (METHOD.md §4 says the
filter may keep it; the load simulation uses a first-order hold). When the channels see the road's
absolute level (sprung displacement among them) the road is taken linear between samples instead:
its increment also drives the vehicle within the step (``Qa`` gains the term ``S g gᵀ``,
``g = [Γ₂; 1]``; see `KalmanTuning`). Each step predicts
``x̂ = Aa x̂``, ``P = Aa P Aaᵀ + Qa`` and corrects with the gain
``M = P Caᵀ (Ca P Caᵀ + R)⁻¹``: ``x̂ += M (y − Ca x̂)``, ``P −= M Ca P`` (B.7–B.11).

Three implementations of that one filter:

- `kalman_filter_reference`: the equations step by step in numpy (the yardstick of tests and
  benchmarks);
- the compiled time-varying filter (`RoadKalmanFilter.run` with ``time_varying=True``);
- the fast path: with a constant sample rate the covariance converges to the solution of the
  discrete algebraic Riccati equation, and the filter becomes the fixed linear recursion
  ``x̂[k] = (I − M Ca) Aa x̂[k−1] + M y[k]``, run compiled.

The prior variance S and the drift pseudo-measurement depend on the speed (see `KalmanTuning`);
both paths schedule them on a geometric grid of speeds, so they are the same filter.
An optional Rauch–Tung–Striebel smoother runs backwards over the filtered states.
"""

from __future__ import annotations

import math
import types
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Final

import numpy as np
import numpy.typing as npt
import scipy.linalg

from roadload._jit import njit
from roadload._quarter_car import OUTPUTS, QuarterCar, discretize
from roadload._road import ISO_CLASS_GEOMETRIC_MEAN, N0_PER_M

__all__ = [
    "DEFAULT_SENSOR_NOISE",
    "AugmentedModel",
    "KalmanResult",
    "KalmanTuning",
    "ObservabilityError",
    "RoadKalmanFilter",
    "augmented_model",
    "check_observability",
    "kalman_filter_reference",
    "steady_state",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

DEFAULT_SENSOR_NOISE: Final[Mapping[str, float]] = types.MappingProxyType(
    {
        # a travel potentiometer or LVDT over ±100 mm with a 12-bit chain: ≈ 0.1 % of range
        "suspension_travel": 2e-4,
        # body height from a laser or an inertial double integration: ≈ 0.5 mm
        "sprung_displacement": 5e-4,
        # a MEMS accelerometer of ≈ 300 µg/√Hz over a 250 Hz bandwidth: ≈ 5 mg
        "sprung_acceleration": 0.05,
        "unsprung_acceleration": 0.05,
    }
)
"""Default standard deviation of each sensor's noise, SI units (m, m/s²)."""

# Common offset of body, wheel and road in augmented coordinates [żs, żt, zs, zt, u]: Aa e = e
# and Ca e = 0 for travel and accelerations, so no choice of those sensors sees it.
_OFFSET_MODE: Final[FloatArray] = np.array([0.0, 0.0, 1.0, 1.0, 1.0])
_PSEUDO: Final[str] = "pseudo_sprung_displacement"
# PBH test threshold: smallest singular value of [λI − A; C] (rows scaled by the sensor noise,
# states by their typical size) below this fraction of the largest means "not observable". The
# rounding floor is ~1e-15; physically weak but real observability sits far above 1e-9.
_PBH_TOLERANCE: Final[float] = 1e-9


class ObservabilityError(ValueError):
    """The chosen channels cannot determine the road (one-line message)."""


@dataclass(frozen=True)
class KalmanTuning:
    """Default tuning of Q, R and S: one setting for every recording.

    Attributes
    ----------
    sensor_noise : Mapping[str, float]
        Noise standard deviation of each response sensor, SI; R is diagonal with their squares.
    road_prior_s0_m3 : float
        S0 of the ISO 8608 road prior, m³; default the geometric mean of class B (64e-6 m³),
        the class of most of the paper's Tables 2 and 3.
    prior_band_per_m : tuple of float
        Spatial band of the prior used to size the model error Q, cycles/m.
    model_error : float
        Relative error of the model's suspension and tyre forces (10 %: what a vehicle's
        nominal spring, damper and tyre data are good for).
    drift_corner_per_m : float
        Spatial corner frequency of the drift treatment, cycles/m (see Notes); far below the
        0.05 m⁻¹ lower edge of the trusted band.
    min_speed_m_s : float
        Speed floor of the speed-dependent terms (a stop keeps the road frozen, not singular).
    speed_grid_ratio : float
        Ratio of consecutive speeds of the gain schedule.

    Notes
    -----
    Road prior (S). An ISO 8608 road ``Gd(n) = S0 (n/n0)^(-2)`` is a random walk in distance
    whose increments have the variance ``2π² S0 n0²`` per metre, so over one sample at speed v
    ``S = 2π² S0 n0² v Δt``: the paper's random-walk prior (B.3) *is* the ISO road.

    Model error (Q). An unknown suspension force error, equal and opposite on body and wheel,
    of RMS ``ε σ_Fs`` where ``σ_Fs = ms σ(z̈s)`` is the RMS suspension force the nominal model
    predicts on the prior road at speed v (over ``prior_band_per_m``). It is modelled as white
    noise whose power below the wheel-hop frequency ``f_wh`` (the band suspension forces occupy)
    is ``(ε σ_Fs)²``, so over one sample it changes the velocities with the variance
    ``(ε σ_Fs / m)² Δt / (2 f_wh)``. (Spreading that variance over the whole Nyquist band instead,
    ``(ε σ_Fs Δt / m)²`` per sample, makes the in-band model error 1/(2 f_wh Δt) ≈ 20× too small
    at 500 Hz and the filter trusts the wrong spring and damper.) No tyre force error: it is
    indistinguishable from a road error (``kt (u − zt)``), so the road state absorbs it;
    displacements and the road get no model noise.

    Measurement noise (R). ``diag(sensor_noise²)`` of the channels used.

    Drift (sensors that leave the common offset of body, wheel and road unobservable, e.g. the
    paper's travel and two accelerations). A pseudo-measurement ``zs = 0`` (C's second row) with
    variance ``σp² = n0² S0 / (2 v Δt nc²)``: against the random-walk road it acts as a first-order
    high-pass at the spatial frequency ``nc`` whatever the speed and rate, so the estimate keeps
    every wavelength of the trusted band (−1 % of PSD at 0.05 m⁻¹ for nc = 0.005 m⁻¹) while P
    stays bounded and a steady-state gain exists.

    Hold of the road between samples. With the pseudo-measurement (the paper's three sensors)
    the filter keeps the paper's zero-order hold: the road increment η enters ``u`` only. When
    the channels see the offset (sprung displacement among them) the road is linear between
    samples, as a continuous road is and as the load simulation assumes:
    ``x[k+1] = Ad x[k] + Bd u[k] + Γ₂ η[k]`` with Γ₂ the first-order-hold term of `discretize`,
    so ``Qa = diag(Q, 0) + S g gᵀ``, ``g = [Γ₂; 1]`` (``Aa`` and ``Ca`` unchanged). Under the
    zero-order hold the wheel accelerometer's direct term ``kt/mt u[k]`` runs half a sample ahead
    of the state (METHOD.md §4); an absolute zs channel pins the road's level, so the filter fits
    that inconsistency at the body mode: on the exact continuous car, noise-free, it read
    0.87–0.93 of the road's PSD at 0.05–0.1 m⁻¹ (50 km/h), and 1.00 with the linear road. With
    three sensors the linear road is not used: it is the sampled continuous-time filter, which
    with the pseudo-measurement loses 34 % of the band's PSD at 25 km/h on the exact car (a road
    increment spread over the step is partly indistinguishable from the unobservable common
    offset); the zero-order hold's step in ``u``, seen at once by the wheel accelerometer, ties
    the road to the tyre force instead, and reads 0.95–1.01 of it there.
    """

    sensor_noise: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_SENSOR_NOISE))
    road_prior_s0_m3: float = ISO_CLASS_GEOMETRIC_MEAN["B"]
    prior_band_per_m: tuple[float, float] = (0.01, 10.0)
    model_error: float = 0.1
    drift_corner_per_m: float = 0.005
    min_speed_m_s: float = 0.5
    speed_grid_ratio: float = 1.05

    def __post_init__(self) -> None:
        noise = dict(DEFAULT_SENSOR_NOISE)
        for role, value in dict(self.sensor_noise).items():
            if role not in OUTPUTS:
                raise ValueError(f"tuning: unknown sensor {role!r} (expected {', '.join(OUTPUTS)})")
            noise[role] = _positive("sensor_noise", value)
        object.__setattr__(self, "sensor_noise", types.MappingProxyType(noise))
        for name in ("road_prior_s0_m3", "model_error", "drift_corner_per_m", "min_speed_m_s"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        lo, hi = (float(v) for v in self.prior_band_per_m)
        if not (0.0 < lo < hi and math.isfinite(hi)):
            raise ValueError(f"tuning: prior_band_per_m must be 0 < low < high, got {(lo, hi)}")
        object.__setattr__(self, "prior_band_per_m", (lo, hi))
        if not (self.speed_grid_ratio > 1.0 and math.isfinite(self.speed_grid_ratio)):
            raise ValueError("tuning: speed_grid_ratio must be > 1")

    def to_dict(self) -> dict[str, object]:
        """Return the tuning as plain JSON values (recorded with every estimate)."""
        return {
            "sensor_noise": dict(self.sensor_noise),
            "road_prior_s0_m3": self.road_prior_s0_m3,
            "prior_band_per_m": list(self.prior_band_per_m),
            "model_error": self.model_error,
            "drift_corner_per_m": self.drift_corner_per_m,
            "min_speed_m_s": self.min_speed_m_s,
            "speed_grid_ratio": self.speed_grid_ratio,
        }


def _positive(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"tuning: {name!r} must be a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number) or number <= 0.0:
        raise ValueError(f"tuning: {name!r} must be a positive finite number, got {value!r}")
    return number


# ------------------------------------------------------------------------------------------
# model
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class AugmentedModel:
    """Matrices of the augmented filter at one sample interval and one speed.

    Attributes
    ----------
    aa : numpy.ndarray, shape (5, 5)
        Augmented transition ``[[Ad, Bd], [0, 1]]`` (zero-order hold).
    ca : numpy.ndarray, shape (m, 5)
        ``[C D]`` rows of the measured channels, then the drift pseudo-measurement if used.
    qa : numpy.ndarray, shape (5, 5)
        ``diag(Q, S)`` with ``road_hold == "zoh"``; ``diag(Q, 0) + S g gᵀ``, ``g = [Γ₂; 1]``,
        with ``road_hold == "foh"`` (the road increment also moves the vehicle within the step).
    r : numpy.ndarray, shape (m, m)
        Measurement noise covariance.
    channels : tuple of str
        Row names of ``ca`` (`OUTPUTS` names, and ``"pseudo_sprung_displacement"``).
    dt : float
        Sample interval, s.
    speed_m_s : float
        Speed the speed-dependent terms were sized for, m/s.
    road_hold : str
        How the road moves between samples: ``"zoh"`` held (the paper's form, used with the
        drift pseudo-measurement) or ``"foh"`` linear (used when the channels see the offset);
        see `KalmanTuning` Notes.
    """

    aa: FloatArray
    ca: FloatArray
    qa: FloatArray
    r: FloatArray
    channels: tuple[str, ...]
    dt: float
    speed_m_s: float
    road_hold: str = "zoh"

    @property
    def pseudo(self) -> bool:
        """Whether the drift pseudo-measurement is one of the rows."""
        return _PSEUDO in self.channels


def _channel_rows(channels: Sequence[str]) -> list[int]:
    rows = []
    for name in channels:
        if name not in OUTPUTS:
            raise ValueError(f"unknown channel {name!r} (expected {', '.join(OUTPUTS)})")
        rows.append(OUTPUTS.index(name))
    if not rows:
        raise ObservabilityError(f"no response channel: give at least one of {', '.join(OUTPUTS)}")
    if len(set(rows)) != len(rows):
        raise ValueError(f"duplicate channels in {list(channels)!r}")
    return sorted(rows)


def _continuous_augmented(car: QuarterCar) -> tuple[FloatArray, FloatArray]:
    a, b, c, d = car.state_space()
    a_aug = np.zeros((5, 5))
    a_aug[:4, :4] = a
    a_aug[:4, 4] = b[:, 0]
    c_aug = np.hstack([c, d])
    return a_aug, c_aug


def _offset_unobservable(car: QuarterCar, rows: Sequence[int]) -> bool:
    c_aug = _continuous_augmented(car)[1][list(rows)]
    scale = np.linalg.norm(c_aug, axis=1)
    return bool(np.all(np.abs(c_aug @ _OFFSET_MODE) <= 1e-12 * scale))


def check_observability(car: QuarterCar, channels: Sequence[str]) -> bool:
    """Check that a set of channels determines the road; say whether drift needs treating.

    Parameters
    ----------
    car : QuarterCar
        The nominal vehicle of the filter.
    channels : sequence of str
        Measured responses, names from `OUTPUTS`.

    Returns
    -------
    bool
        True if the common offset of body, wheel and road is unobservable from these channels,
        so the drift pseudo-measurement must be added (`KalmanTuning`); False if the channels
        see every mode on their own.

    Raises
    ------
    ObservabilityError
        No channel, or a mode of the augmented model other than the common offset that the
        channels (with the pseudo-measurement) cannot see: the estimate would be arbitrary.

    Notes
    -----
    Popov–Belevitch–Hautus test on the continuous augmented pair ``(A_aug, C_aug)``: a mode of
    eigenvalue λ is unobservable iff ``[λI − A_aug; C_aug]`` loses rank. The continuous pair is
    used because the sampled one, ``Aa ≈ I + A Δt``, is nearly rank-deficient at high rates for
    purely numerical reasons. Rows are scaled by the default sensor noise and states by their
    typical magnitudes, so the tolerance compares like with like.
    """
    rows = _channel_rows(channels)
    pseudo = _offset_unobservable(car, rows)
    use = list(rows) + ([OUTPUTS.index("sprung_displacement")] if pseudo else [])
    a_aug, c_aug = _continuous_augmented(car)
    noise = np.array([DEFAULT_SENSOR_NOISE[OUTPUTS[r]] for r in use])
    wheel_hop = math.sqrt(car.tyre_stiffness_n_per_m / car.unsprung_mass_kg)
    # velocities ~ ω·displacement at the wheel-hop frequency; displacements ~ 1 cm
    state_scale = np.array([0.01 * wheel_hop, 0.01 * wheel_hop, 0.01, 0.01, 0.01])
    c_scaled = (c_aug[use] / noise[:, None]) * state_scale
    a_scaled = a_aug * state_scale / state_scale[:, None]
    norm_a = float(np.linalg.norm(a_scaled, 2))
    norm_c = float(np.linalg.norm(c_scaled, 2))
    for lam in np.linalg.eigvals(a_scaled):
        pbh = np.vstack([(lam * np.eye(5) - a_scaled) / max(norm_a, 1.0), c_scaled / norm_c])
        sv = np.linalg.svd(pbh, compute_uv=False)
        if sv[-1] <= _PBH_TOLERANCE * sv[0]:
            kind = (
                "the road offset"
                if abs(lam) < 1e-9 * max(norm_a, 1.0)
                else (f"the mode at {abs(lam) / (2 * math.pi):.3g} Hz")
            )
            raise ObservabilityError(
                f"channels {', '.join(OUTPUTS[r] for r in rows)} cannot determine the road: "
                f"{kind} is unobservable; add a channel (e.g. suspension_travel with "
                "sprung_acceleration and unsprung_acceleration)"
            )
    return pseudo


def _suspension_force_rms(
    car: QuarterCar, speed_m_s: float, dt: float, tuning: KalmanTuning
) -> float:
    """RMS suspension force ``ms σ(z̈s)`` of the nominal model on the prior road, N."""
    lo, hi = tuning.prior_band_per_m
    f_lo = lo * speed_m_s
    f_hi = min(hi * speed_m_s, 0.5 / dt)
    if f_hi <= f_lo:
        return 0.0
    f = np.geomspace(f_lo, f_hi, 2000)
    body_acc = car.frequency_response(f)[:, 2]  # (m/s²) per metre of road
    # temporal one-sided PSD of the road: Gd(f/v)/v = S0 n0² v / f²
    g_t = tuning.road_prior_s0_m3 * N0_PER_M**2 * speed_m_s / f**2
    integrand = np.abs(body_acc) ** 2 * g_t * f  # ∫ g df = ∫ g f d(ln f)
    return car.sprung_mass_kg * math.sqrt(float(np.trapezoid(integrand, np.log(f))))


def augmented_model(
    car: QuarterCar,
    dt: float,
    channels: Sequence[str],
    speed_m_s: float,
    tuning: KalmanTuning | None = None,
    *,
    pseudo: bool | None = None,
) -> AugmentedModel:
    """Build the augmented filter matrices for one sample interval and speed.

    Parameters
    ----------
    car : QuarterCar
        Nominal vehicle.
    dt : float
        Sample interval, s.
    channels : sequence of str
        Measured responses (`OUTPUTS` names), any order; rows follow `OUTPUTS` order.
    speed_m_s : float
        Vehicle speed, m/s (floored at ``tuning.min_speed_m_s``).
    tuning : KalmanTuning, optional
        Default `KalmanTuning()`.
    pseudo : bool, optional
        Add the drift pseudo-measurement; by default when `check_observability` says so.

    Returns
    -------
    AugmentedModel

    Raises
    ------
    ObservabilityError
        As `check_observability`.
    """
    tuning = KalmanTuning() if tuning is None else tuning
    rows = _channel_rows(channels)
    needs_pseudo = check_observability(car, [OUTPUTS[r] for r in rows])
    use_pseudo = needs_pseudo if pseudo is None else pseudo
    v = max(float(speed_m_s), tuning.min_speed_m_s)
    model = discretize(car, dt, hold="zoh")
    _, _, c, d = car.state_space()
    aa = np.eye(5)
    aa[:4, :4] = model.phi
    aa[:4, 4] = model.gamma
    ca_rows = [np.concatenate([c[r], d[r]]) for r in rows]
    noise = [tuning.sensor_noise[OUTPUTS[r]] ** 2 for r in rows]
    names = [OUTPUTS[r] for r in rows]
    s0, n0 = tuning.road_prior_s0_m3, N0_PER_M
    if use_pseudo:
        ca_rows.append(np.array([0.0, 0.0, 1.0, 0.0, 0.0]))
        noise.append(s0 * n0**2 / (2.0 * v * dt * tuning.drift_corner_per_m**2))
        names.append(_PSEUDO)
    sigma_fs = _suspension_force_rms(car, v, dt, tuning)
    ms, mt = car.sprung_mass_kg, car.unsprung_mass_kg
    # the force error acts equal and opposite on body and wheel; as white noise whose power
    # below the wheel-hop frequency f_wh is (ε σ_Fs)², it changes the velocities per sample by a
    # variance (ε σ_Fs / m)² Δt / (2 f_wh)
    b_s = np.array([1.0 / ms, -1.0 / mt, 0.0, 0.0, 0.0])
    per_step = dt / (2.0 * car.modes().wheel_hop_hz)
    qa = (tuning.model_error * sigma_fs) ** 2 * per_step * np.outer(b_s, b_s)
    road_step = 2.0 * math.pi**2 * s0 * n0**2 * v * dt
    if use_pseudo:
        # the paper's zero-order hold: the road holds over the step, its increment enters u only
        road_hold = "zoh"
        qa[4, 4] = road_step
    else:
        # a road linear between samples (the physical, continuous road; what the load simulation
        # assumes): x[k+1] = Ad x[k] + Bd u[k] + Γ₂ (u[k+1] − u[k]), so the increment η also moves
        # the vehicle within the step by Γ₂ η (mostly the wheel velocity: kt/mt · Δt/2 ≈ 5 (m/s)/m
        # at 500 Hz).
        # Without it the wheel accelerometer's direct term kt/mt u[k] runs half a sample ahead of
        # the state, and an absolute zs channel turns that into a body-mode loss (KalmanTuning)
        road_hold = "foh"
        g = np.concatenate([discretize(car, dt, hold="foh").state_shift, [1.0]])
        qa += road_step * np.outer(g, g)
    return AugmentedModel(
        aa=aa,
        ca=np.array(ca_rows),
        qa=qa,
        r=np.diag(noise),
        channels=tuple(names),
        dt=float(dt),
        speed_m_s=v,
        road_hold=road_hold,
    )


@dataclass(frozen=True, eq=False)
class SteadyState:
    """Converged filter of one `AugmentedModel`.

    Attributes
    ----------
    gain : numpy.ndarray, shape (5, m)
        Kalman gain M.
    p_pred : numpy.ndarray, shape (5, 5)
        Prediction covariance ``P[k|k−1]`` (Riccati solution).
    p_filt : numpy.ndarray, shape (5, 5)
        Filtered covariance ``P[k|k] = (I − M Ca) P[k|k−1]``.
    transition : numpy.ndarray, shape (5, 5)
        ``F = (I − M Ca) Aa``: ``x̂[k] = F x̂[k−1] + M y[k]``.
    smoother_gain : numpy.ndarray, shape (5, 5)
        RTS gain ``G = P[k|k] Aaᵀ P[k+1|k]⁻¹``.
    """

    gain: FloatArray
    p_pred: FloatArray
    p_filt: FloatArray
    transition: FloatArray
    smoother_gain: FloatArray


def steady_state(model: AugmentedModel) -> SteadyState:
    """Solve for the steady-state gain of a model.

    Parameters
    ----------
    model : AugmentedModel

    Returns
    -------
    SteadyState

    Raises
    ------
    ObservabilityError
        If the Riccati equation has no stabilising solution (drift left untreated).

    Notes
    -----
    ``P = Aa P Aaᵀ + Qa − Aa P Caᵀ (Ca P Caᵀ + R)⁻¹ Ca P Aaᵀ`` is the dual of the control
    Riccati equation, solved by ``scipy.linalg.solve_discrete_are(Aaᵀ, Caᵀ, Qa, R)``.
    """
    aa, ca = model.aa, model.ca
    try:
        p = scipy.linalg.solve_discrete_are(aa.T, ca.T, model.qa, model.r)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ObservabilityError(
            f"no steady-state gain for channels {', '.join(model.channels)} ({exc})"
        ) from None
    p = 0.5 * (p + p.T)
    innovation = ca @ p @ ca.T + model.r
    gain = np.linalg.solve(innovation, ca @ p).T  # P Caᵀ S⁻¹ (S symmetric)
    i_mc = np.eye(5) - gain @ ca
    p_filt = i_mc @ p
    p_filt = 0.5 * (p_filt + p_filt.T)
    smoother_gain = np.linalg.solve(p, aa @ p_filt).T  # P_f Aaᵀ P⁻¹ (P symmetric)
    return SteadyState(gain, p, p_filt, i_mc @ aa, smoother_gain)


# ------------------------------------------------------------------------------------------
# compiled kernels
# ------------------------------------------------------------------------------------------


@njit
def _steady_filter_kernel(
    transitions: FloatArray,  # (g, 5, 5)
    gains: FloatArray,  # (g, 5, m)
    index: IntArray,  # (n,)
    y: FloatArray,  # (n, m)
    x0: FloatArray,  # (5,)
    out: FloatArray,  # (n, 5)
) -> None:  # pragma: no cover - compiled; exercised through RoadKalmanFilter.run
    # x̂[k] = F x̂[k−1] + M y[k]: the predict and correct steps folded into one fixed recursion
    n, m = y.shape
    x = x0.copy()
    nxt = np.empty(5)
    for k in range(n):
        g = index[k]
        for i in range(5):
            acc = 0.0
            for j in range(5):
                acc += transitions[g, i, j] * x[j]
            for j in range(m):
                acc += gains[g, i, j] * y[k, j]
            nxt[i] = acc
        for i in range(5):
            x[i] = nxt[i]
            out[k, i] = nxt[i]


@njit
def _rts_kernel(
    aa: FloatArray,  # (5, 5)
    smoother_gains: FloatArray,  # (g, 5, 5) or (n, 5, 5) with index = arange(n)
    index: IntArray,
    filtered: FloatArray,  # (n, 5)
    out: FloatArray,  # (n, 5)
) -> None:  # pragma: no cover - compiled; exercised through RoadKalmanFilter.run
    # x̂s[k] = x̂[k|k] + G (x̂s[k+1] − Aa x̂[k|k]), backwards from x̂s[n−1] = x̂[n−1|n−1]
    n = filtered.shape[0]
    diff = np.empty(5)
    for i in range(5):
        out[n - 1, i] = filtered[n - 1, i]
    for k in range(n - 2, -1, -1):
        g = index[k]
        for i in range(5):
            pred = 0.0
            for j in range(5):
                pred += aa[i, j] * filtered[k, j]
            diff[i] = out[k + 1, i] - pred
        for i in range(5):
            acc = filtered[k, i]
            for j in range(5):
                acc += smoother_gains[g, i, j] * diff[j]
            out[k, i] = acc


@njit
def _time_varying_kernel(
    aa: FloatArray,  # (5, 5)
    ca: FloatArray,  # (m, 5)
    qas: FloatArray,  # (g, 5, 5)
    rs: FloatArray,  # (g, m, m)
    index: IntArray,  # (n,)
    y: FloatArray,  # (n, m)
    x0: FloatArray,
    p0: FloatArray,
    out: FloatArray,  # (n, 5)
    smoother_gains: FloatArray,  # (n, 5, 5), or (0, 5, 5) when not wanted
) -> None:  # pragma: no cover - compiled; exercised through RoadKalmanFilter.run
    n = y.shape[0]
    keep = smoother_gains.shape[0] == n
    x = x0.copy()
    p = p0.copy()
    aat = aa.T.copy()
    cat = ca.T.copy()
    for k in range(n):
        g = index[k]
        # (B.7) x̂[k|k−1] = Aa x̂[k−1|k−1];  (B.8) P[k|k−1] = Aa P Aaᵀ + Qa
        xp = aa @ x
        pp = aa @ p @ aat + qas[g]
        if keep and k > 0:
            # RTS gain of step k−1: P[k−1|k−1] Aaᵀ P[k|k−1]⁻¹
            smoother_gains[k - 1] = np.linalg.solve(pp, aa @ p).T
        # (B.11) M = P Caᵀ (Ca P Caᵀ + R)⁻¹
        s = ca @ pp @ cat + rs[g]
        gain = np.linalg.solve(s, ca @ pp).T
        # (B.9) x̂ += M (y − Ca x̂);  (B.10) P −= M Ca P
        x = xp + gain @ (y[k] - ca @ xp)
        p = pp - gain @ ca @ pp
        p = 0.5 * (p + p.T)
        for i in range(5):
            out[k, i] = x[i]
    if keep:
        smoother_gains[n - 1] = np.eye(5)


# ------------------------------------------------------------------------------------------
# reference implementation
# ------------------------------------------------------------------------------------------


def kalman_filter_reference(
    y: npt.ArrayLike,
    model: AugmentedModel,
    *,
    x0: npt.ArrayLike | None = None,
    p0: npt.ArrayLike | None = None,
) -> FloatArray:
    """Run the augmented filter step by step in numpy (the yardstick of the fast paths).

    Parameters
    ----------
    y : array_like, shape (n, m)
        Measurements in the row order of ``model.ca`` (zeros in the pseudo-measurement column).
    model : AugmentedModel
        One model for every sample.
    x0 : array_like, shape (5,), optional
        Initial estimate ``x̂[−1|−1]``; default zero.
    p0 : array_like, shape (5, 5), optional
        Its covariance; default ``Qa`` scaled by 1e4 plus a 1 cm² road and displacement spread.

    Returns
    -------
    numpy.ndarray, shape (n, 5)
        Filtered states ``x̂[k|k] = [żs, żt, zs, zt, u]``.
    """
    yy = np.asarray(y, dtype=np.float64)
    aa, ca, qa, r = model.aa, model.ca, model.qa, model.r
    x = np.zeros(5) if x0 is None else np.array(x0, dtype=np.float64)
    p = default_initial_covariance(model) if p0 is None else np.array(p0, dtype=np.float64)
    out = np.empty((yy.shape[0], 5))
    for k in range(yy.shape[0]):
        x = aa @ x  # (B.7)
        p = aa @ p @ aa.T + qa  # (B.8)
        gain = p @ ca.T @ np.linalg.inv(ca @ p @ ca.T + r)  # (B.11)
        x = x + gain @ (yy[k] - ca @ x)  # (B.9)
        p = p - gain @ ca @ p  # (B.10)
        out[k] = x
    return out


def default_initial_covariance(model: AugmentedModel) -> FloatArray:
    """Return the default ``P[−1|−1]``: 1 cm spread on displacements and road, 0.1 m/s on speeds."""
    return np.diag([0.1**2, 0.1**2, 0.01**2, 0.01**2, 0.01**2]) + model.qa


# ------------------------------------------------------------------------------------------
# scheduled filter
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class KalmanResult:
    """States estimated over a recording.

    Attributes
    ----------
    states : numpy.ndarray, shape (n, 5)
        ``[żs, żt, zs, zt, u]`` per sample (m/s, m/s, m, m, m): filtered, or smoothed if
        ``smoothed``.
    filtered : numpy.ndarray, shape (n, 5)
        The filtered states (the same array as ``states`` when not smoothed).
    smoothed : bool
        Whether the RTS smoother ran.
    channels : tuple of str
        Rows of the measurement model (with the pseudo-measurement if used).
    pseudo : bool
        Whether the drift pseudo-measurement was used.
    speeds_m_s : numpy.ndarray
        Speeds of the gain schedule that were used, m/s.
    """

    states: FloatArray
    filtered: FloatArray
    smoothed: bool
    channels: tuple[str, ...]
    pseudo: bool
    speeds_m_s: FloatArray

    @property
    def road(self) -> FloatArray:
        """Estimated road height under the tyre per sample, m."""
        out: FloatArray = self.states[:, 4]
        return out


class RoadKalmanFilter:
    """The augmented filter of one vehicle, channel set, rate and tuning.

    Parameters
    ----------
    car : QuarterCar
        Nominal vehicle.
    dt : float
        Sample interval, s.
    channels : sequence of str
        Measured responses (`OUTPUTS` names).
    tuning : KalmanTuning, optional
        Default `KalmanTuning()`.

    Raises
    ------
    ObservabilityError
        If the channels cannot determine the road (`check_observability`).
    """

    def __init__(
        self,
        car: QuarterCar,
        dt: float,
        channels: Sequence[str],
        tuning: KalmanTuning | None = None,
    ) -> None:
        self.car = car
        self.dt = float(dt)
        self.tuning = KalmanTuning() if tuning is None else tuning
        rows = _channel_rows(channels)
        self.channels: tuple[str, ...] = tuple(OUTPUTS[r] for r in rows)
        self.pseudo = check_observability(car, self.channels)
        self._models: dict[int, AugmentedModel] = {}
        self._steady: dict[int, SteadyState] = {}

    # speed grid: v_g = v_min · ratio^g
    def grid_index(self, speed_m_s: npt.ArrayLike) -> IntArray:
        """Return the gain-schedule index of each speed (nearest grid speed in log scale)."""
        v = np.maximum(np.asarray(speed_m_s, dtype=np.float64), self.tuning.min_speed_m_s)
        idx = np.rint(
            np.log(v / self.tuning.min_speed_m_s) / math.log(self.tuning.speed_grid_ratio)
        )
        return np.asarray(idx, dtype=np.intp)

    def grid_speed(self, index: int) -> float:
        """Speed of a grid index, m/s."""
        return float(self.tuning.min_speed_m_s * self.tuning.speed_grid_ratio**index)

    def model(self, index: int) -> AugmentedModel:
        """Return the (cached) model of one grid speed."""
        if index not in self._models:
            self._models[index] = augmented_model(
                self.car,
                self.dt,
                self.channels,
                self.grid_speed(index),
                self.tuning,
                pseudo=self.pseudo,
            )
        return self._models[index]

    def steady(self, index: int) -> SteadyState:
        """Return the (cached) steady state of one grid speed."""
        if index not in self._steady:
            self._steady[index] = steady_state(self.model(index))
        return self._steady[index]

    def measurement_matrix(self, responses: Mapping[str, npt.ArrayLike]) -> FloatArray:
        """Stack the responses into ``y`` of shape (n, m), in the rows' order.

        Parameters
        ----------
        responses : Mapping[str, array_like]
            Each channel of the filter, SI units, equal lengths.
        """
        missing = [c for c in self.channels if c not in responses]
        if missing:
            raise ValueError(f"responses lack channel(s) {', '.join(missing)}")
        cols = [np.asarray(responses[c], dtype=np.float64) for c in self.channels]
        n = cols[0].size
        if any(c.shape != (n,) for c in cols):
            raise ValueError("responses must be 1-D arrays of equal length")
        if self.pseudo:
            cols.append(np.zeros(n))  # the pseudo-measurement zs = 0
        return np.ascontiguousarray(np.column_stack(cols))

    def innovations(
        self,
        responses: Mapping[str, npt.ArrayLike],
        speed_m_s: npt.ArrayLike,
        filtered: npt.ArrayLike,
    ) -> tuple[FloatArray, FloatArray]:
        """Innovations of a filtered run and their predicted standard deviations.

        Parameters
        ----------
        responses, speed_m_s
            As given to `run`.
        filtered : array_like, shape (n, 5)
            ``KalmanResult.filtered`` of that run.

        Returns
        -------
        innovations : numpy.ndarray, shape (n, m)
            ``y[k] − Ca Aa x̂[k−1|k−1]`` (B.9's bracket), rows of ``Ca`` as columns.
        std : numpy.ndarray, shape (n, m)
            ``sqrt(diag(Ca P Caᵀ + R))`` of the steady state of each sample's grid speed (the
            time-varying filter converges to it after its start transient).
        """
        y = self.measurement_matrix(responses)
        n = y.shape[0]
        x = np.asarray(filtered, dtype=np.float64)
        speed = np.broadcast_to(np.asarray(speed_m_s, dtype=np.float64), (n,))
        index = self.grid_index(speed)
        used = np.unique(index)
        local = np.searchsorted(used, index)
        first = self.model(int(used[0]))
        # Ca Aa x̂[k−1] as element-wise sums, not a BLAS product: a threaded matmul may round
        # differently from one process to the next, and the whiteness figures are stored
        ca_aa = first.ca @ first.aa
        prev = np.vstack([np.zeros((1, 5)), x[:-1]])
        innovations = y.copy()
        for i in range(ca_aa.shape[0]):
            for j in range(5):
                innovations[:, i] -= ca_aa[i, j] * prev[:, j]
        stds = []
        for g in used:
            mdl, ss = self.model(int(g)), self.steady(int(g))
            stds.append(np.sqrt(np.diag(mdl.ca @ ss.p_pred @ mdl.ca.T + mdl.r)))
        return innovations, np.stack(stds)[local]

    def run(
        self,
        responses: Mapping[str, npt.ArrayLike],
        speed_m_s: npt.ArrayLike,
        *,
        smoother: bool = False,
        time_varying: bool = False,
    ) -> KalmanResult:
        """Estimate the states over a recording sampled every ``dt``.

        Parameters
        ----------
        responses : Mapping[str, array_like]
            The filter's channels, SI units, shape (n,) each, means removed.
        speed_m_s : array_like, shape (n,) or scalar
            Speed per sample (smoothed), m/s; it schedules S, Q and the drift term.
        smoother : bool
            Also run the RTS smoother backwards.
        time_varying : bool
            Propagate P step by step (B.8, B.10) instead of using the steady-state gain.

        Returns
        -------
        KalmanResult
        """
        y = self.measurement_matrix(responses)
        n = y.shape[0]
        speed = np.broadcast_to(np.asarray(speed_m_s, dtype=np.float64), (n,))
        index = self.grid_index(speed)
        used = np.unique(index)
        # compact the table to the speeds present
        local = np.searchsorted(used, index).astype(np.intp)
        out = np.empty((n, 5))
        x0 = np.zeros(5)
        if time_varying:
            models = [self.model(int(g)) for g in used]
            qas = np.ascontiguousarray(np.stack([mdl.qa for mdl in models]))
            rs = np.ascontiguousarray(np.stack([mdl.r for mdl in models]))
            first = models[int(local[0])]
            gains_store = np.empty((n if smoother else 0, 5, 5))
            _time_varying_kernel(
                first.aa,
                first.ca,
                qas,
                rs,
                local,
                y,
                x0,
                default_initial_covariance(first),
                out,
                gains_store,
            )
            filtered = out
            if smoother:
                smoothed = np.empty_like(filtered)
                _rts_kernel(first.aa, gains_store, np.arange(n, dtype=np.intp), filtered, smoothed)
        else:
            steadies = [self.steady(int(g)) for g in used]
            transitions = np.ascontiguousarray(np.stack([s.transition for s in steadies]))
            gains = np.ascontiguousarray(np.stack([s.gain for s in steadies]))
            _steady_filter_kernel(transitions, gains, local, y, x0, out)
            filtered = out
            if smoother:
                smoothed = np.empty_like(filtered)
                sgains = np.ascontiguousarray(np.stack([s.smoother_gain for s in steadies]))
                _rts_kernel(self.model(int(used[0])).aa, sgains, local, filtered, smoothed)
        return KalmanResult(
            states=smoothed if smoother else filtered,
            filtered=filtered,
            smoothed=smoother,
            channels=self.model(int(used[0])).channels,
            pseudo=self.pseudo,
            speeds_m_s=np.array([self.grid_speed(int(g)) for g in used]),
        )
