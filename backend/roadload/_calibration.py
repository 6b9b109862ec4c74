"""Calibration of the filter's quarter car from the recording itself (issue 16).

The body's equation of motion holds with no road in it::

    ms z̈s = −ks (zs − zt) − cs (żs − żt)      i.e.   z̈s = −(ks/ms) d − (cs/ms) ḋ,  d = zs − zt

so the measured suspension travel ``d`` and body acceleration ``z̈s`` determine the two ratios
``ks/ms`` (1/s²) and ``cs/ms`` (1/s) without the road. `calibrate_vehicle` fits them in the
frequency domain: the frequency response ``H(f) = Z̈s/D = −(ks/ms) − i 2πf (cs/ms)`` over a band
below the wheel hop, with an instrumental variable so that the noise of the travel does not bias it
(errors in variables; no derivative of the noisy travel is ever formed).

What the other ratios of the filter (``mt/ms`` and ``kt/ms``; the filter depends on the car only
through these four ratios) would need, and why they are not calibrated, is in `mass_scan` and
docs/estimation.md: the wheel's equation contains the road, so the mass enters the data only
through the spectral *shape* of the implied road — it rests on the road prior — and on the test
recordings its estimate moves by tens of percent with the analysis band; it is left nominal and
the result says so.

Also here: `innovation_whiteness`, the filter's own check of its model (normalised
autocorrelation and Ljung–Box statistic of the innovations).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from roadload._quarter_car import QuarterCar

__all__ = [
    "CalibratedParameter",
    "CalibrationError",
    "VehicleCalibration",
    "body_mode",
    "calibrate_vehicle",
    "innovation_whiteness",
    "mass_scan",
]

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]

_SEGMENT_S: Final[float] = 4.0
"""Welch segment length, s: 0.25 Hz resolution, several bins across the body mode (≈ 1.1 Hz)."""

_BAND_LOW_HZ: Final[float] = 0.5
"""Lower edge of the body-equation fit, Hz: below it the travel tends to zero (the car follows the
road) and the recording's drift and the mean removal dominate."""

_BAND_HIGH_FRACTION: Final[float] = 0.6
"""Upper edge of the fit as a fraction of the nominal wheel-hop frequency: the travel and body
acceleration stay well above the sensor noise there, and unmodelled wheel-side effects (tyre
damping, the point contact) do not enter the body's equation at any frequency anyway."""

MIN_SEGMENTS: Final[int] = 8
"""Fewest Welch segments (of 4 s, half overlapping) a calibration accepts: ≈ 20 s of recording."""

MAX_RELATIVE_ERROR: Final[float] = 0.05
"""Largest relative standard error of ``ks/ms`` or ``cs/ms`` that is accepted: half the 10 %
the default tuning grants nominal spring and damper data (`KalmanTuning.model_error`); a worse
fit would not improve on the data sheet, so the calibration is refused."""

MIN_R_SQUARED: Final[float] = 0.8
"""Smallest share of the body acceleration's variance in the band that the fitted body equation
must explain; below it the channels are too noisy or do not obey the model (a wrong sign, a
mislabelled channel)."""

_BIN_CORRELATION_FACTOR: Final[float] = math.sqrt(2.0)
"""Standard errors are inflated by √2: neighbouring bins of a Hann-windowed Welch estimate are
correlated, so the bins count as about half as many independent ones."""


class CalibrationError(ValueError):
    """The recording cannot support a calibration (one-line message saying why)."""


