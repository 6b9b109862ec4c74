"""Simulated campaign: N customers × 15 situations × L km of random road (METHOD.md §6).

Random streams
--------------
Every quantity of simulated customer ``s`` is drawn from its own child stream,
``Generator(PCG64(SeedSequence(seed, spawn_key=key)))``, with

=========================  =======================================  ================================
quantity                   key                                      draws
=========================  =======================================  ================================
15 mean speeds             ``(0, s, 0)``                            1 + 15 normals (Gaussian copula)
S0 of situation j, road k  ``(0, s, 1 + j, k, 0)``                  one uniform (inversion)
θ of situation j, road k   ``(0, s, 1 + j, k, 1)``                  one uniform (inversion)
section ratios r_j         ``(0, s, 1 + j, k, 2)``                  one gamma per section
white noise                ``(0, s, 1 + j, k, 3)``                  ziggurat normals
=========================  =======================================  ================================

(`CUSTOMER_STREAM`, `SPEED_STREAM`, `FIRST_SITUATION_STREAM`, `STREAM_QUANTITIES`; k is the road
of the situation, 0..``roads_per_situation`` − 1.) Consequences:

- a customer's numbers depend on the seed and on ``s`` alone: any split of the customers into
  chunks, on any number of processes, gives identical results;
- changing how one quantity is drawn (a truncation bound, a distribution, the number of sections,
  the noise generator) or adding roads k ≥ 1 leaves every other quantity's draws untouched,
  because no quantity reads another one's stream and no draw consumes a random number of values:
  the truncated normals of S0 (> 0) and θ (≥ ``theta_min``) take one uniform each, by inversion
  of the CDF (`roadload._truncated`) — and so do the lognormal and gamma S0 of
  ``s0_distribution``, from the very same uniform — and the speeds one normal per component
  (`roadload._speed.draw_speeds`) — no rejection loop anywhere. (The ratios' *values* depend on
  θ, their gamma shape; their stream does not.)
- `regenerate_road` rebuilds a profile from the same keys, so the drill-down shows the very road
  the campaign simulated.

The population draws use their own key (see ``roadload._population``). The previous release
(edd8a49, schema-1 results) drew S0, θ, the ratios and the noise of situation j from one stream
``(0, s, 1 + j)`` with rejection loops and numpy's normals, and the speeds by whole-vector redraw
(`STREAMS_VERSION` 1); ``regenerate_road(..., streams=1)`` still rebuilds those roads bit for bit.
The two designs' numbers differ within Monte-Carlo spread only.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Final

import numpy as np
import numpy.typing as npt
from scipy import special

from roadload._datasets import RegionDataset
from roadload._fused import RangeBins, default_range_bins, simulate_damage
from roadload._quarter_car import Vehicle, discretize
from roadload._road import RoadProfile, generate_profile, standard_normals
from roadload._settings import VEHICLE_FACTORS, CampaignSettings
from roadload._situations import N_SITUATIONS, SITUATIONS
from roadload._speed import draw_speeds, draw_speeds_v1
from roadload._truncated import open_uniform, truncated_normal_inverse

CUSTOMER_STREAM: Final = 0
"""First spawn-key word of every simulated customer's streams."""

SPEED_STREAM: Final = 0
"""Third spawn-key word of a customer's speed vector: key ``(0, s, 0)``."""

FIRST_SITUATION_STREAM: Final = 1
"""Third spawn-key word of situation 0; situation j uses ``FIRST_SITUATION_STREAM + j``."""

STREAM_QUANTITIES: Final[Mapping[str, int]] = MappingProxyType(
    {"s0": 0, "theta": 1, "section_ratios": 2, "white_noise": 3}
)
"""Last spawn-key word of each quantity of a road: key ``(0, s, 1 + j, k, code)``."""

STREAMS_VERSION: Final = 2
"""Version of the stream design above; 1 is that of release edd8a49 (schema-1 results)."""

MAX_REDRAWS_V1: Final = 10_000
"""Draws of S0 or θ the version-1 rejection loop makes before reporting an error."""

ProgressCallback = Callable[[int], None]
"""Called with the number of situations just finished (1 per simulated profile)."""


