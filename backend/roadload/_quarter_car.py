"""Two-degree-of-freedom quarter car: parameters, state space, discretisation and simulation.

The model is the one of the paper's Appendix A (METHOD.md §4): a sprung mass on a spring and a
damper, an unsprung mass on a point-contact tyre spring, driven by the road height under the tyre.

State ``x = [żs, żt, zs, zt]`` (m/s, m/s, m, m), input ``u`` = road height under the tyre (m),
outputs ``y = [zs − zt, zs, z̈s, z̈t]`` (suspension travel m, body displacement m, body acceleration
m/s², wheel acceleration m/s²), named by `OUTPUTS`, and two load outputs named by `FORCE_OUTPUTS`:
the dynamic tyre force ``kt (u − zt)`` and the dynamic suspension force on the body
``ks (zt − zs) + cs (żt − żs)`` (N; `ALL_OUTPUTS` is the six in this order).

The campaign simulates ~1 500 profiles of 400 000 samples; `simulate_discrete` is that hot path: a
compiled recursion over the samples that computes only the requested outputs.
"""

from __future__ import annotations

import math
import numbers
import types
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Final

import numpy as np
import numpy.typing as npt
import scipy.linalg

from roadload._jit import njit
from roadload._situations import PAYLOADS

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]

OUTPUTS: Final[tuple[str, ...]] = (
    "suspension_travel",
    "sprung_displacement",
    "sprung_acceleration",
    "unsprung_acceleration",
)
"""Output names, in the row order of the C and D matrices."""

FORCE_OUTPUTS: Final[tuple[str, ...]] = ("tyre_force", "suspension_force")
"""Load outputs, in the row order of `QuarterCar.force_matrices` (N).

``tyre_force = kt (u − zt)``: the tyre's push on the wheel, positive up (tyre compressed).
``suspension_force = ks (zt − zs) + cs (żt − żs)``: the spring and damper's push on the body,
positive up (the wheel feels its opposite); by the body's equation of motion it equals ``ms z̈s``.
Both are the dynamic parts: the coordinates are deviations from static equilibrium, so the static
loads ``(ms + mt) g`` and ``ms g`` are not included and a constant road gives zero force.
"""

ALL_OUTPUTS: Final[tuple[str, ...]] = (*OUTPUTS, *FORCE_OUTPUTS)
"""Every output `simulate_discrete` and ``simulate_damage`` know: `OUTPUTS`, then the forces."""

OUTPUT_UNITS: Final[Mapping[str, str]] = types.MappingProxyType(
    {
        "suspension_travel": "m",
        "sprung_displacement": "m",
        "sprung_acceleration": "m/s²",
        "unsprung_acceleration": "m/s²",
        "tyre_force": "N",
        "suspension_force": "N",
    }
)
"""Unit of each output."""

HOLDS: Final[tuple[str, ...]] = ("foh", "zoh")
"""Input holds `discretize` knows: first-order (linear between samples) and zero-order."""

DEFAULT_SPRUNG_MASS_KG: Final[Mapping[str, float]] = types.MappingProxyType(
    {"0%": 380.0, "50%": 420.0, "100%": 460.0}
)
"""Sprung mass per payload, kg (the paper's values, METHOD.md §1)."""

_SCALAR_DEFAULTS: Final[Mapping[str, float]] = types.MappingProxyType(
    {
        "unsprung_mass_kg": 40.0,
        "suspension_stiffness_n_per_m": 22000.0,
        "suspension_damping_ns_per_m": 1500.0,
        "tyre_stiffness_n_per_m": 200000.0,
    }
)
# vehicle.json keys in their documented order
_VEHICLE_KEYS: Final[tuple[str, ...]] = ("sprung_mass_kg", *_SCALAR_DEFAULTS)
_TYRE_FACTOR_KEY: Final[str] = "tyre_stiffness_factor"

# Conditioning above which the block-diagonal (modal) realisation is not trusted and the
# dense recursion is used instead: rounding errors grow like cond × 1e-16, and 1e4 keeps them
# far below the 1e-9 agreement with scipy.signal.dlsim that the tests ask for.
_MAX_MODAL_CONDITION: Final[float] = 1e4


def _positive_number(key: str, value: Any, *, owner: str = "vehicle") -> float:
    """Return ``value`` as a float, or raise a one-line ValueError naming ``key``."""
    # bool is an int subclass: "true" in a JSON file is a mistake, not a stiffness of 1 N/m
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{owner}: {key!r} must be a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number) or number <= 0.0:
        raise ValueError(f"{owner}: {key!r} must be a positive finite number, got {value!r}")
    return number


# ------------------------------------------------------------------------------------------
# Continuous model
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Modes:
    """Natural frequencies and damping ratios of the quarter car's two modes.

    Attributes
    ----------
    body_hz : float
        Undamped natural frequency of the body (sprung-mass) mode, Hz.
    body_damping_ratio : float
        Damping ratio of the body mode (dimensionless; > 1 if overdamped).
    wheel_hop_hz : float
        Undamped natural frequency of the wheel-hop (unsprung-mass) mode, Hz.
    wheel_hop_damping_ratio : float
        Damping ratio of the wheel-hop mode.

    Notes
    -----
    Each mode is a pair of eigenvalues of A, the roots of ``s² + 2ζω s + ω² = 0``:
    ``ω = sqrt(λ₁ λ₂)`` and ``ζ = −(λ₁ + λ₂) / (2ω)``; for a complex pair ``ω = |λ|`` and
    ``ζ = −Re λ / |λ|``. The damped frequency is ``ω sqrt(1 − ζ²)``.
    """

    body_hz: float
    body_damping_ratio: float
    wheel_hop_hz: float
    wheel_hop_damping_ratio: float

    @property
    def body_damped_hz(self) -> float:
        """Damped frequency of the body mode, Hz (0 if overdamped)."""
        return self.body_hz * math.sqrt(max(0.0, 1.0 - self.body_damping_ratio**2))

    @property
    def wheel_hop_damped_hz(self) -> float:
        """Damped frequency of the wheel-hop mode, Hz (0 if overdamped)."""
        return self.wheel_hop_hz * math.sqrt(max(0.0, 1.0 - self.wheel_hop_damping_ratio**2))


