"""Proving-ground events: a road driven at a speed and payload, and its damage per lap.

An event is written ``NAME=ROAD@SPEED_KMH[,payload=50%][,lap_km=X]`` (the CLI's ``--event``):
ROAD is a profile file (``.csv`` as `write_profile_csv` writes it, ``.crg`` OpenCRG) or a generated
ISO 8608 road ``CLASS[:length_km[:seed]]`` — a stationary Gaussian road of the class's geometric
mean S0 (waviness 2, the campaign's spatial step, band and section length; default 1 km, seed 1).
``lap_km`` is what one lap costs on the proving ground (default: the road's length).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
import numpy.typing as npt

from roadload._fused import simulate_damage
from roadload._profile_io import read_opencrg, read_profile_csv
from roadload._quarter_car import Vehicle, discretize
from roadload._road import ISO_CLASS_GEOMETRIC_MEAN, generate_profile
from roadload._settings import CampaignSettings
from roadload._situations import PAYLOADS

FloatArray = npt.NDArray[np.float64]

DEFAULT_ISO_LENGTH_KM: Final = 1.0
"""Length of a generated ISO 8608 event road when its spec gives none, km."""

DEFAULT_ISO_SEED: Final = 1
"""Seed of a generated ISO 8608 event road when its spec gives none."""

UNIFORM_STEP_RTOL: Final = 1e-6
"""Largest relative spread of a profile file's distance steps accepted as uniform spacing."""

_ISO_SPEC = re.compile(r"^([A-Ha-h])(?::([^:]+))?(?::([^:]+))?$")
_NAME = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")


class EventError(ValueError):
    """An event's spec or road is invalid (the message names the event)."""


@dataclass(frozen=True)
class EventSpec:
    """An event as written, before its road is read or generated.

    Attributes
    ----------
    name : str
        Name of the event (letters, digits, ``_.-``).
    road : str
        A profile file's path or an ISO 8608 spec ``CLASS[:length_km[:seed]]``.
    speed_kmh : float
        Speed of every lap, km/h.
    payload : str
        ``"0%"``, ``"50%"`` or ``"100%"``.
    lap_km : float or None
        Cost of one lap on the proving ground, km; None: the road's length.
    """

    name: str
    road: str
    speed_kmh: float
    payload: str = "50%"
    lap_km: float | None = None

    @property
    def iso_class(self) -> str | None:
        """The ISO class letter if the road is a generated one, else None."""
        m = _ISO_SPEC.match(self.road)
        return m[1].upper() if m else None


def _positive(what: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise EventError(f"{what}: {text!r} is not a number") from None
    if not math.isfinite(value) or value <= 0:
        raise EventError(f"{what}: must be a positive number, got {text!r}")
    return value


def parse_event(text: str) -> EventSpec:
    """Parse ``NAME=ROAD@SPEED_KMH[,payload=50%][,lap_km=X]``.

    Raises
    ------
    EventError
        For a malformed spec (the message says which part).
    """
    name, sep, rest = text.partition("=")
    name = name.strip()
    if not sep or not _NAME.match(name):
        raise EventError(
            f"event {text!r} must read NAME=ROAD@SPEED_KMH[,payload=50%][,lap_km=X] "
            "(NAME: letters, digits, _ . -)"
        )
    parts = [p.strip() for p in rest.split(",")]
    road, at, speed = parts[0].rpartition("@")
    if not at or not road:
        raise EventError(f"event {name}: give the road and its speed as ROAD@SPEED_KMH")
    spec = {"name": name, "road": road, "speed_kmh": _positive(f"event {name} speed", speed)}
    for option in parts[1:]:
        key, eq, value = option.partition("=")
        key = key.strip()
        if not eq:
            raise EventError(f"event {name}: option {option!r} must read key=value")
        if key == "payload":
            if value not in PAYLOADS:
                raise EventError(f"event {name}: payload must be one of {', '.join(PAYLOADS)}")
            spec["payload"] = value
        elif key == "lap_km":
            spec["lap_km"] = _positive(f"event {name} lap_km", value)
        else:
            raise EventError(f"event {name}: unknown option {key!r} (payload, lap_km)")
    return EventSpec(**spec)  # type: ignore[arg-type]


@dataclass(frozen=True)
class EventRoad:
    """An event's road, read or generated.

    Attributes
    ----------
    heights : numpy.ndarray, shape (n,)
        Road heights, m.
    spatial_step_m : float
        Uniform distance between samples, m.
    source : str
        Where it came from, in words (a file's name, or the ISO spec with its S0 and seed).
    """

    heights: FloatArray
    spatial_step_m: float
    source: str

    @property
    def length_km(self) -> float:
        """Length of the road, km (n samples span n steps, as a campaign's profile does)."""
        return self.heights.size * self.spatial_step_m / 1000.0


def iso_road(spec: EventSpec, settings: CampaignSettings) -> EventRoad:
    """Generate the ISO 8608 road of ``spec`` (its class's geometric-mean S0, stationary).

    Raises
    ------
    EventError
        For a bad length or seed, or a road too short for the band.
    """
    m = _ISO_SPEC.match(spec.road)
    if m is None:
        raise EventError(f"event {spec.name}: {spec.road!r} is not CLASS[:length_km[:seed]]")
    letter = m[1].upper()
    length_km = _positive(f"event {spec.name} road length", m[2]) if m[2] else DEFAULT_ISO_LENGTH_KM
    if m[3]:
        try:
            seed = int(m[3])
        except ValueError:
            raise EventError(f"event {spec.name}: seed {m[3]!r} is not a whole number") from None
        if seed < 0:
            raise EventError(f"event {spec.name}: seed must be >= 0, got {seed}")
    else:
        seed = DEFAULT_ISO_SEED
    s0 = ISO_CLASS_GEOMETRIC_MEAN[letter]
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))
    try:
        profile = generate_profile(
            s0,
            1.0,
            length_km * 1000.0,
            rng,
            spatial_step_m=settings.spatial_step_m,
            band_per_m=settings.band_per_m,
            section_length_m=settings.section_length_m,
            stationary=True,
        )
    except ValueError as exc:
        raise EventError(f"event {spec.name}: {exc}") from None
    return EventRoad(
        heights=np.asarray(profile.heights, dtype=np.float64),
        spatial_step_m=settings.spatial_step_m,
        source=f"ISO 8608 class {letter}, S0 {s0:g} m3, stationary, {length_km:g} km, seed {seed}",
    )