class CampaignCancelled(Exception):
    """The caller asked the campaign to stop (checked between situations)."""


class TruncationError(ValueError):
    """A truncated draw (S0 > 0, θ >= theta_min) has no admissible value (σ = 0, mean outside)."""


@dataclass(frozen=True)
class SimulationBlock:
    """Results of a set of simulated customers.

    Attributes
    ----------
    indices : numpy.ndarray of int64, shape (n,)
        Simulated-customer indices s, increasing.
    damage : dict of str to numpy.ndarray, shape (n, 15)
        Pseudo-damage of L km of road per criterion and situation (the sum over the situation's
        k roads of L / k each), (m/s²)^β for the accelerations, m^β for suspension travel, N^β
        for the forces.
    s0 : numpy.ndarray, shape (n, 15), or (n, 15, k) when ``roads_per_situation`` k > 1
        Drawn S0 behind every road (``s0_scale`` applied), m³.
    theta : numpy.ndarray, shape (n, 15), or (n, 15, k) when k > 1
        Drawn θ behind every road.
    speed_kmh : numpy.ndarray, shape (n, 15)
        Drawn mean speed of every customer and situation (shared by its k roads), km/h.
    spectra : dict of str to numpy.ndarray, shape (n, 15, 3, nbins + 2)
        Rainflow range spectrum of L km of road per criterion and situation, summed over the
        situation's k roads: along axis 2 the count Σn, Σn·Δ and Σn·Δ² of the cycles in each
        of ``spectrum_bins[criterion]``'s entries (underflow first, overflow last; see
        `roadload.RangeSpectrum`), in 1, the output unit and its square. Empty for a block
        read from a file written before spectra were counted.
    spectrum_bins : dict of str to RangeBins
        The bins of each criterion's spectra (`default_range_bins`); empty with ``spectra``.
    """

    indices: npt.NDArray[np.int64]
    damage: dict[str, npt.NDArray[np.float64]]
    s0: npt.NDArray[np.float64]
    theta: npt.NDArray[np.float64]
    speed_kmh: npt.NDArray[np.float64]
    spectra: dict[str, npt.NDArray[np.float64]] = field(default_factory=dict)
    spectrum_bins: dict[str, RangeBins] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if set(self.spectra) != set(self.spectrum_bins):
            raise ValueError("spectra and spectrum_bins must name the same criteria")
        if self.spectra and set(self.spectra) != set(self.damage):
            raise ValueError("spectra must be given for every criterion or for none")
        n = int(self.indices.size)
        for c, a in self.spectra.items():
            shape = (n, N_SITUATIONS, 3, self.spectrum_bins[c].n_bins + 2)
            if a.shape != shape:
                raise ValueError(f"spectra of {c}: shape {a.shape}, expected {shape}")

    @property
    def has_spectra(self) -> bool:
        """Whether the block carries range spectra (blocks of older chunk files do not)."""
        return bool(self.spectra)

    @property
    def size(self) -> int:
        """Number of simulated customers in the block."""
        return int(self.indices.size)

    def realised(self) -> dict[str, dict[str, dict[str, float]]]:
        """Return the mean and std of the draws actually made, per situation.

        Returns
        -------
        dict
            ``{situation key: {"S0": {"mean", "std"}, "theta": {...}, "speed_kmh": {...}}}``,
            keyed by `Situation.key` as result.json's ``contributions``; S0 in m³, speed in
            km/h. S0 and θ are taken over the n × k roads, the speed over the n customers; the
            std is that of the draws themselves (``numpy.std``, ddof 0), so it is defined for
            one customer too.
        """
        out: dict[str, dict[str, dict[str, float]]] = {}
        for j, situation in enumerate(SITUATIONS):
            entry = {}
            for name, values in (
                ("S0", self.s0[:, j]),
                ("theta", self.theta[:, j]),
                ("speed_kmh", self.speed_kmh[:, j]),
            ):
                flat = np.asarray(values, dtype=np.float64).reshape(-1)
                entry[name] = {"mean": float(np.mean(flat)), "std": float(np.std(flat))}
            out[situation.key] = entry
        return out

    @staticmethod
    def concatenate(blocks: Iterable[SimulationBlock]) -> SimulationBlock:
        """Merge blocks into one, ordered by customer index.

        The spectra are carried when every block has them, on the same bins; when one block
        has none (a chunk written before spectra were counted), the merged block has none.

        Raises
        ------
        ValueError
            When blocks overlap, carry different criteria, or spectra on different bins.
        """
        parts = sorted(blocks, key=lambda b: int(b.indices[0]) if b.size else -1)
        parts = [b for b in parts if b.size]
        if not parts:
            raise ValueError("no simulated customers to concatenate")
        criteria = list(parts[0].damage)
        if any(list(b.damage) != criteria for b in parts):
            raise ValueError("blocks carry different criteria")
        idx = np.concatenate([b.indices for b in parts])
        order = np.argsort(idx, kind="stable")
        if np.any(np.diff(idx[order]) == 0):
            raise ValueError("blocks overlap: a simulated customer appears twice")

        def cat(arrays: Sequence[npt.NDArray[np.float64]]) -> npt.NDArray[np.float64]:
            return np.concatenate(arrays)[order]

        spectra: dict[str, npt.NDArray[np.float64]] = {}
        bins: dict[str, RangeBins] = {}
        if all(b.has_spectra for b in parts):
            bins = dict(parts[0].spectrum_bins)
            if any(b.spectrum_bins != bins for b in parts):
                raise ValueError("blocks carry spectra on different range bins")
            spectra = {c: cat([b.spectra[c] for b in parts]) for c in criteria}
        return SimulationBlock(
            indices=idx[order],
            damage={c: cat([b.damage[c] for b in parts]) for c in criteria},
            s0=cat([b.s0 for b in parts]),
            theta=cat([b.theta for b in parts]),
            speed_kmh=cat([b.speed_kmh for b in parts]),
            spectra=spectra,
            spectrum_bins=bins,
        )