@dataclass(frozen=True)
class CalibratedParameter:
    """One vehicle ratio: nominal and (if the data determine it) identified.

    Attributes
    ----------
    name : str
        ``"ks_over_ms"`` (1/s²), ``"cs_over_ms"`` (1/s), ``"mt_over_ms"`` or ``"kt_over_ms"``.
    unit : str
        Unit of the value.
    nominal : float
        Value of the nominal car.
    value : float
        Value used by the calibrated car (the nominal one when not identified).
    standard_error : float or None
        Standard error of ``value``; None when not identified.
    identified : bool
        Whether the recording determined the value.
    source : str
        How it was identified, or why it was left nominal.
    """

    name: str
    unit: str
    nominal: float
    value: float
    standard_error: float | None
    identified: bool
    source: str

    def to_dict(self) -> dict[str, Any]:
        """Return the parameter as JSON values."""
        return {
            "name": self.name,
            "unit": self.unit,
            "nominal": self.nominal,
            "value": self.value,
            "standard_error": self.standard_error,
            "identified": self.identified,
            "source": self.source,
        }


def body_mode(car: QuarterCar) -> dict[str, float]:
    """Body frequency and damping ratio of a car, both ways.

    Parameters
    ----------
    car : QuarterCar

    Returns
    -------
    dict
        ``body_frequency_hz`` = ``sqrt(ks/ms) / 2π`` and ``body_damping_ratio`` =
        ``cs / (2 sqrt(ks ms))``: the body on its suspension with the wheel held, what the body's
        equation determines; ``coupled_body_hz`` and ``coupled_body_damping_ratio``: the body mode
        of the two-mass car (`QuarterCar.modes`), which also depends on ``mt/ms`` and ``kt/ms``.
    """
    ks, cs, ms = (
        car.suspension_stiffness_n_per_m,
        car.suspension_damping_ns_per_m,
        car.sprung_mass_kg,
    )
    modes = car.modes()
    return {
        "body_frequency_hz": math.sqrt(ks / ms) / (2.0 * math.pi),
        "body_damping_ratio": cs / (2.0 * math.sqrt(ks * ms)),
        "coupled_body_hz": modes.body_hz,
        "coupled_body_damping_ratio": modes.body_damping_ratio,
    }


def _car_dict(car: QuarterCar) -> dict[str, float]:
    return {
        "sprung_mass_kg": car.sprung_mass_kg,
        "unsprung_mass_kg": car.unsprung_mass_kg,
        "suspension_stiffness_n_per_m": car.suspension_stiffness_n_per_m,
        "suspension_damping_ns_per_m": car.suspension_damping_ns_per_m,
        "tyre_stiffness_n_per_m": car.tyre_stiffness_n_per_m,
    }


@dataclass(frozen=True)
class VehicleCalibration:
    """A quarter car calibrated from one recording.

    Attributes
    ----------
    nominal : QuarterCar
        The car given (vehicle and payload).
    calibrated : QuarterCar
        The car the filter uses after calibration: ``ks = (ks/ms)^ · ms``, ``cs = (cs/ms)^ · ms``
        with the nominal ``ms``, ``mt`` and ``kt`` (the filter depends only on the ratios, so
        keeping ``ms`` changes nothing but the labels).
    parameters : tuple of CalibratedParameter
        ``ks/ms``, ``cs/ms`` (identified), ``mt/ms``, ``kt/ms`` (left nominal, with the reason).
    r_squared : float
        Share of the body acceleration's variance over the fit band explained by the fitted
        body equation (sensor noise included in the remainder).
    band_hz : tuple of float
        Band of the fit, Hz.
    n_segments : int
        Welch segments averaged.
    n_bins : int
        Frequency bins fitted.
    instrument : str
        Channel used as the instrumental variable, or ``"none"`` (then the travel-noise bias is
        bounded by the spread of the H1 and H2 estimates, see `calibrate_vehicle`).
    eiv_bias_bound : float
        Median relative gap ``|H2/H1| − 1`` over the band: how far a naive least-squares fit of
        either direction could be off because of the noise in the channels.
    mass : Mapping[str, Any]
        The `mass_scan` figures (what the wheel channel says about the mass, and why it is not
        used).
    """

    nominal: QuarterCar
    calibrated: QuarterCar
    parameters: tuple[CalibratedParameter, ...]
    r_squared: float
    band_hz: tuple[float, float]
    n_segments: int
    n_bins: int
    instrument: str
    eiv_bias_bound: float
    mass: Mapping[str, Any]

    def parameter(self, name: str) -> CalibratedParameter:
        """Return one parameter by name (KeyError if unknown)."""
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        """Return the calibration as JSON values (the estimation result's fields)."""
        return {
            "vehicle_nominal": _car_dict(self.nominal),
            "vehicle_calibrated": _car_dict(self.calibrated),
            "parameters": [p.to_dict() for p in self.parameters],
            "body_nominal": body_mode(self.nominal),
            "body_calibrated": body_mode(self.calibrated),
            "fit": {
                "method": "frequency-domain instrumental variable, body equation",
                "r_squared": self.r_squared,
                "band_hz": list(self.band_hz),
                "n_segments": self.n_segments,
                "n_bins": self.n_bins,
                "instrument": self.instrument,
                "eiv_bias_bound": self.eiv_bias_bound,
            },
            "mass": dict(self.mass),
        }


