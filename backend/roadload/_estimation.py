"""Road estimation from a recording: filter, time to distance, statistics (METHOD.md §10, §3).

`estimate_road` turns a `Measurement`, a `ChannelMap` and a `Vehicle` into a `RoadEstimate`:
the road profile on a uniform spatial step and the road-model parameters identified from it
(S0 over 0.05–1 m⁻¹, θ, mean speed, IRI, ISO class, per-section variance and IRI), the figures
the paper's Tables 2 and 3 are made of.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from roadload._calibration import calibrate_vehicle, innovation_whiteness
from roadload._identification import identify_profile
from roadload._kalman import KalmanResult, KalmanTuning, RoadKalmanFilter
from roadload._measurement import ChannelMap, Measurement, MeasurementError, RoleSignals
from roadload._profile_io import write_opencrg, write_profile_csv
from roadload._quarter_car import Vehicle

__all__ = [
    "DEFAULT_MIN_SPEED_KMH",
    "DistanceMapping",
    "RoadEstimate",
    "SectionStatistics",
    "estimate_road",
    "time_to_distance",
]

FloatArray = npt.NDArray[np.float64]
Progress = Callable[[float, str], None]

DEFAULT_MIN_SPEED_KMH: Final[float] = 5.0
"""Speed below which samples are left out of the profile, km/h (METHOD.md `speed_min_kmh`)."""

ESTIMATION_BAND_PER_M: Final[tuple[float, float]] = (0.05, 1.0)
"""Band where a road estimated from vehicle responses is trusted (paper §3.2), cycles/m."""

_SPEED_SMOOTHING_S: Final[float] = 0.5
_WHITENESS_SKIP_S: Final[float] = 5.0  # the filter's start transient, left out of the whiteness
# innovations judged: 2^17 samples (262 s at 500 Hz) give autocorrelations to ±0.003, and keep
# the check's cost independent of the recording's length
_WHITENESS_SAMPLES: Final[int] = 2**17


@dataclass(frozen=True)
class DistanceMapping:
    """A signal moved from time to distance.

    Attributes
    ----------
    heights : numpy.ndarray, shape (n,)
        Values on the uniform grid ``i · spatial_step_m``, m.
    spatial_step_m : float
        Δx, m.
    travelled_m : float
        Distance driven over the whole recording, m.
    excluded_m : float
        Distance driven below the minimum speed, bridged by linear interpolation, m.
    moving_time_s : float
        Time spent at or above the minimum speed, s.
    """

    heights: FloatArray
    spatial_step_m: float
    travelled_m: float
    excluded_m: float
    moving_time_s: float


def time_to_distance(
    time_s: npt.ArrayLike,
    speed_m_s: npt.ArrayLike,
    values: npt.ArrayLike,
    *,
    spatial_step_m: float = 0.05,
    min_speed_m_s: float = DEFAULT_MIN_SPEED_KMH / 3.6,
) -> DistanceMapping:
    """Resample a time signal on a uniform distance grid.

    Parameters
    ----------
    time_s : array_like, shape (n,)
        Strictly increasing time, s.
    speed_m_s : array_like, shape (n,)
        Speed, m/s (negative readings count as 0: the car does not drive backwards here).
    values : array_like, shape (n,)
        Signal to move, e.g. the estimated road height, m.
    spatial_step_m : float
        Δx of the output, m.
    min_speed_m_s : float
        Samples below this speed (stops, creeping) are left out; the grid points they cover are
        interpolated linearly between the samples around them.

    Returns
    -------
    DistanceMapping

    Raises
    ------
    MeasurementError
        If fewer than two samples are at or above the minimum speed.

    Notes
    -----
    Travelled distance is the trapezoidal integral of the speed. During a stop distance does not
    grow, so several samples share one position; keeping only moving samples makes positions
    strictly increasing and the interpolation well posed.
    """
    t = np.asarray(time_s, dtype=np.float64)
    v = np.maximum(np.asarray(speed_m_s, dtype=np.float64), 0.0)
    u = np.asarray(values, dtype=np.float64)
    dx = float(spatial_step_m)
    distance = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))))
    moving = v >= min_speed_m_s
    keep = np.flatnonzero(moving)
    if keep.size >= 2:
        # strictly increasing positions among the moving samples
        inc = np.concatenate(([True], np.diff(distance[keep]) > 0.0))
        keep = keep[inc]
    if keep.size < 2:
        raise MeasurementError(
            f"too short: fewer than 2 samples at or above {min_speed_m_s * 3.6:g} km/h"
        )
    d = distance[keep]
    grid = np.arange(d[0], d[-1], dx)
    heights = np.interp(grid, d, u[keep])
    step_time = np.diff(t)
    moving_time = float(np.sum(step_time[moving[1:] & moving[:-1]]))
    segment = 0.5 * (v[1:] + v[:-1]) * step_time
    excluded = float(np.sum(segment[~(moving[1:] & moving[:-1])]))
    return DistanceMapping(heights, dx, float(distance[-1]), excluded, moving_time)


@dataclass(frozen=True)
class SectionStatistics:
    """Statistics of one section of an estimated profile.

    Attributes
    ----------
    index : int
        Section number from the start.
    start_m, end_m : float
        Position along the profile, m.
    variance_m2 : float
        Variance of the profile band-limited to 0.05–1 m⁻¹, m².
    iri_m_per_km : float
        IRI of the section, m/km.
    """

    index: int
    start_m: float
    end_m: float
    variance_m2: float
    iri_m_per_km: float


@dataclass(frozen=True)
class RoadEstimate:
    """A road estimated from one recording and its road-model parameters.

    Attributes
    ----------
    heights : numpy.ndarray, shape (n,)
        Estimated road profile, m, on ``i · spatial_step_m`` (up to a constant).
    spatial_step_m : float
        Δx, m.
    s0_m3 : float
        S0 fitted over 0.05–1 m⁻¹ with w = 2, m³.
    theta : float
        Gamma shape of the 200 m section variances (bias-corrected, METHOD.md §3).
    theta_uncorrected : float
        The plain gamma ML θ of the same sections (the correction assumes the generator's
        section grid; a recording's sections are not aligned with the road's).
    mean_speed_kmh : float
        Distance over time, both counted at or above the minimum speed, km/h.
    iri_m_per_km : float
        IRI of the whole profile, m/km.
    iso_class : str
        ISO 8608 class of ``s0_m3``.
    sections : tuple of SectionStatistics
        Per complete section.
    length_m : float
        Profile length, m.
    duration_s : float
        Recording duration, s.
    excluded_m : float
        Distance driven below the minimum speed (interpolated over), m.
    channels : tuple of str
        Response roles used.
    drift_treatment : str
        ``"pseudo-measurement zs = 0"`` or ``"none needed"``.
    smoother : bool
        Whether the RTS smoother was applied.
    method : str
        ``"steady-state"`` or ``"time-varying"``.
    payload : str
        Payload of the vehicle used.
    tuning : Mapping[str, Any]
        `KalmanTuning.to_dict` of the tuning used.
    calibration : Mapping[str, Any] or None
        `VehicleCalibration.to_dict` when the vehicle was calibrated from the recording.
    innovation_whiteness : Mapping[str, Any]
        ``{"nominal": ..., "calibrated": ...}`` (`innovation_whiteness` of each filter run; the
        calibrated entry only with a calibration).
    """

    heights: FloatArray = field(repr=False)
    spatial_step_m: float
    s0_m3: float
    theta: float
    mean_speed_kmh: float
    iri_m_per_km: float
    iso_class: str
    sections: tuple[SectionStatistics, ...] = field(repr=False)
    length_m: float
    duration_s: float
    excluded_m: float
    channels: tuple[str, ...]
    drift_treatment: str
    smoother: bool
    method: str
    payload: str
    tuning: Mapping[str, Any] = field(repr=False)
    theta_uncorrected: float = math.nan
    calibration: Mapping[str, Any] | None = field(default=None, repr=False)
    innovation_whiteness: Mapping[str, Any] = field(default_factory=dict, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """Return the statistics as JSON values (no profile), in the units of the dataset files."""
        return {
            "s0_m3": self.s0_m3,
            "theta": None if math.isinf(self.theta) else self.theta,
            "theta_uncorrected": (
                None if not math.isfinite(self.theta_uncorrected) else self.theta_uncorrected
            ),
            "mean_speed_kmh": self.mean_speed_kmh,
            "iri_m_per_km": self.iri_m_per_km,
            "iso_class": self.iso_class,
            "length_m": self.length_m,
            "duration_s": self.duration_s,
            "excluded_m": self.excluded_m,
            "spatial_step_m": self.spatial_step_m,
            "channels": list(self.channels),
            "drift_treatment": self.drift_treatment,
            "smoother": self.smoother,
            "method": self.method,
            "payload": self.payload,
            "band_per_m": list(ESTIMATION_BAND_PER_M),
            "tuning": dict(self.tuning),
            "calibrated": self.calibration is not None,
            "calibration": None if self.calibration is None else dict(self.calibration),
            "innovation_whiteness": dict(self.innovation_whiteness),
            "sections": [
                {
                    "index": s.index,
                    "start_m": s.start_m,
                    "end_m": s.end_m,
                    "variance_m2": s.variance_m2,
                    "iri_m_per_km": s.iri_m_per_km,
                }
                for s in self.sections
            ],
        }

    def write_profile(self, path: str | os.PathLike[str]) -> None:
        """Write the profile as CSV (``.csv``) or OpenCRG (``.crg``), by the file's suffix.

        Raises
        ------
        ValueError
            For another suffix.
        """
        suffix = os.fspath(path).lower().rsplit(".", 1)[-1]
        if suffix == "csv":
            write_profile_csv(path, self.heights, self.spatial_step_m)
        elif suffix == "crg":
            write_opencrg(
                path,
                self.heights,
                self.spatial_step_m,
                comment=(
                    f"roadload estimate: S0={self.s0_m3:.4g} m^3, theta={self.theta:.3g}, "
                    f"mean speed {self.mean_speed_kmh:.1f} km/h, channels "
                    f"{', '.join(self.channels)}"
                ),
            )
        else:
            raise ValueError(f"{os.fspath(path)}: the file name must end in .csv or .crg")


def _moving_average(x: FloatArray, width: int) -> FloatArray:
    if width <= 1:
        return x
    kernel = np.ones(width) / width
    padded = np.pad(x, (width // 2, width - 1 - width // 2), mode="edge")
    out: FloatArray = np.convolve(padded, kernel, mode="valid")
    return out


def _uniform(
    signals: RoleSignals, uniform: bool
) -> tuple[FloatArray, FloatArray, dict[str, FloatArray]]:
    """Time base, speed and responses on a uniform grid (resampled if the file's is not)."""
    t = signals.time_s
    if uniform:
        return t, signals.speed_m_s, dict(signals.responses)
    dt = float(np.median(np.diff(t)))
    grid = t[0] + dt * np.arange(math.floor((t[-1] - t[0]) / dt) + 1)
    return (
        grid,
        np.interp(grid, t, signals.speed_m_s),
        {k: np.interp(grid, t, v) for k, v in signals.responses.items()},
    )


def estimate_road(
    measurement: Measurement,
    channel_map: ChannelMap | Mapping[str, Any] | None,
    vehicle: Vehicle,
    *,
    payload: str = "0%",
    smoother: bool = False,
    time_varying: bool = False,
    calibrate: bool = False,
    tuning: KalmanTuning | None = None,
    spatial_step_m: float = 0.05,
    section_length_m: float = 200.0,
    min_speed_kmh: float = DEFAULT_MIN_SPEED_KMH,
    progress: Progress | None = None,
) -> RoadEstimate:
    """Estimate the road under a vehicle from its recorded responses.

    Parameters
    ----------
    measurement : Measurement
        From `read_measurement`.
    channel_map : ChannelMap, Mapping or None
        Role → channel (`ChannelMap.parse` form); None takes the default names
        (`DEFAULT_CHANNEL_NAMES`) found in the file.
    vehicle : Vehicle
        Nominal vehicle of the filter.
    payload : str
        Payload of the recording (selects the sprung mass).
    smoother : bool
        Run the RTS smoother after the filter (the paper only filters).
    time_varying : bool
        Propagate the covariance step by step instead of the steady-state gain.
    calibrate : bool
        Calibrate ``ks/ms`` and ``cs/ms`` from the recording (`calibrate_vehicle`) and filter
        with the calibrated car; needs suspension travel and body acceleration.
    tuning : KalmanTuning, optional
        Default `KalmanTuning()`, the one documented setting.
    spatial_step_m : float
        Δx of the estimated profile, m.
    section_length_m : float
        Section length for θ and the per-section statistics, m.
    min_speed_kmh : float
        Samples below this speed are left out of the profile, km/h.
    progress : callable, optional
        ``progress(fraction, stage)`` with fraction in [0, 1], called between stages.

    Returns
    -------
    RoadEstimate

    Raises
    ------
    MeasurementError
        A channel map that does not fit the file, or a recording too short to identify S0 and θ.
    ObservabilityError
        Channels that cannot determine the road.
    CalibrationError
        With ``calibrate``, a recording that cannot support a calibration (the reason in one
        line); nothing is estimated with a car the data do not determine.

    Notes
    -----
    1. Role signals in SI units, means removed (`ChannelMap.signals`); a non-uniform time base is
       resampled linearly at its median interval.
    2. The augmented Kalman filter (`RoadKalmanFilter`) with the speed smoothed over 0.5 s
       scheduling its speed-dependent terms; optionally the RTS smoother.
    3. Time to distance (`time_to_distance`), then `identify_profile` over 0.05–1 m⁻¹.

    With ``calibrate`` the nominal car is filtered first (its innovations are the yardstick of
    the calibration's whiteness), then the calibrated car, and the road of the calibrated run
    (smoothed if asked) is the estimate.
    """

    def report(fraction: float, stage: str) -> None:
        if progress is not None:
            progress(fraction, stage)

    if channel_map is None:
        cmap = ChannelMap.default(measurement)
    elif isinstance(channel_map, ChannelMap):
        cmap = channel_map
    else:
        cmap = ChannelMap.parse(channel_map)
    signals = cmap.signals(measurement)
    report(0.05, "signals")
    t, speed, responses = _uniform(signals, measurement.uniform)
    dt = float(np.median(np.diff(t)))
    car = vehicle.quarter_car(payload)
    kf = RoadKalmanFilter(car, dt, tuning=tuning, channels=tuple(responses))
    smooth_speed = _moving_average(np.maximum(speed, 0.0), round(_SPEED_SMOOTHING_S / dt))
    skip = round(_WHITENESS_SKIP_S / dt)

    first = min(skip, t.size // 4)
    window = slice(0, first + _WHITENESS_SAMPLES)
    head = {k: v[window] for k, v in responses.items()}

    def whiteness(filt: RoadKalmanFilter, res: KalmanResult) -> dict[str, Any]:
        e, std = filt.innovations(head, smooth_speed[window], res.filtered[window])
        out = innovation_whiteness(e, std, res.channels, skip=first)
        out["samples"] = int(e.shape[0] - first)
        return out

    report(0.1, "filter")
    calibration = None
    if calibrate:
        # the nominal car only serves as the whiteness yardstick: its window is enough (the
        # filter starts from the same state, so the innovations there are the full run's)
        nominal = kf.run(head, smooth_speed[window], time_varying=time_varying)
        white = {"nominal": whiteness(kf, nominal)}
    else:
        result = kf.run(responses, smooth_speed, smoother=smoother, time_varying=time_varying)
        white = {"nominal": whiteness(kf, result)}
    if calibrate:
        report(0.4, "calibration")
        calibration = calibrate_vehicle(responses, dt, car)
        kf = RoadKalmanFilter(calibration.calibrated, dt, tuning=tuning, channels=tuple(responses))
        result = kf.run(responses, smooth_speed, smoother=smoother, time_varying=time_varying)
        white["calibrated"] = whiteness(kf, result)
    report(0.7, "distance")
    mapping = time_to_distance(
        t,
        smooth_speed,
        result.road,
        spatial_step_m=spatial_step_m,
        min_speed_m_s=min_speed_kmh / 3.6,
    )
    length = mapping.heights.size * spatial_step_m
    needed = max(2.0 * section_length_m, 20.0 / ESTIMATION_BAND_PER_M[0])
    if length < needed:
        raise MeasurementError(
            f"too short: {length:.0f} m driven at or above {min_speed_kmh:g} km/h, "
            f"at least {needed:.0f} m are needed for S0 and θ"
        )
    report(0.8, "statistics")
    stats = identify_profile(
        mapping.heights,
        spatial_step_m,
        section_length_m=section_length_m,
        band_per_m=ESTIMATION_BAND_PER_M,
    )
    sections = tuple(
        SectionStatistics(
            index=j,
            start_m=j * section_length_m,
            end_m=(j + 1) * section_length_m,
            variance_m2=float(var),
            iri_m_per_km=float(iri_j),
        )
        # the IRI's last segment ends a smoothing base early, so it may count one section less
        for j, (var, iri_j) in enumerate(
            zip(stats.section_variance_m2, stats.section_iri_m_per_km, strict=False)
        )
    )
    moving_distance = mapping.travelled_m - mapping.excluded_m
    mean_speed = 3.6 * moving_distance / mapping.moving_time_s if mapping.moving_time_s else 0.0
    report(1.0, "done")
    return RoadEstimate(
        heights=mapping.heights,
        spatial_step_m=float(spatial_step_m),
        s0_m3=stats.s0,
        theta=stats.theta,
        theta_uncorrected=stats.theta_uncorrected,
        mean_speed_kmh=mean_speed,
        iri_m_per_km=stats.iri_m_per_km,
        iso_class=stats.iso_class,
        sections=sections,
        length_m=stats.length_m,
        duration_s=float(t[-1] - t[0]),
        excluded_m=mapping.excluded_m,
        channels=kf.channels,
        drift_treatment="pseudo-measurement zs = 0" if kf.pseudo else "none needed",
        smoother=smoother,
        method="time-varying" if time_varying else "steady-state",
        payload=payload,
        tuning=(tuning or kf.tuning).to_dict(),
        calibration=None if calibration is None else calibration.to_dict(),
        innovation_whiteness=white,
    )