def road_stream_key(customer: int, situation: int, road: int, quantity: str) -> tuple[int, ...]:
    """Return the spawn key of one quantity of one road (see the module docstring).

    Parameters
    ----------
    customer : int
        Simulated-customer index s (>= 0).
    situation : int
        Situation index j in 0..14.
    road : int
        Road k of the situation (>= 0; 0 while there is one road per situation).
    quantity : str
        A key of `STREAM_QUANTITIES`.
    """
    return (
        CUSTOMER_STREAM,
        customer,
        FIRST_SITUATION_STREAM + situation,
        road,
        STREAM_QUANTITIES[quantity],
    )


def customer_generator(seed: int, customer: int, stream: int, *subkey: int) -> np.random.Generator:
    """Return the generator of one simulated customer's stream.

    Parameters
    ----------
    seed : int
        Campaign seed (>= 0).
    customer : int
        Simulated-customer index s (>= 0).
    stream : int
        `SPEED_STREAM` (0) for the speed vector, ``FIRST_SITUATION_STREAM + j`` for situation j.
    *subkey : int
        Further key words: ``(k, code)`` for quantity ``code`` of road k of the situation.
    """
    key = (CUSTOMER_STREAM, customer, stream, *subkey)
    ss = np.random.SeedSequence(seed, spawn_key=key)
    return np.random.Generator(np.random.PCG64(ss))


def _quantity_generator(
    seed: int, customer: int, situation: int, road: int, quantity: str
) -> np.random.Generator:
    ss = np.random.SeedSequence(
        seed, spawn_key=road_stream_key(customer, situation, road, quantity)
    )
    return np.random.Generator(np.random.PCG64(ss))