@dataclass(frozen=True)
class QuarterCar:
    """Parameters of one quarter car (one payload of one vehicle).

    Attributes
    ----------
    sprung_mass_kg : float
        ms, body mass carried by this corner, kg.
    unsprung_mass_kg : float
        mt, wheel, hub and part of the suspension, kg.
    suspension_stiffness_n_per_m : float
        ks, suspension spring rate, N/m.
    suspension_damping_ns_per_m : float
        cs, viscous damper rate, N·s/m.
    tyre_stiffness_n_per_m : float
        kt, vertical tyre stiffness (point contact, no tyre damping), N/m.

    Raises
    ------
    ValueError
        If a parameter is not a positive finite number.
    """

    sprung_mass_kg: float
    unsprung_mass_kg: float = 40.0
    suspension_stiffness_n_per_m: float = 22000.0
    suspension_damping_ns_per_m: float = 1500.0
    tyre_stiffness_n_per_m: float = 200000.0

    def __post_init__(self) -> None:
        for name in (
            "sprung_mass_kg",
            "unsprung_mass_kg",
            "suspension_stiffness_n_per_m",
            "suspension_damping_ns_per_m",
            "tyre_stiffness_n_per_m",
        ):
            value = _positive_number(name, getattr(self, name), owner="quarter car")
            object.__setattr__(self, name, value)

    def state_space(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Return the continuous state-space matrices (A, B, C, D).

        Returns
        -------
        A : numpy.ndarray, shape (4, 4)
            State matrix, 1/s and 1/s² entries.
        B : numpy.ndarray, shape (4, 1)
            Input matrix (road height, m).
        C : numpy.ndarray, shape (4, 4)
            Output matrix, rows in `OUTPUTS` order.
        D : numpy.ndarray, shape (4, 1)
            Feed-through: only the wheel acceleration sees the road directly (kt/mt).

        Notes
        -----
        With ``x = [żs, żt, zs, zt]``::

            ms z̈s = −cs (żs − żt) − ks (zs − zt)
            mt z̈t =  cs (żs − żt) + ks (zs − zt) − kt (zt − u)

        so ``ẋ = A x + B u`` and ``y = C x + D u`` with the last two rows of C equal to the first
        two rows of A (the accelerations are state derivatives).
        """
        ms = self.sprung_mass_kg
        mt = self.unsprung_mass_kg
        ks = self.suspension_stiffness_n_per_m
        cs = self.suspension_damping_ns_per_m
        kt = self.tyre_stiffness_n_per_m
        a = np.array(
            [
                [-cs / ms, cs / ms, -ks / ms, ks / ms],
                [cs / mt, -cs / mt, ks / mt, -(ks + kt) / mt],
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
            ]
        )
        b = np.array([[0.0], [kt / mt], [0.0], [0.0]])
        c = np.array([[0.0, 0.0, 1.0, -1.0], [0.0, 0.0, 1.0, 0.0], a[0], a[1]])
        d = np.array([[0.0], [0.0], [0.0], [kt / mt]])
        return a, b, c, d

    def force_matrices(self) -> tuple[FloatArray, FloatArray]:
        """Return the output rows of the load outputs, ``y = C_f x + D_f u``.

        Returns
        -------
        C_f : numpy.ndarray, shape (2, 4)
            Rows in `FORCE_OUTPUTS` order, on the state ``x = [żs, żt, zs, zt]``: N·s/m and N/m.
        D_f : numpy.ndarray, shape (2, 1)
            Feed-through of the road height, N/m: kt for the tyre force, 0 for the suspension.

        Notes
        -----
        ``tyre_force = kt (u − zt)`` and ``suspension_force = ks (zt − zs) + cs (żt − żs)``, the
        force of the spring and damper on the body, positive up: the body's equation
        ``ms z̈s = −cs (żs − żt) − ks (zs − zt)`` (see `state_space`) makes it ``ms z̈s``, and the
        wheel's makes the tyre force ``ms z̈s + mt z̈t``. Written from the parameters directly,
        not as masses times the acceleration rows, so that no division by a mass rounds them.
        """
        ks = self.suspension_stiffness_n_per_m
        cs = self.suspension_damping_ns_per_m
        kt = self.tyre_stiffness_n_per_m
        c = np.array([[0.0, 0.0, 0.0, -kt], [-cs, cs, -ks, ks]])
        d = np.array([[kt], [0.0]])
        return c, d

    def frequency_response(
        self, f_hz: npt.ArrayLike, *, outputs: Sequence[str] = OUTPUTS
    ) -> ComplexArray:
        """Return the continuous frequency response of outputs to the road height.

        Parameters
        ----------
        f_hz : array_like, shape (n,)
            Frequencies, Hz (a scalar counts as one frequency).
        outputs : sequence of str
            Names from `ALL_OUTPUTS`, in the column order wanted (default the four `OUTPUTS`).

        Returns
        -------
        numpy.ndarray of complex128, shape (n, len(outputs))
            ``H(j2πf)`` per output: m/m for the displacements, (m/s²)/m for the accelerations,
            N/m for the forces.

        Notes
        -----
        ``H(s) = C (sI − A)⁻¹ B + D`` evaluated at ``s = j 2π f``.
        """
        rows = _output_rows(outputs)
        f = np.atleast_1d(np.asarray(f_hz, dtype=np.float64))
        if f.ndim != 1 or not np.all(np.isfinite(f)):
            raise ValueError("frequencies must be a finite 1-D array, Hz")
        a, b, c, d = self.state_space()
        s = 2j * np.pi * f
        resolvent = s[:, None, None] * np.eye(4) - a  # (n, 4, 4)
        rhs = np.broadcast_to(b.astype(np.complex128), (f.size, 4, 1))
        x = np.linalg.solve(resolvent, rhs)  # (n, 4, 1)
        h = (c @ x)[:, :, 0] + d[:, 0]
        if any(r >= len(OUTPUTS) for r in rows):
            cf, df = self.force_matrices()
            h = np.concatenate([h, (cf @ x)[:, :, 0] + df[:, 0]], axis=1)
        return np.asarray(h[:, rows], dtype=np.complex128)

    def modes(self) -> Modes:
        """Return the natural frequencies and damping ratios of the body and wheel-hop modes.

        Returns
        -------
        Modes
            See `Modes` for the definitions.
        """
        a = self.state_space()[0]
        eig = np.linalg.eigvals(a)
        # Keep conjugate pairs together; real roots (an overdamped mode) pair among themselves,
        # slowest with slowest. The mode of lower natural frequency is called the body mode.
        upper = eig[eig.imag > 1e-9 * np.abs(eig)]
        real = np.sort(eig[np.abs(eig.imag) <= 1e-9 * np.abs(eig)].real)[::-1]
        quadratics = [(lam, np.conj(lam)) for lam in upper]
        quadratics += [(real[i], real[i + 1]) for i in range(0, real.size - 1, 2)]
        pairs = []
        for lam1, lam2 in quadratics:
            omega = math.sqrt(abs((lam1 * lam2).real))
            zeta = -float((lam1 + lam2).real) / (2.0 * omega)
            pairs.append((omega / (2.0 * math.pi), zeta))
        pairs.sort()
        (f_body, z_body), (f_wheel, z_wheel) = pairs
        return Modes(f_body, z_body, f_wheel, z_wheel)


@dataclass(frozen=True)
class Vehicle:
    """A vehicle as stored in ``vehicle.json``: one quarter car per payload.

    Attributes
    ----------
    sprung_mass_kg : Mapping[str, float]
        Sprung mass per payload label ``"0%"``, ``"50%"``, ``"100%"``, kg (all three required).
    unsprung_mass_kg, suspension_stiffness_n_per_m, suspension_damping_ns_per_m,
    tyre_stiffness_n_per_m : float
        As in `QuarterCar`; shared by the payloads (payload changes only the sprung mass).

    Raises
    ------
    ValueError
        If a payload is missing or unknown, or a value is not a positive finite number.
    """

    sprung_mass_kg: Mapping[str, float]
    unsprung_mass_kg: float = 40.0
    suspension_stiffness_n_per_m: float = 22000.0
    suspension_damping_ns_per_m: float = 1500.0
    tyre_stiffness_n_per_m: float = 200000.0

    def __post_init__(self) -> None:
        masses = self.sprung_mass_kg
        if not isinstance(masses, Mapping):
            raise ValueError(
                "vehicle: 'sprung_mass_kg' must map payload labels "
                f"({', '.join(PAYLOADS)}) to masses, got {masses!r}"
            )
        for label in masses:
            if label not in PAYLOADS:
                raise ValueError(
                    f"vehicle: unknown payload {label!r} in 'sprung_mass_kg' "
                    f"(expected {', '.join(PAYLOADS)})"
                )
        missing = [p for p in PAYLOADS if p not in masses]
        if missing:
            raise ValueError(f"vehicle: 'sprung_mass_kg' lacks payload(s) {', '.join(missing)}")
        frozen = {p: _positive_number(f"sprung_mass_kg[{p!r}]", masses[p]) for p in PAYLOADS}
        # a read-only view keeps the frozen dataclass really immutable
        object.__setattr__(self, "sprung_mass_kg", types.MappingProxyType(frozen))
        for name in _SCALAR_DEFAULTS:
            object.__setattr__(self, name, _positive_number(name, getattr(self, name)))

    def __hash__(self) -> int:
        # MappingProxyType is not hashable; hash its items so vehicles can key caches
        return hash(
            (
                tuple(self.sprung_mass_kg.items()),
                self.unsprung_mass_kg,
                self.suspension_stiffness_n_per_m,
                self.suspension_damping_ns_per_m,
                self.tyre_stiffness_n_per_m,
            )
        )

    def __reduce__(self) -> tuple[Any, tuple[dict[str, Any]]]:
        # A read-only mapping proxy cannot be pickled; process pools and task queues send
        # vehicles by value, so rebuild from the vehicle.json form.
        return (Vehicle.from_dict, (self.to_dict(),))

    def quarter_car(self, payload: str) -> QuarterCar:
        """Return the quarter car of one payload.

        Parameters
        ----------
        payload : str
            ``"0%"``, ``"50%"`` or ``"100%"``.

        Returns
        -------
        QuarterCar
            Same unsprung mass, stiffnesses and damping for every payload; only ms differs.
        """
        if payload not in self.sprung_mass_kg:
            raise ValueError(f"unknown payload {payload!r} (expected {', '.join(PAYLOADS)})")
        return QuarterCar(
            sprung_mass_kg=self.sprung_mass_kg[payload],
            unsprung_mass_kg=self.unsprung_mass_kg,
            suspension_stiffness_n_per_m=self.suspension_stiffness_n_per_m,
            suspension_damping_ns_per_m=self.suspension_damping_ns_per_m,
            tyre_stiffness_n_per_m=self.tyre_stiffness_n_per_m,
        )

    def with_overrides(self, overrides: Mapping[str, Any]) -> Vehicle:
        """Return a copy with some parameters changed (a campaign variant).

        Parameters
        ----------
        overrides : Mapping[str, Any]
            Values by ``vehicle.json`` key; ``"sprung_mass_kg"`` takes a mapping of some or all
            payloads. ``"tyre_stiffness_factor"`` multiplies kt (applied after a
            ``"tyre_stiffness_n_per_m"`` given in the same call), e.g. 1.25 for the paper's
            stiffer-tyre study.

        Returns
        -------
        Vehicle

        Raises
        ------
        ValueError
            On an unknown key (named in the message) or an invalid value.
        """
        if not isinstance(overrides, Mapping):
            raise ValueError(f"vehicle overrides must be a mapping, got {overrides!r}")
        for key in overrides:
            if key not in _VEHICLE_KEYS and key != _TYRE_FACTOR_KEY:
                raise ValueError(
                    f"vehicle overrides: unknown key {key!r} "
                    f"(expected {', '.join((*_VEHICLE_KEYS, _TYRE_FACTOR_KEY))})"
                )
        data = self.to_dict()
        for key, value in overrides.items():
            if key == "sprung_mass_kg":
                if not isinstance(value, Mapping):
                    raise ValueError(
                        "vehicle overrides: 'sprung_mass_kg' must map payload labels to masses, "
                        f"got {value!r}"
                    )
                data["sprung_mass_kg"] = {**data["sprung_mass_kg"], **value}
            elif key != _TYRE_FACTOR_KEY:
                data[key] = value
        vehicle = Vehicle.from_dict(data)
        if _TYRE_FACTOR_KEY in overrides:
            factor = _positive_number(_TYRE_FACTOR_KEY, overrides[_TYRE_FACTOR_KEY])
            data = vehicle.to_dict()
            data["tyre_stiffness_n_per_m"] = vehicle.tyre_stiffness_n_per_m * factor
            vehicle = Vehicle.from_dict(data)
        return vehicle

    def to_dict(self) -> dict[str, Any]:
        """Return the ``vehicle.json`` content (plain dict, floats)."""
        return {
            "sprung_mass_kg": dict(self.sprung_mass_kg),
            "unsprung_mass_kg": self.unsprung_mass_kg,
            "suspension_stiffness_n_per_m": self.suspension_stiffness_n_per_m,
            "suspension_damping_ns_per_m": self.suspension_damping_ns_per_m,
            "tyre_stiffness_n_per_m": self.tyre_stiffness_n_per_m,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Vehicle:
        """Build a vehicle from ``vehicle.json`` content.

        Parameters
        ----------
        data : Mapping[str, Any]
            Keys of `to_dict`. Missing keys (and missing payloads of ``"sprung_mass_kg"``) take
            the documented defaults.

        Returns
        -------
        Vehicle

        Raises
        ------
        ValueError
            One line naming the key, for an unknown key or payload, a non-number, or a
            non-positive or non-finite value.
        """
        if not isinstance(data, Mapping):
            raise ValueError(f"vehicle: expected a JSON object, got {type(data).__name__}")
        for key in data:
            if key not in _VEHICLE_KEYS:
                raise ValueError(
                    f"vehicle: unknown key {key!r} (expected {', '.join(_VEHICLE_KEYS)})"
                )
        masses_in = data.get("sprung_mass_kg", {})
        if not isinstance(masses_in, Mapping):
            raise ValueError(
                f"vehicle: 'sprung_mass_kg' must map payload labels to masses, got {masses_in!r}"
            )
        for label in masses_in:
            if label not in PAYLOADS:
                raise ValueError(
                    f"vehicle: unknown key 'sprung_mass_kg.{label}' "
                    f"(payloads are {', '.join(PAYLOADS)})"
                )
        masses = {**DEFAULT_SPRUNG_MASS_KG, **masses_in}
        scalars = {k: data.get(k, default) for k, default in _SCALAR_DEFAULTS.items()}
        return cls(sprung_mass_kg=masses, **scalars)


DEFAULT_VEHICLE: Final[Vehicle] = Vehicle(sprung_mass_kg=DEFAULT_SPRUNG_MASS_KG)
"""The documented default vehicle (METHOD.md §4); the paper gives only the sprung masses."""


# ------------------------------------------------------------------------------------------
# Discrete model
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _ModalForm:
    """Block-diagonal realisation ``ξ = T ζ`` of a discrete model (two decoupled 2×2 blocks)."""

    blocks: FloatArray  # (2, 2, 2): ζ[0:2] and ζ[2:4] update independently
    beta: FloatArray  # (4,): T⁻¹ γ
    t: FloatArray  # (4, 4): ξ = T ζ
    t_inv: FloatArray  # (4, 4)


def _readonly(a: npt.ArrayLike) -> FloatArray:
    out = np.array(a, dtype=np.float64, order="C")
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class DiscreteModel:
    """Sampled quarter car ``ξ[k+1] = Φ ξ[k] + Γ u[k]``, ``y[k] = C ξ[k] + D u[k]``.

    Attributes
    ----------
    phi : numpy.ndarray, shape (4, 4)
        State transition Φ over one sample.
    gamma : numpy.ndarray, shape (4,)
        Input vector Γ (per metre of road height).
    c : numpy.ndarray, shape (4, 4)
        Output matrix, rows in `OUTPUTS` order.
    d : numpy.ndarray, shape (4,)
        Feed-through of ``u[k]`` to each output.
    dt : float
        Sample interval, s.
    hold : str
        ``"foh"`` or ``"zoh"``, the input reconstruction the matrices are exact for.
    state_shift : numpy.ndarray, shape (4,)
        Γ₂ of the FOH state change: the physical state is ``x[k] = ξ[k] + state_shift · u[k]``.
        Zero for ZOH, whose ξ is x itself.
    force_c : numpy.ndarray, shape (2, 4), optional
        Output rows of the `FORCE_OUTPUTS` on ξ (the continuous ``C_f``, N·s/m and N/m).
    force_d : numpy.ndarray, shape (2,), optional
        Their feed-through of ``u[k]``, N/m (``D_f + C_f Γ₂`` for FOH). `discretize` sets both;
        a model built without them has only the four `OUTPUTS`.

    Notes
    -----
    Arrays are read-only. Two models compare equal only if they are the same object.
    """

    phi: FloatArray
    gamma: FloatArray
    c: FloatArray
    d: FloatArray
    dt: float
    hold: str
    state_shift: FloatArray = field(default_factory=lambda: np.zeros(4))
    force_c: FloatArray | None = None
    force_d: FloatArray | None = None

    def __post_init__(self) -> None:
        shapes = {"phi": (4, 4), "gamma": (4,), "c": (4, 4), "d": (4,), "state_shift": (4,)}
        if (self.force_c is None) != (self.force_d is None):
            raise ValueError("discrete model: give both force_c and force_d, or neither")
        if self.force_c is not None:
            shapes.update(force_c=(len(FORCE_OUTPUTS), 4), force_d=(len(FORCE_OUTPUTS),))
        for name, shape in shapes.items():
            value = _readonly(getattr(self, name))
            if value.shape != shape or not np.all(np.isfinite(value)):
                raise ValueError(f"discrete model: {name} must be a finite array of shape {shape}")
            object.__setattr__(self, name, value)
        object.__setattr__(self, "dt", _positive_number("dt", self.dt, owner="discrete model"))
        if self.hold not in HOLDS:
            raise ValueError(f"unknown hold {self.hold!r} (expected one of {', '.join(HOLDS)})")

    def equilibrium_state(self, u0: float) -> FloatArray:
        """Return the state (in this model's ξ coordinates) at rest on a constant road ``u0``.

        Parameters
        ----------
        u0 : float
            Road height, m.

        Returns
        -------
        numpy.ndarray, shape (4,)
            ``ξ* = (I − Φ)⁻¹ Γ u0``, the fixed point of the recursion. For a model of
            `discretize` it is ``[0, 0, u0, u0] − state_shift · u0``: both masses at the road
            height with springs at their static length, expressed in ξ coordinates.
        """
        unit = np.linalg.solve(np.eye(4) - self.phi, self.gamma)
        return np.asarray(unit * float(u0), dtype=np.float64)

    def dc_gain(self) -> FloatArray:
        """Return the steady-state output per metre of constant road height, shape (4,).

        For a quarter car it is ``[0, 1, 0, 0]`` up to rounding: a constant road only lifts the
        body.
        """
        return self._dc_gain.copy()

    @cached_property
    def _dc_gain(self) -> FloatArray:
        return _readonly(self.c @ self.equilibrium_state(1.0) + self.d)

    @cached_property
    def _force_dc_gain(self) -> FloatArray:
        if self.force_c is None or self.force_d is None:
            raise ValueError("this discrete model has no force rows (build it with discretize)")
        return _readonly(self.force_c @ self.equilibrium_state(1.0) + self.force_d)

    def output_matrices(
        self, outputs: Sequence[str] = OUTPUTS
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return the output rows, feed-throughs and steady-state gains of some outputs.

        Parameters
        ----------
        outputs : sequence of str
            Names from `ALL_OUTPUTS`, in the order wanted.

        Returns
        -------
        c : numpy.ndarray, shape (m, 4)
            Rows of ``y = c ξ + d u`` (rows of `c` and `force_c`, copied exactly).
        d : numpy.ndarray, shape (m,)
            Feed-throughs, output unit per metre.
        dc_gain : numpy.ndarray, shape (m,)
            Steady output per metre of constant road (see `dc_gain`).

        Raises
        ------
        ValueError
            Unknown or duplicate names, or a force asked of a model built without force rows.
        """
        return _output_matrices(self, _output_rows(outputs))

    def frequency_response(
        self, f_hz: npt.ArrayLike, *, outputs: Sequence[str] = OUTPUTS
    ) -> ComplexArray:
        """Return the frequency response of the sampled model, shape (n, len(outputs)).

        ``H_d = C (zI − Φ)⁻¹ Γ + D`` at ``z = exp(j 2π f dt)``: the exact steady-state gain and
        phase of each output for a sampled sinusoidal road of frequency f (Hz). ``outputs`` are
        names from `ALL_OUTPUTS` (default the four `OUTPUTS`; the forces in N/m).
        """
        rows = _output_rows(outputs)
        f = np.atleast_1d(np.asarray(f_hz, dtype=np.float64))
        if f.ndim != 1 or not np.all(np.isfinite(f)):
            raise ValueError("frequencies must be a finite 1-D array, Hz")
        z = np.exp(2j * np.pi * f * self.dt)
        resolvent = z[:, None, None] * np.eye(4) - self.phi
        rhs = np.broadcast_to(self.gamma.astype(np.complex128)[:, None], (f.size, 4, 1))
        x = np.linalg.solve(resolvent, rhs)
        h = (self.c @ x)[:, :, 0] + self.d
        if any(r >= len(OUTPUTS) for r in rows):
            cf, df, _ = _output_matrices(self, list(range(len(OUTPUTS), len(ALL_OUTPUTS))))
            h = np.concatenate([h, (cf @ x)[:, :, 0] + df], axis=1)
        return np.asarray(h[:, rows], dtype=np.complex128)

    @cached_property
    def _modal(self) -> _ModalForm | None:
        """Block-diagonal realisation used by the fast kernel, or None if ill-conditioned."""
        return _block_diagonalise(self.phi, self.gamma)


def _block_diagonalise(phi: FloatArray, gamma: FloatArray) -> _ModalForm | None:
    """Split Φ into two decoupled 2×2 blocks by a well-conditioned similarity, if possible.

    Notes
    -----
    An ordered real Schur form ``Φ = Z [[T11, T12], [0, T22]] Zᵀ`` puts the two eigenvalues of
    largest modulus (one mode: a conjugate pair, or two real roots) in T11. The Sylvester
    solution of ``T11 X − X T22 = −T12`` removes the coupling: with ``S = [[I, X], [0, I]]``,
    ``S⁻¹ T S = diag(T11, T22)``. Then ``T = Z S``. The recursion in these coordinates needs 12
    multiplications per sample instead of 16 and no longer couples the modes.
    """
    moduli = np.sort(np.abs(np.linalg.eigvals(phi)))[::-1]
    gap = moduli[1] - moduli[2]
    if not gap > 1e-9 * max(moduli[1], 1e-300):
        return None  # both modes decay alike: no ordering separates them cleanly
    threshold = 0.5 * (moduli[1] + moduli[2])

    def _select(re: float, im: float) -> bool:
        return bool(math.hypot(re, im) > threshold)

    t_schur, z, sdim = scipy.linalg.schur(phi, output="real", sort=_select)
    if sdim != 2:
        return None
    t11, t12, t22 = t_schur[:2, :2], t_schur[:2, 2:], t_schur[2:, 2:]
    try:
        x = scipy.linalg.solve_sylvester(t11, -t22, -t12)
    except (np.linalg.LinAlgError, ValueError):
        return None
    s = np.eye(4)
    s[:2, 2:] = x
    t = z @ s
    if not np.all(np.isfinite(t)) or np.linalg.cond(t) > _MAX_MODAL_CONDITION:
        return None
    t_inv = np.linalg.inv(t)
    blocks = np.empty((2, 2, 2))
    blocks[0] = t11
    blocks[1] = t22
    return _ModalForm(
        blocks=_readonly(blocks),
        beta=_readonly(t_inv @ gamma),
        t=_readonly(t),
        t_inv=_readonly(t_inv),
    )


def discretize(car: QuarterCar, dt: float, *, hold: str = "foh") -> DiscreteModel:
    """Sample the quarter car at interval ``dt``.

    Parameters
    ----------
    car : QuarterCar
    dt : float
        Sample interval, s; ``Δx / v`` for a profile of step Δx (m) driven at v (m/s).
    hold : {"foh", "zoh"}
        Input between samples: ``"foh"`` linear (the road profile's own interpolation; default),
        ``"zoh"`` held constant (the paper's Appendix B form, kept for the Kalman filter).

    Returns
    -------
    DiscreteModel

    Notes
    -----
    First-order hold. Exponentiate the block matrix (n = 4 states, one input)::

        exp([[A, B, 0], [0, 0, 1/Δt], [0, 0, 0]] Δt) = [[Φ, Γ₁, Γ₂], [0, 1, 1], [0, 0, 1]]

    which is exact for ``u`` linear between samples:
    ``x[k+1] = Φ x[k] + (Γ₁ − Γ₂) u[k] + Γ₂ u[k+1]``. The state change ``ξ = x − Γ₂ u``
    removes the dependence on ``u[k+1]``: ``Γ = Γ₁ + (Φ − I) Γ₂``, ``C`` unchanged and
    ``D_d = D + C Γ₂`` — the form of ``scipy.signal.cont2discrete(method='foh')``.

    Zero-order hold. ``Φ = e^(AΔt)``, ``Γ = (Φ − I) A⁻¹ B`` (evaluated through the block
    exponential ``exp([[A, B], [0, 0]] Δt)``, which is the same and needs no inverse),
    ``C``, ``D`` unchanged.

    The force rows (`QuarterCar.force_matrices`) are output rows like the others: ``C_f``
    unchanged, ``D_f + C_f Γ₂`` for FOH, ``D_f`` for ZOH.
    """
    dt = _positive_number("dt", dt, owner="discretize")
    if hold not in HOLDS:
        raise ValueError(f"unknown hold {hold!r} (expected one of {', '.join(HOLDS)})")
    a, b, c, d = car.state_space()
    cf, df = car.force_matrices()
    if hold == "zoh":
        block = np.zeros((5, 5))
        block[:4, :4] = a
        block[:4, 4:] = b
        em = scipy.linalg.expm(block * dt)
        return DiscreteModel(
            phi=em[:4, :4],
            gamma=em[:4, 4],
            c=c,
            d=d[:, 0],
            dt=dt,
            hold="zoh",
            force_c=cf,
            force_d=df[:, 0],
        )
    block = np.zeros((6, 6))
    block[:4, :4] = a
    block[:4, 4:5] = b
    block[4, 5] = 1.0 / dt
    em = scipy.linalg.expm(block * dt)
    phi = em[:4, :4]
    gamma1 = em[:4, 4]
    gamma2 = em[:4, 5]
    return DiscreteModel(
        phi=phi,
        gamma=gamma1 - gamma2 + phi @ gamma2,
        c=c,
        d=d[:, 0] + c @ gamma2,
        dt=dt,
        hold="foh",
        state_shift=gamma2,
        force_c=cf,
        force_d=df[:, 0] + cf @ gamma2,
    )


# ------------------------------------------------------------------------------------------
# Simulation
# ------------------------------------------------------------------------------------------


@njit
def _modal_kernel(
    blocks: FloatArray,
    beta: FloatArray,
    cm: FloatArray,
    dm: FloatArray,
    m: int,
    u: FloatArray,
    u_ref: float,
    y_ref: FloatArray,
    z0: FloatArray,
    out: FloatArray,
) -> bool:  # pragma: no cover - compiled; exercised through simulate_discrete
    # Recursion in block-diagonal coordinates; every coefficient lives in a scalar so it stays
    # in a register. cm, dm, y_ref are padded to 4 rows; only the first m are written. The
    # branches on m are loop-invariant and perfectly predicted.
    n = u.shape[0]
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
    s0 = z0[0]
    s1 = z0[1]
    s2 = z0[2]
    s3 = z0[3]
    finite = True
    for k in range(n):
        uk = u[k] - u_ref
        # NaN fails the comparison too; one flag instead of a separate pass over u
        finite = finite & (abs(uk) < math.inf)
        out[k, 0] = ((c00 * s0 + c01 * s1) + (c02 * s2 + c03 * s3)) + (d0 * uk + y0)
        if m > 1:
            out[k, 1] = ((c10 * s0 + c11 * s1) + (c12 * s2 + c13 * s3)) + (d1 * uk + y1)
        if m > 2:
            out[k, 2] = ((c20 * s0 + c21 * s1) + (c22 * s2 + c23 * s3)) + (d2 * uk + y2)
        if m > 3:
            out[k, 3] = ((c30 * s0 + c31 * s1) + (c32 * s2 + c33 * s3)) + (d3 * uk + y3)
        t0 = a00 * s0 + a01 * s1 + g0 * uk
        t1 = a10 * s0 + a11 * s1 + g1 * uk
        t2 = b00 * s2 + b01 * s3 + g2 * uk
        t3 = b10 * s2 + b11 * s3 + g3 * uk
        s0 = t0
        s1 = t1
        s2 = t2
        s3 = t3
    return finite


@njit
def _dense_kernel(
    phi: FloatArray,
    gamma: FloatArray,
    cm: FloatArray,
    dm: FloatArray,
    m: int,
    u: FloatArray,
    u_ref: float,
    y_ref: FloatArray,
    x0: FloatArray,
    out: FloatArray,
) -> bool:  # pragma: no cover - compiled; exercised through simulate_discrete
    # Same recursion with the full Φ: the fallback when no well-conditioned block-diagonal
    # form exists (a mode pair of equal decay rates), ~30 % slower.
    n = u.shape[0]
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
    s0 = x0[0]
    s1 = x0[1]
    s2 = x0[2]
    s3 = x0[3]
    finite = True
    for k in range(n):
        uk = u[k] - u_ref
        finite = finite & (abs(uk) < math.inf)
        out[k, 0] = ((c00 * s0 + c01 * s1) + (c02 * s2 + c03 * s3)) + (d0 * uk + y0)
        if m > 1:
            out[k, 1] = ((c10 * s0 + c11 * s1) + (c12 * s2 + c13 * s3)) + (d1 * uk + y1)
        if m > 2:
            out[k, 2] = ((c20 * s0 + c21 * s1) + (c22 * s2 + c23 * s3)) + (d2 * uk + y2)
        if m > 3:
            out[k, 3] = ((c30 * s0 + c31 * s1) + (c32 * s2 + c33 * s3)) + (d3 * uk + y3)
        t0 = (p00 * s0 + p01 * s1) + (p02 * s2 + p03 * s3) + g0 * uk
        t1 = (p10 * s0 + p11 * s1) + (p12 * s2 + p13 * s3) + g1 * uk
        t2 = (p20 * s0 + p21 * s1) + (p22 * s2 + p23 * s3) + g2 * uk
        t3 = (p30 * s0 + p31 * s1) + (p32 * s2 + p33 * s3) + g3 * uk
        s0 = t0
        s1 = t1
        s2 = t2
        s3 = t3
    return finite


def _output_rows(outputs: Sequence[str] | str) -> list[int]:
    """Map output names to indices in `ALL_OUTPUTS` (rows of C, then of the force rows)."""
    names = (outputs,) if isinstance(outputs, str) else tuple(outputs)
    if not names:
        raise ValueError(f"no outputs requested (choose from {', '.join(ALL_OUTPUTS)})")
    rows = []
    for name in names:
        if name not in ALL_OUTPUTS:
            raise ValueError(f"unknown output {name!r} (expected one of {', '.join(ALL_OUTPUTS)})")
        rows.append(ALL_OUTPUTS.index(name))
    if len(set(rows)) != len(rows):
        raise ValueError(f"duplicate output names in {list(names)!r}")
    return rows


def _output_matrices(
    model: DiscreteModel, rows: Sequence[int]
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return ``(c, d, dc_gain)`` of the outputs at indices ``rows`` of `ALL_OUTPUTS`.

    The rows of the four `OUTPUTS` are copied from ``model.c``, ``model.d`` and the model's DC
    gain, so a selection of them is exactly what indexing those arrays gives.
    """
    n = len(OUTPUTS)
    if any(r >= n for r in rows) and model.force_c is None:
        wanted = ", ".join(ALL_OUTPUTS[r] for r in rows if r >= n)
        raise ValueError(
            f"output(s) {wanted} need a model from discretize (this one has no force rows)"
        )
    c = np.empty((len(rows), 4))
    d = np.empty(len(rows))
    dc = np.empty(len(rows))
    for i, r in enumerate(rows):
        if r < n:
            c[i], d[i], dc[i] = model.c[r], model.d[r], model._dc_gain[r]
        else:
            assert model.force_c is not None and model.force_d is not None  # checked above
            k = r - n
            c[i], d[i], dc[i] = model.force_c[k], model.force_d[k], model._force_dc_gain[k]
    return c, d, dc


def _kernel_rows(
    model: DiscreteModel, rows: Sequence[int]
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return the kernels' ``(cm, dm, dc_gain)`` for outputs ``rows``, padded to groups of four.

    ``cm`` is in the coordinates the kernel runs in: ``C T`` when the model has its
    block-diagonal form, C otherwise. The recursion kernels compute four outputs at most, so the
    rows come in groups of four, zero-padded, and each group is transformed on its own as a
    (4, 4) product: a selection of at most four outputs gets exactly the matrix it always had,
    and `simulate_discrete` and ``simulate_damage`` get the same one for any selection.
    """
    c, d, dc = _output_matrices(model, rows)
    m = len(rows)
    size = 4 * -(-m // 4)
    cm = np.zeros((size, 4))
    dm = np.zeros(size)
    dcp = np.zeros(size)
    cm[:m] = c
    dm[:m] = d
    dcp[:m] = dc
    modal = model._modal
    if modal is not None:
        for g in range(0, size, 4):
            cm[g : g + 4] = cm[g : g + 4] @ modal.t
    return cm, dm, dcp


def _road_heights(heights: npt.ArrayLike) -> FloatArray:
    u = np.ascontiguousarray(heights, dtype=np.float64)
    if u.ndim != 1:
        raise ValueError(f"road heights must be a 1-D array, got shape {u.shape}")
    if u.size == 0:
        raise ValueError("road heights are empty")
    return u


def simulate_discrete(
    model: DiscreteModel,
    u: npt.ArrayLike,
    *,
    outputs: Sequence[str] = OUTPUTS,
    x0: npt.ArrayLike | None = None,
) -> FloatArray:
    """Run the sampled quarter car over a road (the campaign's fast path).

    Parameters
    ----------
    model : DiscreteModel
        From `discretize`.
    u : array_like, shape (n,)
        Road height under the tyre at each sample, m (finite, non-empty).
    outputs : sequence of str
        Names from `ALL_OUTPUTS`, in the column order wanted; only these are computed (the
        forces need a model from `discretize`).
    x0 : array_like, shape (4,), optional
        Initial state in the model's ξ coordinates. Default: static equilibrium on ``u[0]``
        (see Notes).

    Returns
    -------
    numpy.ndarray, shape (n, len(outputs))
        Outputs per sample, in the units of `OUTPUT_UNITS`.

    Raises
    ------
    ValueError
        Empty or non-finite heights, unknown or duplicate output names, a bad ``x0``.

    Notes
    -----
    ``ξ[k+1] = Φ ξ[k] + Γ u[k]``, ``y[k] = C ξ[k] + D u[k]``, i.e. ``scipy.signal.dlsim`` of
    the same model. The default start is the fixed point ``ξ₀ = (I − Φ)⁻¹ Γ u[0]`` (both masses
    at rest at the first road height). By linearity the recursion then runs on the deviation
    ``u − u[0]`` from a zero state and adds the steady output ``dc_gain · u[0]``: a constant road
    gives outputs that are constant to the last bit, and the state never carries a large mean
    height of the profile.

    The recursion is compiled (numba) and, when Φ has a well-conditioned block-diagonal form
    (always for a quarter car with two distinct modes), runs in those coordinates. It computes
    four outputs at most per run; more are computed four at a time by further runs of the same
    recursion (identical states, so identical outputs).
    """
    rows = _output_rows(outputs)
    uu = _road_heights(u)
    m = len(rows)
    cm, dm, dc = _kernel_rows(model, rows)
    y_ref = np.zeros(dm.size)
    if x0 is None:
        u_ref = float(uu[0])
        if math.isfinite(u_ref):
            y_ref[:m] = dc[:m] * u_ref
        state = np.zeros(4)
    else:
        u_ref = 0.0
        state = np.array(x0, dtype=np.float64).reshape(-1)
        if state.shape != (4,) or not np.all(np.isfinite(state)):
            raise ValueError("x0 must be 4 finite numbers (the model's state coordinates)")
    # Column-major: each output is contiguous, so rainflow reads it without a copy.
    out = np.empty((m, uu.size)).T
    modal = model._modal
    finite = True
    for g in range(0, m, 4):
        # One group (the usual case) passes `out` itself: the kernel signature it always had.
        cols = out if m <= 4 else out[:, g : g + 4]
        k = min(4, m - g)
        cg, dg, yg = cm[g : g + 4], dm[g : g + 4], y_ref[g : g + 4]
        if modal is not None:
            z0 = np.ascontiguousarray(modal.t_inv @ state)
            ok = _modal_kernel(modal.blocks, modal.beta, cg, dg, k, uu, u_ref, yg, z0, cols)
        else:
            ok = _dense_kernel(model.phi, model.gamma, cg, dg, k, uu, u_ref, yg, state, cols)
        finite = finite and ok
    if not finite or not math.isfinite(u_ref):
        first = int(np.flatnonzero(~np.isfinite(uu))[0])
        raise ValueError(f"road heights must be finite: sample {first} is {uu[first]!r}")
    return out


def simulate(
    car: QuarterCar,
    heights: npt.ArrayLike,
    spatial_step_m: float,
    speed_m_s: float,
    *,
    outputs: Sequence[str] = OUTPUTS,
    hold: str = "foh",
) -> FloatArray:
    """Drive the quarter car at constant speed over a road profile.

    Parameters
    ----------
    car : QuarterCar
    heights : array_like, shape (n,)
        Road profile, m, sampled every ``spatial_step_m``.
    spatial_step_m : float
        Δx, m.
    speed_m_s : float
        v, m/s (> 0). The sample interval is ``Δt = Δx / v``.
    outputs : sequence of str
        Names from `ALL_OUTPUTS`.
    hold : {"foh", "zoh"}
        See `discretize`; keep the default first-order hold for load simulation.

    Returns
    -------
    numpy.ndarray, shape (n, len(outputs))
        Outputs at the profile's samples, starting from static equilibrium on ``heights[0]``.

    Raises
    ------
    ValueError
        Non-finite or empty heights, non-positive step or speed, unknown output, bad hold.
    """
    step = _positive_number("spatial_step_m", spatial_step_m, owner="simulate")
    speed = _positive_number("speed_m_s", speed_m_s, owner="simulate")
    model = discretize(car, step / speed, hold=hold)
    return simulate_discrete(model, heights, outputs=outputs)