def file_road(spec: EventSpec, directory: Path | None = None) -> EventRoad:
    """Read the profile file of ``spec`` (``.csv`` or ``.crg``); its steps must be uniform.

    Raises
    ------
    EventError
        For a missing or unreadable file, or non-uniform steps.
    """
    path = Path(spec.road)
    if directory is not None and not path.is_absolute():
        path = directory / path
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".crg"):
        raise EventError(
            f"event {spec.name}: road {spec.road!r} is neither a .csv/.crg profile nor an ISO "
            "8608 class CLASS[:length_km[:seed]]"
        )
    try:
        distance, heights = (read_profile_csv if suffix == ".csv" else read_opencrg)(path)
    except FileNotFoundError:
        raise EventError(f"event {spec.name}: {path}: no such file") from None
    except (ValueError, OSError) as exc:
        raise EventError(f"event {spec.name}: {path}: {exc}") from None
    if heights.size < 2:
        raise EventError(f"event {spec.name}: {path}: a road needs at least two samples")
    steps = np.diff(distance)
    step = float(np.mean(steps))
    if np.max(np.abs(steps - step)) > UNIFORM_STEP_RTOL * step:
        raise EventError(
            f"event {spec.name}: {path}: the distance steps are not uniform; resample the profile"
        )
    return EventRoad(np.asarray(heights, dtype=np.float64), step, f"file {path.name}")


def event_road(
    spec: EventSpec, settings: CampaignSettings, directory: Path | None = None
) -> EventRoad:
    """Return the road of ``spec``: generated for an ISO spec, else read from its file."""
    if spec.iso_class is not None:
        return iso_road(spec, settings)
    return file_road(spec, directory)


def lap_damage(
    road: EventRoad,
    spec: EventSpec,
    vehicle: Vehicle,
    criteria: tuple[str, ...],
    beta: float,
) -> FloatArray:
    """Return the pseudo-damage of one lap of an event per criterion, at Basquin exponent β.

    The quarter car of the event's payload drives the road at the event's speed, discretised
    with the first-order hold at ``dt = Δx / v`` exactly as a campaign's profiles are
    (`roadload.simulate_customers`), and the fused kernel counts each criterion.

    Returns
    -------
    numpy.ndarray, shape (len(criteria),)
        Σ n Δ^β of each criterion's response over one pass of the road, (unit)^β.
    """
    dt = road.spatial_step_m / (spec.speed_kmh / 3.6)
    model = discretize(vehicle.quarter_car(spec.payload), dt, hold="foh")
    return simulate_damage(model, road.heights, beta, outputs=criteria)