def _truncated_normal(
    mean: float, std: float, lower: float, strict: bool, rng: np.random.Generator, what: str
) -> float:
    """Draw N(mean, std²) truncated below at ``lower`` (``> lower`` if strict) from one uniform.

    Inversion, never clipping: clipping would pile probability on the bound, and the tails
    matter — section damage grows like r³, so the smallest θ dominate the top of the population.
    """
    if not (math.isfinite(mean) and math.isfinite(std)) or std < 0.0:
        raise TruncationError(f"{what}: N({mean:g}, {std:g}²) is not a distribution")
    if std == 0.0:
        if mean > lower or (mean == lower and not strict):
            return mean
        raise TruncationError(f"{what}: N({mean:g}, 0) has no value above {lower:g}")
    u = open_uniform(rng)
    x = float(truncated_normal_inverse(mean, std, lower, u, math.log1p(-u)))
    if strict and x <= lower:  # only by rounding, when the bound is far in the lower tail
        x = math.nextafter(lower, math.inf)
    return x


def _inverse_positive(distribution: str, mean: float, std: float, u: float) -> float:
    """Return the ``u``-quantile of the lognormal or gamma law of mean ``mean``, std ``std``.

    Lognormal: σ_ln² = ln(1 + std²/mean²), μ_ln = ln(mean) − σ_ln²/2. Gamma: shape mean²/std²,
    scale std²/mean. Both have exactly the given mean and std. Above u = ½ the upper-tail
    probability 1 − u (exact for such u) is inverted instead of u, so that a level near 1
    keeps its precision; the quantile is increasing in u either way.
    """
    upper = u > 0.5
    if distribution == "lognormal":
        var_ln = math.log1p((std / mean) ** 2)
        z = -float(special.ndtri(1.0 - u)) if upper else float(special.ndtri(u))
        x = math.exp(math.log(mean) - 0.5 * var_ln + math.sqrt(var_ln) * z)
    elif distribution == "gamma":
        shape = (mean / std) ** 2
        scale = std**2 / mean
        g = special.gammainccinv(shape, 1.0 - u) if upper else special.gammaincinv(shape, u)
        x = scale * float(g)
    else:
        raise ValueError(f"unknown S0 distribution {distribution!r}")
    # A small shape puts the lowest levels below the smallest float: S0 must stay > 0.
    return x if x > 0.0 else math.nextafter(0.0, math.inf)


def _draw_s0(
    distribution: str, mean: float, std: float, rng: np.random.Generator, what: str
) -> float:
    """Draw S0 (> 0) with the table's mean and std from one uniform of ``rng`` (by inversion).

    ``"normal"`` is the normal truncated at S0 > 0 (`_truncated_normal`); ``"lognormal"`` and
    ``"gamma"`` have the mean and std exactly (see `_inverse_positive`). All three read the
    same single uniform, so changing the distribution changes the value, never the stream.
    """
    if distribution == "normal":
        return _truncated_normal(mean, std, 0.0, True, rng, what)
    if not (math.isfinite(mean) and math.isfinite(std)) or std < 0.0 or mean <= 0.0:
        raise TruncationError(
            f"{what}: a {distribution} S0 needs a positive mean and a std >= 0 "
            f"(got {mean:g}, {std:g})"
        )
    if std == 0.0:
        return mean
    return _inverse_positive(distribution, mean, std, open_uniform(rng))


def _situation_road(
    dataset: RegionDataset,
    settings: CampaignSettings,
    seed: int,
    customer: int,
    situation: int,
    *,
    road: int = 0,
    dtype: npt.DTypeLike = np.float64,
) -> tuple[float, float, RoadProfile]:
    # dtype only changes the storage of the heights: float32 holds the very values of the
    # single-precision generator, which float64 (for callers who keep the profile) widens.
    # Any road k >= 0 has its keys (the stream tests draw beyond roads_per_situation); the
    # public `regenerate_road` refuses the roads a campaign did not drive.
    if road < 0:
        raise ValueError(f"road index must be >= 0, got {road}")
    road_type = SITUATIONS[situation].road_type
    stats = dataset.road_types[road_type]

    def stream(quantity: str) -> np.random.Generator:
        return _quantity_generator(seed, customer, situation, road, quantity)

    # The scale comes after the draw: the same uniform, so a variant's roads are the base
    # campaign's own roads, only rougher or smoother (× 1.0 leaves every bit as it was).
    s0 = settings.s0_scale * _draw_s0(
        settings.s0_distribution,
        stats.s0_mean,
        stats.s0_std,
        stream("s0"),
        f"S0 of {road_type}",
    )
    theta = _truncated_normal(
        stats.theta_mean,
        stats.theta_std,
        settings.theta_min,
        False,
        stream("theta"),
        f"theta of {road_type}",
    )
    # envelope_m = 0 (the default) is the point contact: generate_profile then makes no
    # multiply at all, so the profile is bit-identical to one generated without the keyword.
    profile = generate_profile(
        s0,
        theta,
        settings.profile_length_m / settings.roads_per_situation,
        stream("section_ratios"),
        spatial_step_m=settings.spatial_step_m,
        band_per_m=settings.band_per_m,
        section_length_m=settings.section_length_m,
        dtype=dtype,
        noise_rng=stream("white_noise"),
        envelope_m=settings.tyre_envelope_m,
    )
    return s0, theta, profile


