"""Proving-ground schedules: whole laps of test events that reproduce a campaign's damage target.

A campaign gives every virtual customer's pseudo-damage per criterion at the target mileage,
and (schema 2 with spectra) the rainflow range spectrum of every simulated profile. A schedule
turns a design target into a test: how many laps of which events (a road, a speed, a payload,
a cost per lap) give the target's damage on every criterion at once, and at several Basquin
slopes β, since a match at one β alone says little about the shape of the load spectrum.

The target is

``customer`` (default)
    one virtual customer, the one at the design quantile of the first criterion
    (`CampaignResult.quantile_customer`), with all its criteria: a real customer's mix of loads;
``envelope``
    each criterion's own quantile of the customers' damage (``numpy.quantile``, linear, as the
    campaign's quantile table): conservative, as no single customer need reach every one.

At the campaign's β the target is the stored damage (exact rainflow); at each extra slope it is
recomputed from the spectra (`RangeSpectrum.damage`). Each event is simulated once with the
campaign's effective vehicle and criteria: its exact damage per lap at the campaign's β and,
in the same pass, its spectrum on the campaign's own range bins, from which its damage at the
extra slopes comes. Target and events are thus binned alike, and a schedule made of the target
customer's own roads recovers the target (to the whole-lap rounding) at every slope.

Spatial step. A file road is driven at its own step, ``dt = Δx / v``; a road sampled more
coarsely than the campaign's profiles (`CampaignSettings.spatial_step_m`) lacks the short waves
above its Nyquist frequency and under-states the wheel's loads, which is the road file's
property, not the schedule's, so it is accepted and its step reported with the event. A step
within `roadload._schedule_events.UNIFORM_STEP_RTOL` of the campaign's (a CSV's decimal
distances) is taken as the campaign's exactly, so a campaign road written to CSV and read back
is simulated with the very model the campaign used.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
import numpy.typing as npt

from roadload._fused import RangeBins, RangeSpectrum, simulate_damage
from roadload._quarter_car import Vehicle, discretize
from roadload._result import CampaignResult
from roadload._schedule_events import (
    UNIFORM_STEP_RTOL,
    EventRoad,
    EventSpec,
    event_road,
)
from roadload._schedule_solver import ScheduleError, solve_repetitions, whole_laps
from roadload._situations import SITUATIONS

__all__ = [
    "DEFAULT_SLOPES",
    "SCHEDULE_KIND",
    "SCHEDULE_METHOD",
    "SCHEDULE_SCHEMA_VERSION",
    "EventLap",
    "ScheduleResult",
    "event_lap",
    "plan_schedule",
    "slope_key",
]

FloatArray = npt.NDArray[np.float64]

DEFAULT_SLOPES: Final = (3.0, 6.0, 9.0)
"""Basquin slopes a schedule is matched at by default (besides the campaign's own β)."""

SCHEDULE_KIND: Final = "roadload.schedule"
"""``kind`` of schedule.json."""

SCHEDULE_SCHEMA_VERSION: Final = 1
"""``schema_version`` of the schedule.json this release writes."""

SCHEDULE_METHOD: Final = (
    "non-negative least squares in log damage: the laps r_e >= 0 minimise "
    "sum_k w_k (ln A_k - ln T_k)^2, A_k = sum_e r_e d_ek the achieved and T_k the target damage "
    "of quantity k (a criterion at one Basquin slope), w_k the weight of its criterion; solved "
    "from a linear NNLS start on the relative errors by a bounded trust-region refinement, then "
    "made whole laps (rounded, then single-lap moves while the log error falls)"
)
"""The method, in words, as schedule.json states it."""

TARGET_MODES: Final = ("customer", "envelope")


def slope_key(beta: float) -> str:
    """Return the JSON key of a Basquin slope: ``3.0 -> "3"``, ``4.5 -> "4.5"``.

    The shortest text that reads back as the same float (``repr``), without a trailing
    ``.0``: two distinct slopes never share a key.
    """
    text = repr(float(beta))
    return text[:-2] if text.endswith(".0") else text


@dataclass(frozen=True)
class EventLap:
    """One event simulated with a campaign's vehicle and criteria: its damage per lap.

    Attributes
    ----------
    spec : EventSpec
        The event as written.
    road : EventRoad
        Its road, on the step it is driven at (see the module's notes on the step).
    criteria : tuple of str
        Criteria, in the campaign's order.
    beta : float
        The campaign's Basquin exponent.
    damage : numpy.ndarray, shape (len(criteria),)
        Exact rainflow pseudo-damage of one lap at ``beta``, (unit)^β.
    spectra : tuple of RangeSpectrum
        Range spectrum of one lap per criterion, on the campaign's bins.
    """

    spec: EventSpec
    road: EventRoad
    criteria: tuple[str, ...]
    beta: float
    damage: FloatArray
    spectra: tuple[RangeSpectrum, ...]

    @property
    def lap_km(self) -> float:
        """What one lap costs, km: the spec's ``lap_km``, else the road's length."""
        return self.spec.lap_km if self.spec.lap_km is not None else self.road.length_km

    def damage_at(self, beta: float) -> FloatArray:
        """Return the damage of one lap per criterion at ``beta``.

        The exact value at the campaign's β, else from the spectra (`RangeSpectrum.damage`,
        its default estimate, as the campaign's own damage at other slopes).
        """
        if float(beta) == self.beta:
            return self.damage
        return np.array([sp.damage(beta) for sp in self.spectra])


def event_lap(
    spec: EventSpec,
    road: EventRoad,
    vehicle: Vehicle,
    criteria: tuple[str, ...],
    beta: float,
    bins: Sequence[RangeBins],
) -> EventLap:
    """Simulate one lap of an event: exact damage at ``beta`` and spectra, in one pass.

    The model is `roadload._schedule_events.lap_damage`'s: the quarter car of the event's
    payload, discretised with the first-order hold at ``dt = Δx / v``, as a campaign's profile
    is; `simulate_damage` returns the same damage with or without spectra, bit for bit.

    Parameters
    ----------
    spec : EventSpec
        The event.
    road : EventRoad
        Its road.
    vehicle : Vehicle
        The campaign's effective vehicle.
    criteria : tuple of str
        Outputs to count.
    beta : float
        Basquin exponent of the exact damage.
    bins : sequence of RangeBins
        One per criterion (the campaign's).
    """
    dt = road.spatial_step_m / (spec.speed_kmh / 3.6)
    model = discretize(vehicle.quarter_car(spec.payload), dt, hold="foh")
    damage, spectra = simulate_damage(model, road.heights, beta, outputs=criteria, spectra=bins)
    return EventLap(spec, road, criteria, float(beta), damage, tuple(spectra))


def _on_campaign_step(road: EventRoad, step_m: float) -> EventRoad:
    """Take a step within the uniform-spacing tolerance of the campaign's as the campaign's."""
    if road.spatial_step_m != step_m and abs(road.spatial_step_m / step_m - 1.0) <= (
        UNIFORM_STEP_RTOL
    ):
        return dataclasses.replace(road, spatial_step_m=step_m)
    return road


@dataclass(frozen=True)
class ScheduleResult:
    """A proving-ground schedule and how well it matches its target.

    Attributes
    ----------
    events : tuple of EventLap
        The events, in the order given.
    criteria : tuple of str
        The campaign's criteria.
    betas : tuple of float
        Slopes of the matched quantities: the campaign's β first, then each extra slope not
        equal to it.
    slopes : tuple of float
        The slopes asked for (duplicates removed), reported under ``slopes``.
    target : numpy.ndarray, shape (len(betas), len(criteria))
        Target damage at each slope and criterion, (unit)^β.
    per_lap : numpy.ndarray, shape (len(events), len(betas), len(criteria))
        Damage of one lap of each event.
    repetitions : numpy.ndarray of int64, shape (len(events),)
        Whole laps of each event.
    repetitions_continuous : numpy.ndarray, shape (len(events),)
        The continuous least-squares laps before rounding.
    weights : dict of str to float
        Weight of each criterion's squared log errors.
    target_mode : {"customer", "envelope"}
    quantile : float
        Design quantile of the target.
    target_customer : dict or None
        Customer mode: the target customer (index, simulated customer, assignment, usage,
        speeds).
    target_spectra : dict of str to RangeSpectrum
        Target's range spectrum per criterion at the target mileage: the target customer's,
        or in envelope mode that of the customer at the criterion's own quantile.
    spectrum_customers : dict of str to int
        Virtual customer whose spectrum ``target_spectra`` holds, per criterion (in envelope
        mode the nearest-rank customer of the criterion's quantile,
        `CampaignResult.quantile_customer`: a spectrum is one customer's, never interpolated).
    mileage_km : float
        The campaign's target mileage.
    campaign : dict
        Provenance of the campaign (region, seed, settings and their digest, ...).
    """

    events: tuple[EventLap, ...]
    criteria: tuple[str, ...]
    betas: tuple[float, ...]
    slopes: tuple[float, ...]
    target: FloatArray
    per_lap: FloatArray
    repetitions: npt.NDArray[np.int64]
    repetitions_continuous: FloatArray
    weights: dict[str, float]
    target_mode: str
    quantile: float
    target_customer: dict[str, Any] | None
    target_spectra: dict[str, RangeSpectrum]
    spectrum_customers: dict[str, int]
    mileage_km: float
    campaign: dict[str, Any]

    @property
    def beta(self) -> float:
        """The campaign's Basquin exponent."""
        return self.betas[0]

    @property
    def test_km(self) -> float:
        """Σ repetitions × lap_km, km."""
        total = 0.0
        for laps, ev in zip(self.repetitions.tolist(), self.events, strict=True):
            total += laps * ev.lap_km
        return total

    def achieved(self, b: int) -> list[float]:
        """Return Σ_e repetitions_e × per-lap damage at slope index ``b``, per criterion.

        Summed in event order in Python floats, so that a reader who adds the per-lap damages
        of schedule.json times the laps in the same order gets the same numbers exactly.
        """
        laps = self.repetitions.tolist()
        out = []
        for c in range(len(self.criteria)):
            total = 0.0
            for e, n in enumerate(laps):
                total += n * float(self.per_lap[e, b, c])
            out.append(total)
        return out

    def schedule_spectrum(self, criterion: str) -> RangeSpectrum:
        """Return Σ repetitions × the events' one-lap spectra of ``criterion``."""
        c = self.criteria.index(criterion)
        return RangeSpectrum.combine(
            [ev.spectra[c] for ev in self.events], self.repetitions.astype(np.float64)
        )

    def _block(self, b: int) -> dict[str, Any]:
        target = [float(v) for v in self.target[b]]
        achieved = self.achieved(b)
        return {
            "from": "exact rainflow" if b == 0 else "spectra",
            "target": dict(zip(self.criteria, target, strict=True)),
            "achieved": dict(zip(self.criteria, achieved, strict=True)),
            "ratio": {c: a / t for c, a, t in zip(self.criteria, achieved, target, strict=True)},
            "damage": {
                ev.spec.name: {c: float(self.per_lap[e, b, k]) for k, c in enumerate(self.criteria)}
                for e, ev in enumerate(self.events)
            },
        }

    def to_dict(self) -> dict[str, Any]:
        """Return schedule.json (JSON-ready: Python numbers, no NaN or infinity)."""
        test_km = self.test_km
        top = self._block(0)
        events = []
        for e, ev in enumerate(self.events):
            events.append(
                {
                    "name": ev.spec.name,
                    "road": ev.spec.road,
                    "source": ev.road.source,
                    "speed_kmh": ev.spec.speed_kmh,
                    "payload": ev.spec.payload,
                    "lap_km": ev.lap_km,
                    "spatial_step_m": ev.road.spatial_step_m,
                    "repetitions": int(self.repetitions[e]),
                    "repetitions_continuous": float(self.repetitions_continuous[e]),
                    "damage": top["damage"][ev.spec.name],
                }
            )
        slopes = {}
        for s in self.slopes:
            block = self._block(self.betas.index(s))
            slopes[slope_key(s)] = block
        spectra = {}
        for c in self.criteria:
            levels, target_counts = self.target_spectra[c].exceedance()
            _, schedule_counts = self.schedule_spectrum(c).exceedance()
            spectra[c] = {
                "edges": levels.tolist(),
                "target_exceedance": target_counts.tolist(),
                "schedule_exceedance": schedule_counts.tolist(),
                "target_customer": self.spectrum_customers[c],
            }
        return {
            "kind": SCHEDULE_KIND,
            "schema_version": SCHEDULE_SCHEMA_VERSION,
            "criteria": list(self.criteria),
            "events": events,
            "target": top["target"],
            "achieved": top["achieved"],
            "ratio": top["ratio"],
            "test_km": test_km,
            "mileage_km": self.mileage_km,
            "equivalence_ratio": self.mileage_km / test_km,
            "beta": self.beta,
            "slopes": slopes,
            "target_mode": self.target_mode,
            "quantile": self.quantile,
            "target_customer": self.target_customer,
            "weights": dict(self.weights),
            "method": SCHEDULE_METHOD,
            "campaign": self.campaign,
            "spectra": spectra,
        }


def _slopes(slopes: Sequence[float]) -> tuple[float, ...]:
    out: list[float] = []
    for s in slopes:
        try:
            b = float(s)
        except (TypeError, ValueError):
            raise ScheduleError(f"slopes: {s!r} is not a number") from None
        if not math.isfinite(b) or b <= 0.0:
            raise ScheduleError(f"slopes: every Basquin slope must be a positive number, got {s!r}")
        if b not in out:
            out.append(b)
    return tuple(out)


def _weights(weights: Mapping[str, float] | None, criteria: tuple[str, ...]) -> dict[str, float]:
    given = dict(weights or {})
    unknown = sorted(set(given) - set(criteria))
    if unknown:
        raise ScheduleError(
            f"weight for {unknown[0]!r}, which is not a criterion of the campaign "
            f"({', '.join(criteria)})"
        )
    out = {}
    for c in criteria:
        w = given.get(c, 1.0)
        if isinstance(w, bool) or not isinstance(w, int | float) or not math.isfinite(w) or w < 0:
            raise ScheduleError(f"weight of {c}: must be a finite number >= 0, got {w!r}")
        out[c] = float(w)
    if not any(out.values()):
        raise ScheduleError("weights: at least one criterion must have a weight above 0")
    return out


def _settings_digest(settings: Mapping[str, Any]) -> str:
    text = json.dumps(settings, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def plan_schedule(
    result: CampaignResult,
    events: Sequence[EventSpec],
    *,
    quantile: float | None = None,
    target: Literal["customer", "envelope"] = "customer",
    slopes: Sequence[float] = DEFAULT_SLOPES,
    weights: Mapping[str, float] | None = None,
    directory: Path | None = None,
    roads: Mapping[str, EventRoad] | None = None,
    provenance: Mapping[str, Any] | None = None,
    progress: Callable[[float], None] | None = None,
) -> ScheduleResult:
    """Find the whole laps of ``events`` that reproduce a campaign's damage target.

    Parameters
    ----------
    result : CampaignResult
        A campaign with range spectra (`CampaignResult.has_spectra`).
    events : sequence of EventSpec
        The events (`roadload._schedule_events.parse_event`), distinct names.
    quantile : float, optional
        Design quantile in (0, 1); default the campaign's ``design_quantile``.
    target : {"customer", "envelope"}
        ``customer``: the virtual customer at ``quantile`` of the first criterion, all its
        criteria; ``envelope``: each criterion's own ``quantile`` of the customers' damage.
    slopes : sequence of float
        Basquin slopes matched besides the campaign's β (a slope equal to it is that one).
    weights : mapping of str to float, optional
        Weight of each criterion's squared log errors (default 1; every slope alike).
    directory : Path, optional
        Relative road file names are read from here (default: the working directory).
    roads : mapping of str to EventRoad, optional
        Roads already read, by event name (the service's uploaded profiles); the others are
        read or generated from their specs.
    provenance : mapping, optional
        Added to schedule.json's ``campaign`` (e.g. the result file's name and SHA-256).
    progress : callable, optional
        Called with the fraction done (0 to 1) after the target and after each event's
        simulation (the bulk of the time), and with 1 when solved; an exception it raises
        (a cancellation) stops the planning and propagates.

    Returns
    -------
    ScheduleResult

    Raises
    ------
    ScheduleError
        For no events, duplicate names, a result without spectra, a quantile outside (0, 1),
        an unknown target mode, bad slopes or weights, a road given for no event, a target of
        zero damage, or a quantity no event damages.
    EventError
        For an event whose road cannot be read or generated.
    """
    if not events:
        raise ScheduleError("give at least one event")
    names = [ev.name for ev in events]
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup is not None:
        raise ScheduleError(f"event name {dup!r} is used twice: event names must be distinct")
    if target not in TARGET_MODES:
        raise ScheduleError(f"target must be 'customer' or 'envelope', got {target!r}")
    settings = result.settings
    q = settings.design_quantile if quantile is None else quantile
    if isinstance(q, bool) or not isinstance(q, int | float) or not 0.0 < float(q) < 1.0:
        raise ScheduleError(f"quantile must be a number strictly between 0 and 1, got {q!r}")
    q = float(q)
    if not result.has_spectra:
        why = result.spectra_unavailable
        if why:  # the file has them, but they were not read (no base_dir)
            raise ScheduleError(f"this campaign result carries no range spectra: {why}")
        raise ScheduleError(
            "this campaign result has no range spectra (it was written before campaigns "
            "stored them): re-run the campaign with this release to derive a schedule"
        )
    criteria = tuple(settings.criteria)
    beta = float(settings.basquin_beta)
    asked = _slopes(slopes)
    betas = (beta, *(s for s in asked if s != beta))
    w = _weights(weights, criteria)

    # -- target ---------------------------------------------------------------------------
    first = criteria[0]
    extra = {b: result.customer_damage_at(b) for b in betas[1:]}
    goal = np.empty((len(betas), len(criteria)))
    target_customer: dict[str, Any] | None = None
    if target == "customer":
        idx = int(result.quantile_customer(q, first))
        sim = int(result.customer_simulation[idx])
        for k, c in enumerate(criteria):
            goal[0, k] = float(result.customers[c][idx])
            for b_i, b in enumerate(betas[1:], start=1):
                goal[b_i, k] = float(extra[b][c][idx])
        usage = np.asarray(result.customer_usage_percent[idx], dtype=np.float64)
        speeds = np.asarray(result.simulations.speed_kmh[sim], dtype=np.float64)
        target_customer = {
            "index": idx,
            "simulated_customer": sim,
            "assignment": float(result.population.assignment[idx]),
            "quantile_of": first,
            "usage_percent": {s.key: float(u) for s, u in zip(SITUATIONS, usage, strict=True)},
            "speed_kmh": {s.key: float(v) for s, v in zip(SITUATIONS, speeds, strict=True)},
        }
        spectrum_customers = dict.fromkeys(criteria, idx)
    else:
        for k, c in enumerate(criteria):
            # numpy's default (linear) quantile: that of the campaign's quantile table
            goal[0, k] = float(np.quantile(np.asarray(result.customers[c]), q))
            for b_i, b in enumerate(betas[1:], start=1):
                goal[b_i, k] = float(np.quantile(np.asarray(extra[b][c]), q))
        spectrum_customers = {c: int(result.quantile_customer(q, c)) for c in criteria}
    for b_i, b in enumerate(betas):
        for k, c in enumerate(criteria):
            value = goal[b_i, k]
            if not math.isfinite(value):
                raise ScheduleError(
                    f"the target's {c} damage at beta={b:g} overflows a float: choose a smaller "
                    "slope"
                )
            if value <= 0.0:
                raise ScheduleError(
                    f"the target's {c} damage at beta={b:g} is zero: there is nothing to match"
                )
    target_spectra = {c: result.customer_spectrum(spectrum_customers[c], c) for c in criteria}
    # Steps: the target, one per event, the solve (the events' simulations dominate).
    steps = len(events) + 2
    if progress is not None:
        progress(1 / steps)

    # -- events -----------------------------------------------------------------------------
    bins = [result.spectrum_bins[c] for c in criteria]
    given = dict(roads or {})
    stray = sorted(set(given) - set(names))
    if stray:
        raise ScheduleError(f"a road is given for {stray[0]!r}, which names no event")
    laps = []
    for spec in events:
        road = given.get(spec.name)
        if road is None:
            road = event_road(spec, settings, directory)
        road = _on_campaign_step(road, settings.spatial_step_m)
        laps.append(event_lap(spec, road, result.vehicle, criteria, beta, bins))
        if progress is not None:
            progress((1 + len(laps)) / steps)
    per_lap = np.stack([np.stack([ev.damage_at(b) for b in betas]) for ev in laps])
    if not np.any(per_lap > 0.0):
        raise ScheduleError(
            "every event's damage is zero on every criterion (flat roads?): nothing can "
            "reach the target"
        )
    reached = per_lap.sum(axis=0) > 0.0
    for b_i, b in enumerate(betas):
        for k, c in enumerate(criteria):
            if not reached[b_i, k]:
                raise ScheduleError(
                    f"no event causes any {c} damage at beta={b:g}: add an event that does"
                )

    # -- solve ------------------------------------------------------------------------------
    # Quantities k = (slope, criterion), slope-major; a criterion's weight on every slope.
    t_flat = goal.reshape(-1)
    a_flat = per_lap.reshape(len(laps), -1)
    w_flat = np.tile([w[c] for c in criteria], len(betas))
    continuous = solve_repetitions(t_flat, a_flat, w_flat)
    whole = whole_laps(continuous, t_flat, a_flat, w_flat)
    if progress is not None:
        progress(1.0)

    campaign_settings = settings.to_dict()
    campaign = {
        "region": result.region,
        "seed": result.seed,
        "random_streams": result.random_streams,
        "package_version": result.provenance.get("version"),
        "settings_sha256": _settings_digest(campaign_settings),
        "settings": campaign_settings,
        "vehicle": result.vehicle.to_dict(),
    }
    campaign |= dict(provenance or {})
    return ScheduleResult(
        events=tuple(laps),
        criteria=criteria,
        betas=betas,
        slopes=asked,
        target=goal,
        per_lap=per_lap,
        repetitions=whole,
        repetitions_continuous=np.asarray(continuous, dtype=np.float64),
        weights=w,
        target_mode=target,
        quantile=q,
        target_customer=target_customer,
        target_spectra=target_spectra,
        spectrum_customers=spectrum_customers,
        mileage_km=float(settings.mileage_km),
        campaign=campaign,
    )