# ------------------------------------------------------------------------------------------
# spectra
# ------------------------------------------------------------------------------------------


def _segment_length(dt: float) -> int:
    n = round(_SEGMENT_S / dt)
    return int(2 ** math.ceil(math.log2(max(n, 16))))


def spectral_matrix(
    y: npt.ArrayLike, dt: float, nperseg: int
) -> tuple[FloatArray, ComplexArray, int]:
    """Welch cross-spectral matrix of several channels.

    Parameters
    ----------
    y : array_like, shape (n, m)
        Channels, SI units.
    dt : float
        Sample interval, s.
    nperseg : int
        Segment length, samples (Hann window, 50 % overlap, each segment's mean removed).

    Returns
    -------
    f : numpy.ndarray, shape (nperseg // 2 + 1,)
        Frequencies, Hz.
    g : numpy.ndarray of complex, shape (nf, m, m)
        ``g[f, i, j] = mean over segments of conj(X_i) X_j`` (unscaled: only ratios are used).
    n_segments : int
    """
    yy = np.asarray(y, dtype=np.float64)
    step = nperseg // 2
    segs = np.lib.stride_tricks.sliding_window_view(yy, nperseg, axis=0)[::step]  # (s, m, p)
    window = np.hanning(nperseg)
    spectra = np.fft.rfft((segs - segs.mean(axis=2, keepdims=True)) * window, axis=2)
    g: ComplexArray = np.einsum("sif,sjf->fij", np.conj(spectra), spectra) / segs.shape[0]
    f = np.asarray(np.fft.rfftfreq(nperseg, dt), dtype=np.float64)
    return f, g, int(segs.shape[0])


# ------------------------------------------------------------------------------------------
# body equation
# ------------------------------------------------------------------------------------------


def _fit_body_equation(
    h: ComplexArray, omega: FloatArray, weight: FloatArray
) -> tuple[float, float, float, float, float]:
    """Weighted fit of ``−H = k + iωc``; returns k, c, their standard errors, reduced χ²."""
    # real part: −Re H = k; imaginary part: −Im H = ω c (independent in the model)
    k = float(np.sum(weight * -h.real) / np.sum(weight))
    c = float(np.sum(weight * omega * -h.imag) / np.sum(weight * omega**2))
    res_re = -h.real - k
    res_im = -h.imag - omega * c
    n = h.size
    chi2 = float(np.sum(weight * (res_re**2 + res_im**2))) / max(2 * n - 2, 1)
    scale = max(chi2, 1.0)
    se_k = math.sqrt(scale / float(np.sum(weight))) * _BIN_CORRELATION_FACTOR
    se_c = math.sqrt(scale / float(np.sum(weight * omega**2))) * _BIN_CORRELATION_FACTOR
    return k, c, se_k, se_c, chi2