def _rejection_normal_v1(
    mean: float, std: float, accept: Callable[[float], bool], rng: np.random.Generator, what: str
) -> float:
    # Version 1 (release edd8a49): redraw until accepted, consuming a random number of normals.
    for _ in range(MAX_REDRAWS_V1):
        value = mean + std * float(rng.standard_normal())
        if accept(value):
            return value
    raise TruncationError(
        f"{what}: no acceptable draw from N({mean:g}, {std:g}²) in {MAX_REDRAWS_V1} tries"
    )


def _situation_road_v1(
    dataset: RegionDataset, settings: CampaignSettings, seed: int, customer: int, situation: int
) -> tuple[float, float, RoadProfile]:
    """Rebuild a version-1 road: S0, θ, ratios and numpy normals from ``(0, s, 1 + j)``."""
    road_type = SITUATIONS[situation].road_type
    stats = dataset.road_types[road_type]
    rng = customer_generator(seed, customer, FIRST_SITUATION_STREAM + situation)
    s0 = _rejection_normal_v1(
        stats.s0_mean, stats.s0_std, lambda v: v > 0.0, rng, f"S0 of {road_type}"
    )
    theta_min = settings.theta_min
    theta = _rejection_normal_v1(
        stats.theta_mean, stats.theta_std, lambda v: v >= theta_min, rng, f"theta of {road_type}"
    )
    profile = generate_profile(
        s0,
        theta,
        settings.profile_length_m,
        rng,
        spatial_step_m=settings.spatial_step_m,
        band_per_m=settings.band_per_m,
        section_length_m=settings.section_length_m,
        normals="numpy",
    )
    return s0, theta, profile


def customer_speeds(
    dataset: RegionDataset,
    settings: CampaignSettings,
    seed: int,
    customer: int,
    *,
    streams: int = STREAMS_VERSION,
) -> npt.NDArray[np.float64]:
    """Return the 15 mean speeds of simulated customer ``customer``, km/h.

    ``streams=1`` draws them as release edd8a49 did (whole-vector redraw), for schema-1 results;
    ``speed_scale`` multiplies the speeds of streams 2 only (that release had no such setting,
    so its results all have 1).
    """
    stats = dataset.situation_stats()
    if streams not in (1, 2):
        raise ValueError(f"streams must be 1 or 2, got {streams}")
    draw = draw_speeds if streams == 2 else draw_speeds_v1
    speeds = draw(
        [st.speed_mean_kmh for st in stats],
        [st.speed_std_kmh for st in stats],
        settings.speed_correlation,
        settings.speed_min_kmh,
        customer_generator(seed, customer, SPEED_STREAM),
    )
    if streams == 1:
        return speeds
    # After the truncated draw: the same normals, every speed times the factor (× 1.0 exact).
    scaled: npt.NDArray[np.float64] = speeds * settings.speed_scale
    return scaled


def regenerate_road(
    dataset: RegionDataset,
    settings: CampaignSettings,
    seed: int,
    customer: int,
    situation: int,
    *,
    road: int = 0,
    streams: int = STREAMS_VERSION,
) -> tuple[float, float, float, RoadProfile]:
    """Regenerate the road one simulated customer drove in one situation.

    ``road`` is the road k of the situation, 0..``settings.roads_per_situation`` − 1; each of the
    k roads is L / k long. The profile is built from the same streams and in the same precision
    as in `simulate_customers`, widened to float64.
    ``streams=1`` rebuilds the road of a campaign run by release edd8a49 (schema-1 results: one
    stream per situation, rejection loops, numpy normals); only road 0 exists there.

    Returns
    -------
    s0 : float
        Drawn S0 (``s0_scale`` applied), m³.
    theta : float
        Drawn θ.
    speed_kmh : float
        Drawn mean speed of the situation (shared by its k roads), km/h.
    profile : RoadProfile
        The very profile the campaign simulated (same seed, same streams).

    Raises
    ------
    ValueError
        For a situation, customer or streams out of range, or ``road`` not below
        ``settings.roads_per_situation``.
    """
    if not 0 <= situation < N_SITUATIONS:
        raise ValueError(f"situation must be in 0..{N_SITUATIONS - 1}, got {situation}")
    if customer < 0:
        raise ValueError(f"customer index must be >= 0, got {customer}")
    if streams not in (1, 2):
        raise ValueError(f"streams must be 1 or 2, got {streams}")
    if streams == 1 and road != 0:
        raise ValueError("version-1 streams have one road per situation (road 0)")
    if not 0 <= road < settings.roads_per_situation:
        raise ValueError(
            f"road must be in 0..{settings.roads_per_situation - 1} "
            f"(roads_per_situation {settings.roads_per_situation}), got {road}"
        )
    speed = float(customer_speeds(dataset, settings, seed, customer, streams=streams)[situation])
    if streams == 1:
        s0, theta, profile = _situation_road_v1(dataset, settings, seed, customer, situation)
    else:
        s0, theta, profile = _situation_road(
            dataset, settings, seed, customer, situation, road=road
        )
    return s0, theta, speed, profile