def calibrate_vehicle(
    responses: Mapping[str, npt.ArrayLike],
    dt: float,
    car: QuarterCar,
) -> VehicleCalibration:
    """Identify ``ks/ms`` and ``cs/ms`` of the car from its recorded travel and body acceleration.

    Parameters
    ----------
    responses : Mapping[str, array_like]
        Role signals on a uniform time base, SI units (m, m/s²), means removed; must hold
        ``suspension_travel`` and ``sprung_acceleration``. ``unsprung_acceleration`` (or else
        ``sprung_displacement``) serves as the instrumental variable.
    dt : float
        Sample interval, s.
    car : QuarterCar
        The nominal car (vehicle at the given payload).

    Returns
    -------
    VehicleCalibration

    Raises
    ------
    CalibrationError
        Channels missing; a recording shorter than `MIN_SEGMENTS` Welch segments or sampled too
        slowly for the band; a fit that explains less than `MIN_R_SQUARED` of the body
        acceleration; non-physical ratios; a relative standard error above `MAX_RELATIVE_ERROR`.

    Notes
    -----
    Per bin of the band ``[0.5 Hz, 0.6 f_wh]`` the body's frequency response is estimated as
    ``H = G_wa / G_wd`` (cross-spectra with the instrument ``w``, whose noise is independent of
    the travel's and the body accelerometer's, so neither noise biases the ratio: the
    instrumental-variable form of errors in variables). Without an instrument ``H1 = G_da/G_dd``
    is used, which the travel noise biases towards zero; the bias is bounded by the gap to
    ``H2 = G_aa/G_ad`` (biased the other way) and reported as ``eiv_bias_bound``. The weights are
    ``γ²/(1 − γ²)`` of the travel–acceleration coherence γ² (the inverse relative variance of a
    frequency-response estimate); the standard errors are those of the weighted fit scaled by the
    reduced χ² (when above 1) and by √2 for the correlation of neighbouring Welch bins.
    """
    for role in ("suspension_travel", "sprung_acceleration"):
        if role not in responses:
            raise CalibrationError(
                f"calibration needs suspension_travel and sprung_acceleration (missing {role})"
            )
    travel = np.asarray(responses["suspension_travel"], dtype=np.float64)
    accel = np.asarray(responses["sprung_acceleration"], dtype=np.float64)
    instrument = next(
        (r for r in ("unsprung_acceleration", "sprung_displacement") if r in responses), "none"
    )
    cols = [travel, accel]
    if instrument != "none":
        cols.append(np.asarray(responses[instrument], dtype=np.float64))
    y = np.column_stack(cols)
    nperseg = _segment_length(dt)
    n_segments = (y.shape[0] - nperseg) // (nperseg // 2) + 1 if y.shape[0] >= nperseg else 0
    if n_segments < MIN_SEGMENTS:
        raise CalibrationError(
            f"too short to calibrate: {y.shape[0] * dt:.0f} s recorded, at least "
            f"{(MIN_SEGMENTS + 1) * nperseg * dt / 2:.0f} s are needed"
        )
    wheel_hop = car.modes().wheel_hop_hz
    lo, hi = _BAND_LOW_HZ, min(_BAND_HIGH_FRACTION * wheel_hop, 0.4 / dt)
    if hi <= 2.0 * lo:
        raise CalibrationError(f"sampled too slowly to calibrate ({1 / dt:g} Hz)")
    f, g, n_segments = spectral_matrix(y, dt, nperseg)
    band = (f >= lo) & (f <= hi)
    fb, gb = f[band], g[band]
    omega = 2.0 * math.pi * fb
    g_dd, g_aa, g_da = gb[:, 0, 0].real, gb[:, 1, 1].real, gb[:, 0, 1]
    if not (np.all(g_dd > 0.0) and np.all(g_aa > 0.0) and np.all(np.abs(g_da) > 0.0)):
        raise CalibrationError(
            "calibration refused: the travel or the body acceleration has no content in "
            f"{lo:g}-{hi:.2g} Hz"
        )
    coherence = np.abs(g_da) ** 2 / (g_dd * g_aa)
    h1 = g_da / g_dd
    h2 = g_aa / np.conj(g_da)
    eiv = float(np.median(np.abs(h2) / np.abs(h1) - 1.0))
    h = gb[:, 2, 1] / gb[:, 2, 0] if instrument != "none" else h1
    weight = np.clip(coherence, 1e-6, 1.0 - 1e-9)
    weight = weight / (1.0 - weight) * n_segments
    k, c, se_k, se_c, _ = _fit_body_equation(h, omega, weight)
    if k <= 0.0 or c <= 0.0:
        raise CalibrationError(
            f"calibration refused: the body equation fits ks/ms = {k:.3g} 1/s², cs/ms = {c:.3g} "
            "1/s (must be positive; check the channels' signs)"
        )
    model = -(k + 1j * omega * c)
    residual = g_aa - 2.0 * np.real(np.conj(model) * g_da) + np.abs(model) ** 2 * g_dd
    r_squared = 1.0 - float(np.sum(residual) / np.sum(g_aa))
    if r_squared < MIN_R_SQUARED:
        raise CalibrationError(
            f"calibration refused: the body equation explains only {r_squared:.0%} of the body "
            f"acceleration over {lo:g}-{hi:.2g} Hz (needs {MIN_R_SQUARED:.0%}): the channels "
            "are too noisy or do not obey the model"
        )
    rel_k, rel_c = se_k / k, se_c / c
    if max(rel_k, rel_c) > MAX_RELATIVE_ERROR:
        raise CalibrationError(
            f"calibration refused: standard errors ks/ms ±{rel_k:.1%}, cs/ms ±{rel_c:.1%} "
            f"exceed {MAX_RELATIVE_ERROR:.0%} (record too short or too smooth for its noise)"
        )
    ms = car.sprung_mass_kg
    shared = (f, g) if instrument == "unsprung_acceleration" else None  # same three columns
    mass = mass_scan(responses, dt, car, k, c, spectra=shared)
    calibrated = QuarterCar(
        sprung_mass_kg=ms,
        unsprung_mass_kg=car.unsprung_mass_kg,
        suspension_stiffness_n_per_m=k * ms,
        suspension_damping_ns_per_m=c * ms,
        tyre_stiffness_n_per_m=car.tyre_stiffness_n_per_m,
    )
    source = (
        f"body equation, {instrument} as instrument"
        if instrument != "none"
        else ("body equation, H1 (no instrument channel)")
    )
    reason = str(mass.get("reason", "not identifiable from these channels"))
    params = (
        CalibratedParameter(
            "ks_over_ms", "1/s^2", car.suspension_stiffness_n_per_m / ms, k, se_k, True, source
        ),
        CalibratedParameter(
            "cs_over_ms", "1/s", car.suspension_damping_ns_per_m / ms, c, se_c, True, source
        ),
        CalibratedParameter(
            "mt_over_ms",
            "1",
            car.unsprung_mass_kg / ms,
            car.unsprung_mass_kg / ms,
            None,
            False,
            "left nominal: " + reason,
        ),
        CalibratedParameter(
            "kt_over_ms",
            "1/s^2",
            car.tyre_stiffness_n_per_m / ms,
            car.tyre_stiffness_n_per_m / ms,
            None,
            False,
            "left nominal: " + reason,
        ),
    )
    return VehicleCalibration(
        nominal=car,
        calibrated=calibrated,
        parameters=params,
        r_squared=r_squared,
        band_hz=(lo, float(hi)),
        n_segments=n_segments,
        n_bins=int(fb.size),
        instrument=instrument,
        eiv_bias_bound=eiv,
        mass=mass,
    )