def simulate_customers(
    dataset: RegionDataset,
    vehicle: Vehicle,
    settings: CampaignSettings,
    seed: int,
    indices: Iterable[int],
    *,
    progress: ProgressCallback | None = None,
    should_cancel: Callable[[], bool] | None = None,
) -> SimulationBlock:
    """Simulate the given customers over all 15 situations.

    Only one profile is alive at a time, whatever the campaign size, and the responses are never
    stored: `roadload._fused.simulate_damage` counts them as it simulates, the damage and, in
    the same pass, each criterion's rainflow range spectrum on `default_range_bins` (the
    damage is bit for bit that of the damage-only kernel). Measured on the development machine
    for a 20 km float32 profile, the spectra add 15–24 % to the kernel's time with two criteria
    (about 1.1 ms on 4.5–7 ms) and about 20 % with four, some 6 % of a profile's whole cost
    with its generation (12 ms).

    Parameters
    ----------
    dataset : RegionDataset
        Road, speed and usage statistics of the region.
    vehicle : Vehicle
        Quarter-car parameters (sprung mass per payload): the *effective* vehicle, overrides
        and the settings' vehicle factors already applied (`effective_vehicle`); they are not
        applied again here.
    settings : CampaignSettings
        Campaign settings (criteria, L, Δx, band, β, truncations, S0 distribution and scale,
        roads per situation).
    seed : int
        Campaign seed.
    indices : iterable of int
        Simulated-customer indices to run (any subset of 0..N−1, or beyond).
    progress : callable, optional
        Called with 1 after every simulated profile.
    should_cancel : callable, optional
        Polled between situations; when it returns True, `CampaignCancelled` is raised.

    Returns
    -------
    SimulationBlock
        S0 and θ of shape (n, 15) for one road per situation, (n, 15, k) for k > 1; spectra of
        shape (n, 15, 3, nbins + 2) per criterion, summed over the k roads.
    """
    idx = np.array(sorted(set(int(i) for i in indices)), dtype=np.int64)
    if idx.size and idx[0] < 0:
        raise ValueError("simulated-customer indices must be >= 0")
    n = idx.size
    criteria = settings.criteria
    damage = {c: np.empty((n, N_SITUATIONS)) for c in criteria}
    bins = {c: default_range_bins(c) for c in criteria}
    bin_list = [bins[c] for c in criteria]
    spectra = {c: np.empty((n, N_SITUATIONS, 3, bins[c].n_bins + 2)) for c in criteria}
    roads = settings.roads_per_situation
    s0 = np.empty((n, N_SITUATIONS, roads))
    theta = np.empty((n, N_SITUATIONS, roads))
    speed = np.empty((n, N_SITUATIONS))
    cars = {p: vehicle.quarter_car(p) for p in {s.payload for s in SITUATIONS}}
    for row, customer in enumerate(idx):
        speed[row] = customer_speeds(dataset, settings, seed, int(customer))
        for j, situation in enumerate(SITUATIONS):
            if should_cancel is not None and should_cancel():
                raise CampaignCancelled(f"cancelled before customer {customer}, situation {j}")
            dt = settings.spatial_step_m / (speed[row, j] / 3.6)
            model = discretize(cars[situation.payload], dt, hold="foh")
            for r in range(roads):
                # float32 heights: the generator's own values, read by the fused kernel without
                # a 3.2 MB float64 copy per 20 km (the damage equals that of float64 heights).
                s0[row, j, r], theta[row, j, r], profile = _situation_road(
                    dataset, settings, seed, int(customer), j, road=r, dtype=np.float32
                )
                # One pass: simulation, rainflow counting and binning of every criterion, no
                # response stored.
                values, found = simulate_damage(
                    model,
                    profile.heights,
                    settings.basquin_beta,
                    outputs=criteria,
                    spectra=bin_list,
                )
                for c, criterion in enumerate(criteria):
                    sp = found[c]
                    moments = (sp.counts, sp.range_sums, sp.range_square_sums)
                    # Road 0 is assigned, not added to 0.0, so one road keeps its exact bits.
                    if r == 0:
                        damage[criterion][row, j] = values[c]
                        spectra[criterion][row, j] = moments
                    else:
                        damage[criterion][row, j] += values[c]
                        spectra[criterion][row, j] += moments
                del profile
            if progress is not None:
                progress(1)
    if roads == 1:  # the shape of one road per situation, as before the setting existed
        s0, theta = np.ascontiguousarray(s0[:, :, 0]), np.ascontiguousarray(theta[:, :, 0])
    return SimulationBlock(
        indices=idx,
        damage=damage,
        s0=s0,
        theta=theta,
        speed_kmh=speed,
        spectra=spectra,
        spectrum_bins=bins,
    )


def effective_vehicle(
    vehicle: Vehicle, overrides: Mapping[str, Any] | None, settings: CampaignSettings
) -> Vehicle:
    """Return the vehicle a campaign simulates: vehicle.json, then overrides, then factors.

    The settings' vehicle factors (``sprung_mass_factor`` on every payload's sprung mass,
    ``unsprung_mass_factor``, ``suspension_stiffness_factor``, ``suspension_damping_factor``,
    ``tyre_stiffness_factor``) multiply the parameters after the overrides: an override
    ``{"tyre_stiffness_factor": 1.25}`` and the setting ``tyre_stiffness_factor=1.25`` together
    multiply kt by 1.25 × 1.25 = 1.5625.

    Parameters
    ----------
    vehicle : Vehicle
        The base vehicle (vehicle.json).
    overrides : mapping or None
        Parameter values by vehicle.json key and/or ``tyre_stiffness_factor``, as for
        `Vehicle.with_overrides`; None or empty for none.
    settings : CampaignSettings
        The campaign's settings (their vehicle factors).

    Returns
    -------
    Vehicle
        The effective vehicle, to pass to `simulate_customers` (which applies nothing more).

    Raises
    ------
    ValueError
        On a bad override (see `Vehicle.with_overrides`).
    """
    out = vehicle.with_overrides(overrides) if overrides else vehicle
    factors = {name: float(getattr(settings, name)) for name in VEHICLE_FACTORS}
    if all(f == 1.0 for f in factors.values()):
        return out
    data = out.to_dict()
    data["sprung_mass_kg"] = {
        p: m * factors["sprung_mass_factor"] for p, m in data["sprung_mass_kg"].items()
    }
    data["unsprung_mass_kg"] *= factors["unsprung_mass_factor"]
    data["suspension_stiffness_n_per_m"] *= factors["suspension_stiffness_factor"]
    data["suspension_damping_ns_per_m"] *= factors["suspension_damping_factor"]
    data["tyre_stiffness_n_per_m"] *= factors["tyre_stiffness_factor"]
    return Vehicle.from_dict(data)


def split_indices(n: int, chunks: int) -> list[list[int]]:
    """Split customers 0..n−1 into ``chunks`` contiguous groups of near-equal size."""
    chunks = max(1, min(chunks, n))
    bounds = np.linspace(0, n, chunks + 1).round().astype(int)
    return [list(range(a, b)) for a, b in itertools.pairwise(bounds) if b > a]


def limit_math_threads() -> None:
    """Limit BLAS/OpenMP to one thread in this process, for good.

    The parallelism is across processes. A forked pool process inherits a BLAS thread pool
    sized for the whole machine, whose threads spin between the small matrix products of the
    discretisation: measured on 2 cores, two processes each ran at half speed (50 ms instead of
    22 ms per 20 km profile) until BLAS was limited to one thread.
    """
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)


def warm_up_kernels(vehicle: Vehicle, settings: CampaignSettings) -> None:
    """Load the compiled kernels a campaign uses, for the argument types it uses.

    Called before a pool forks, so every pool process inherits machine code instead of each
    loading it from the on-disk cache (about 0.3 s per process).
    """
    model = discretize(vehicle.quarter_car(SITUATIONS[0].payload), 1e-3, hold="foh")
    # The white-noise kernel, for the float32 buffer the campaign's profiles use.
    standard_normals(np.random.default_rng(0), 16, np.float32)
    # float32, as `simulate_customers` feeds it; simulate_damage compiles one variant per dtype,
    # and the campaign always counts spectra (the spectra kernel, not the damage-only one).
    simulate_damage(
        model,
        np.zeros(16, dtype=np.float32),
        settings.basquin_beta,
        outputs=settings.criteria,
        spectra=[default_range_bins(c) for c in settings.criteria],
    )


def _run_chunk(
    args: tuple[RegionDataset, Vehicle, CampaignSettings, int, list[int]],
) -> SimulationBlock:
    dataset, vehicle, settings, seed, indices = args
    return simulate_customers(dataset, vehicle, settings, seed, indices)


def run_simulations(
    dataset: RegionDataset,
    vehicle: Vehicle,
    settings: CampaignSettings,
    seed: int,
    *,
    workers: int = 1,
    chunks: int | None = None,
    progress: ProgressCallback | None = None,
) -> SimulationBlock:
    """Run all N simulated customers, in ``workers`` processes.

    Parameters
    ----------
    dataset, vehicle, settings, seed
        As for `simulate_customers`.
    workers : int
        Processes; 1 runs in this process.
    chunks : int, optional
        Number of chunks of customers (default: N, one customer per task, which balances 2–8
        processes well). The result does not depend on it.
    progress : callable, optional
        Called with the number of profiles finished.

    Returns
    -------
    SimulationBlock
        All customers 0..N−1.
    """
    n = settings.simulations_per_situation
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    groups = split_indices(n, chunks if chunks is not None else n)
    if workers == 1:
        from threadpoolctl import threadpool_limits

        # In this process, but only for the duration: the caller's own BLAS setting is restored.
        with threadpool_limits(limits=1):
            blocks = [
                simulate_customers(dataset, vehicle, settings, seed, g, progress=progress)
                for g in groups
            ]
        return SimulationBlock.concatenate(blocks)
    warm_up_kernels(vehicle, settings)
    results: list[SimulationBlock] = []
    with ProcessPoolExecutor(
        max_workers=min(workers, len(groups)), initializer=limit_math_threads
    ) as pool:
        futures = {
            pool.submit(_run_chunk, (dataset, vehicle, settings, seed, g)): len(g) for g in groups
        }
        for fut in as_completed(futures):
            results.append(fut.result())
            if progress is not None:
                progress(futures[fut] * N_SITUATIONS)
    return SimulationBlock.concatenate(results)