# ------------------------------------------------------------------------------------------
# the wheel side: what the data say about the mass
# ------------------------------------------------------------------------------------------

_MASS_BANDS_HZ: Final[tuple[tuple[float, float], ...]] = ((0.5, 20.0), (0.5, 8.0), (0.3, 5.0))


def mass_scan(
    responses: Mapping[str, npt.ArrayLike],
    dt: float,
    car: QuarterCar,
    ks_over_ms: float,
    cs_over_ms: float,
    *,
    bands_hz: Sequence[tuple[float, float]] = _MASS_BANDS_HZ,
    spectra: tuple[FloatArray, ComplexArray] | None = None,
) -> dict[str, Any]:
    """Scan the sprung mass the wheel channel implies (``mt`` and ``kt`` taken as known).

    Parameters
    ----------
    responses : Mapping[str, array_like]
        As `calibrate_vehicle`; needs ``unsprung_acceleration`` for a scan.
    dt : float
        Sample interval, s.
    car : QuarterCar
        The nominal car (its ``mt`` and ``kt`` are taken as known).
    ks_over_ms, cs_over_ms : float
        The identified body ratios (not used by the scan itself, recorded for reference).
    bands_hz : sequence of (float, float)
        Bands over which the implied road's spectral shape is judged, Hz.
    spectra : (f, g), optional
        `spectral_matrix` of (travel, body acceleration, wheel acceleration) if already computed.

    Returns
    -------
    dict
        ``identified`` (always False here), ``reason``, and per band the mass ``ms`` (kg) that
        makes the implied road's PSD closest to the prior's ``f^-2`` shape, with a curvature
        standard error.

    Notes
    -----
    Adding the two equations of motion removes the suspension:
    ``ms z̈s + mt z̈t = kt (u − zt)``, so for any trial ``ms`` the recording implies a road
    ``u = zt + (ms z̈s + mt z̈t)/kt`` with ``zt = zs − d`` (``zs`` = ``z̈s`` integrated twice): every
    mass explains the data exactly with *some* road. The data tell masses apart only by how
    much that road looks like the prior — here, how close its PSD is to the ISO shape ``∝ f^-2``
    (least squares of the log PSD about that shape, level free). So the mass rests on the road
    prior, and unmodelled wheel-side terms (tyre damping, a road that is not a pure power law)
    move it. The scan is reported so the reason is visible with numbers; the mass is not used.
    """
    needed = ("suspension_travel", "sprung_acceleration", "unsprung_acceleration")
    if any(r not in responses for r in needed):
        return {
            "identified": False,
            "reason": "no wheel acceleration: the mass enters no equation without the road",
            "bands": [],
        }
    if spectra is None:
        y = np.column_stack([np.asarray(responses[r], dtype=np.float64) for r in needed])
        f, g, _ = spectral_matrix(y, dt, _segment_length(dt))
    else:
        f, g = spectra
    mt, kt, ms0 = car.unsprung_mass_kg, car.tyre_stiffness_n_per_m, car.sprung_mass_kg
    trial = ms0 * np.linspace(0.7, 1.4, 71)
    rows: list[dict[str, Any]] = []
    masses: list[float] = []
    for lo, hi in bands_hz:
        band = (f >= lo) & (f <= min(hi, 0.4 / dt)) & (f > 0)
        if np.count_nonzero(band) < 6:
            continue
        omega = 2.0 * math.pi * f[band]
        gb = g[band]
        log_f = np.log(omega)
        ssr = np.empty(trial.size)
        for i, ms in enumerate(trial):
            # coefficients on (d, z̈s, z̈t): zt = −z̈s/ω² − d, plus (ms z̈s + mt z̈t)/kt
            coef = np.zeros((omega.size, 3))
            coef[:, 0] = -1.0
            coef[:, 1] = -1.0 / omega**2 + ms / kt
            coef[:, 2] = mt / kt
            psd = np.einsum("fi,fij,fj->f", coef, gb, coef).real
            r = np.log(np.maximum(psd, 1e-300)) + 2.0 * log_f
            ssr[i] = float(np.sum((r - r.mean()) ** 2))
        j = int(np.argmin(ssr))
        best = float(trial[j])
        masses.append(best)
        se: float | None = None
        if 0 < j < trial.size - 1:
            step = float(trial[1] - trial[0])
            curvature = (ssr[j + 1] - 2.0 * ssr[j] + ssr[j - 1]) / step**2  # d²SSR/dms²
            sigma2 = ssr[j] / max(omega.size - 2, 1)
            if curvature > 0:
                se = math.sqrt(2.0 * sigma2 / curvature) * _BIN_CORRELATION_FACTOR
        rows.append(
            {
                "band_hz": [lo, hi],
                "sprung_mass_kg": best,
                "standard_error_kg": se,
                "at_edge": not (0 < j < trial.size - 1),
            }
        )
    spread = (max(masses) - min(masses)) / ms0 if masses else float("nan")
    # a scan ending at its edge only bounds the mass
    marks = [
        (">= " if row["at_edge"] and m > ms0 else "<= " if row["at_edge"] else "") + f"{m:.0f}"
        for row, m in zip(rows, masses, strict=True)
    ]
    reason = (
        "the mass enters only through the implied road's spectral shape (it rests on the road "
        f"prior); by band it reads {', '.join(marks)} kg "
        f"(spread {spread:.0%} of the nominal {ms0:.0f} kg)"
        if masses
        else "too few frequency bins to judge the implied road"
    )
    return {
        "identified": False,
        "reason": reason,
        "nominal_sprung_mass_kg": ms0,
        "bands": rows,
        "ks_over_ms": ks_over_ms,
        "cs_over_ms": cs_over_ms,
    }


# ------------------------------------------------------------------------------------------
# innovation whiteness
# ------------------------------------------------------------------------------------------


def innovation_whiteness(
    innovations: npt.ArrayLike,
    std: npt.ArrayLike,
    channels: Sequence[str],
    *,
    lags: int = 20,
    skip: int = 0,
) -> dict[str, Any]:
    """Whiteness of a filter's innovations, per measured channel.

    Parameters
    ----------
    innovations : array_like, shape (n, m)
        ``y[k] − Ca x̂[k|k−1]`` per channel.
    std : array_like, shape (n, m) or (m,)
        The filter's predicted innovation standard deviation ``sqrt(diag(Ca P Caᵀ + R))``.
    channels : sequence of str
        Column names (a pseudo-measurement column is skipped).
    lags : int
        Lags of the autocorrelation and of the Ljung–Box statistic.
    skip : int
        Leading samples left out (the start transient).

    Returns
    -------
    dict
        Per channel: ``nis`` (mean normalised innovation squared; 1 if the filter's covariance
        is right), ``rho1`` (lag-1 autocorrelation), ``rho_rms`` (RMS autocorrelation over lags
        1..L; ≈ 1/√n for white noise), ``ljung_box`` (``n(n+2) Σ ρ²/(n−ℓ)``; ≈ L for white
        noise, χ² with L degrees of freedom). A well-modelled car has smaller ρ, not zero:
        the road prior and the model-error term are approximations too.
    """
    e = np.asarray(innovations, dtype=np.float64)
    s = np.broadcast_to(np.asarray(std, dtype=np.float64), e.shape)
    out: dict[str, Any] = {"lags": lags}
    per: dict[str, Any] = {}
    for j, name in enumerate(channels):
        if name.startswith("pseudo"):
            continue
        z = e[skip:, j] / s[skip:, j]
        n = z.size
        if n <= lags + 1:
            continue
        zc = z - z.mean()
        # element-wise products and numpy's pairwise sums (not BLAS dot): the same figures in
        # every process
        var = float(np.sum(zc * zc))
        if not (var > 0.0 and math.isfinite(var)):
            continue  # a constant channel has no autocorrelation to judge
        rho = np.array([float(np.sum(zc[:-ell] * zc[ell:])) / var for ell in range(1, lags + 1)])
        ell = np.arange(1, lags + 1)
        q = float(n * (n + 2) * np.sum(rho**2 / (n - ell)))
        per[name] = {
            "nis": float(np.mean(z**2)),
            "rho1": float(rho[0]),
            "rho_rms": float(np.sqrt(np.mean(rho**2))),
            "ljung_box": q,
        }
    out["channels"] = per
    return out
