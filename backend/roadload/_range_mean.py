"""Range × mean rainflow matrix of one virtual customer, recomputed on demand (issue 14, item 2).

A campaign keeps only range spectra (docs/spectra.md): a range × mean matrix per profile would
multiply the spectra sidecar by the number of mean bins. One customer's matrix is cheap to
rebuild instead: its simulated customer's 15 situations (all ``roads_per_situation`` roads of
each) are regenerated from the campaign's streams (`roadload.regenerate_road`), driven through
the same FOH-sampled quarter car as the campaign drove them, counted (ASTM rainflow, the residue
as half cycles) and binned, and the situations are weighted as the customer's damage and
spectrum are: ``(mileage / L) · Σ_j usage[c, j] · matrix_j``.

What makes the numbers the campaign's own:

- the road: `regenerate_road` builds the float32 profile of `simulate_customers` and widens it
  to float64, which is how the fused kernel reads float32 heights (``simulate_damage``: bit for
  bit ``simulate_discrete(model, u.astype(float64))`` and its rainflow count);
- the model: ``discretize(result.vehicle.quarter_car(payload), Δx / v_j, hold="foh")``,
  ``result.vehicle`` being the effective vehicle the campaign simulated;
- the cycles: ``rainflow_cycles`` of that response, which the campaign's spectra bin
  (``RangeBins.spectrum(rainflow_cycles(y))`` is the kernel's spectrum to the last bit), so the
  matrix summed over its means is the customer's range spectrum re-binned.

Cost: one customer is 15 × k profiles of L / k km, generated and simulated again for one
criterion, and the cycles are kept between the two passes when the mean edges are the default
(24 bytes a cycle). Measured on the development machine (2 cores, busy with other work) at the
defaults, L = 20 km: 0.9 s and a 28 MB peak for sprung_acceleration, 1.1 s and 46 MB for
unsprung_acceleration (more, smaller cycles).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from roadload._campaign import regenerate_road
from roadload._fused import RangeSpectrum
from roadload._quarter_car import OUTPUT_UNITS, discretize, simulate_discrete
from roadload._rainflow import Cycles, OutsidePolicy, cycles_matrix, rainflow_cycles
from roadload._result import CampaignResult, ResultError
from roadload._situations import SITUATIONS

__all__ = [
    "MATRIX_MEAN_BINS",
    "MATRIX_RANGE_PER_DECADE",
    "RangeMeanMatrix",
    "customer_range_mean",
    "matrix_range_edges",
]

FloatArray = npt.NDArray[np.float64]

MATRIX_RANGE_PER_DECADE = 10
"""Range bins a decade of a default matrix: coarser than the spectra's 25, since the matrix
spreads every range bin over the mean bins too; the spectrum keeps the damage-accurate bins."""

MATRIX_MEAN_BINS = 24
"""Equal-width mean bins of a default matrix, over the span of the customer's cycle means."""


@dataclass(frozen=True, eq=False)
class RangeMeanMatrix:
    """Rainflow range × mean matrix of one virtual customer at the target mileage.

    Attributes
    ----------
    range_edges : numpy.ndarray of float64, shape (p + 1,)
        Strictly increasing range bin edges, ``unit``; the first is 0.0 when the customer has
        cycles below the spectra's lowest range edge (the spectra's underflow bin).
    mean_edges : numpy.ndarray of float64, shape (q + 1,)
        Strictly increasing cycle-mean bin edges, ``unit``.
    counts : numpy.ndarray of float64, shape (p, q)
        Cycles over the target mileage with range in bin i and mean in bin j (a half cycle
        counts 0.5 before weighting): ``(mileage / L) · Σ_j usage[c, j] · n_ij``. Bins are
        ``[e_i, e_{i+1})``, the last one of each axis closed (`roadload.cycles_matrix`).
    criterion : str
        The campaign criterion (quarter-car output) counted.
    customer : int
        Virtual-customer index c, 0..M−1.
    unit : str
        Unit of ranges and means (`roadload.OUTPUT_UNITS`): m/s² for the accelerations, N for
        the forces, m for the displacements.

    Notes
    -----
    The arrays are read-only. ``counts.sum(axis=1)`` is the customer's range spectrum on
    ``range_edges`` (`range_counts`); its total is the spectrum's cycle count.
    """

    range_edges: FloatArray
    mean_edges: FloatArray
    counts: FloatArray
    criterion: str
    customer: int
    unit: str

    def __post_init__(self) -> None:
        for name in ("range_edges", "mean_edges", "counts"):
            value = np.array(getattr(self, name), dtype=np.float64)
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        p, q = self.range_edges.size - 1, self.mean_edges.size - 1
        if self.counts.shape != (p, q):
            raise ValueError(
                f"range-mean matrix: counts have shape {self.counts.shape}, "
                f"the edges give ({p}, {q})"
            )

    @property
    def range_counts(self) -> FloatArray:
        """Cycles per range bin over all means, shape (p,): the range spectrum on these edges."""
        out: FloatArray = self.counts.sum(axis=1)
        return out

    @property
    def total(self) -> float:
        """Number of cycles over the target mileage (a half cycle 0.5 before weighting)."""
        return float(self.counts.sum())


def matrix_range_edges(
    spectrum: RangeSpectrum,
    *,
    per_decade: int = MATRIX_RANGE_PER_DECADE,
    max_range: float | None = None,
) -> FloatArray:
    """Return range edges ``per_decade`` a decade spanning the ranges a spectrum holds.

    The edges are ``lower · 10**(k / per_decade)`` (``lower`` the spectrum bins' lowest edge)
    from the last at or below the lower edge of the first non-empty regular bin to the first at
    or above the upper edge of the last non-empty one, so every cycle of the regular bins falls
    inside. With ``per_decade`` dividing the spectrum's own, they are a subset of its edges.

    Parameters
    ----------
    spectrum : RangeSpectrum
        A customer's (or a profile's) spectrum, e.g. `CampaignResult.customer_spectrum`.
    per_decade : int
        Bins a decade, 1 to the spectrum's own.
    max_range : float, optional
        Largest cycle range, output unit: needed only when the overflow entry holds cycles
        (ranges at or above the top spectrum edge, which the spectrum does not bound); it is
        then the last edge.

    Returns
    -------
    numpy.ndarray of float64
        Strictly increasing edges, output unit; 0.0 first when the underflow entry (ranges
        below ``lower``) holds cycles, so that the matrix keeps every cycle.

    Raises
    ------
    ValueError
        For a spectrum without cycles, a bad ``per_decade``, or an overflow without
        ``max_range`` above the top spectrum edge.
    """
    bins = spectrum.bins
    if isinstance(per_decade, bool) or not isinstance(per_decade, int):
        raise ValueError(f"per_decade must be an integer, got {per_decade!r}")
    if not 1 <= per_decade <= bins.per_decade:
        raise ValueError(f"per_decade must be 1 to {bins.per_decade}, got {per_decade}")
    filled = np.flatnonzero(spectrum.counts > 0.0)
    if filled.size == 0:
        raise ValueError("the spectrum holds no cycles: there is no range span to bin")
    n = bins.n_bins
    regular = filled[(filled >= 1) & (filled <= n)]
    edges: list[float] = []
    if regular.size:
        # Spectrum entry i (1..n) is [edges[i-1], edges[i]); in integers, so that a coarse edge
        # equal to a fine one is computed from the same exponent and is the same float.
        k_lo = ((int(regular[0]) - 1) * per_decade) // bins.per_decade
        k_hi = -((-int(regular[-1]) * per_decade) // bins.per_decade)
        k = np.arange(k_lo, k_hi + 1)
        edges = [float(e) for e in bins.lower * 10.0 ** (k / per_decade)]
    if spectrum.counts[0] > 0.0:
        edges = [0.0, *(edges or [bins.lower])]
    if spectrum.counts[-1] > 0.0:
        top = float(bins.edges[-1])
        if max_range is None or not max_range > top:
            raise ValueError(
                f"the spectrum has {spectrum.counts[-1]:g} cycles at or above its top edge "
                f"{top:g}: give max_range, the largest cycle range, above it"
            )
        if not edges:
            edges = [top]
        if max_range > edges[-1]:
            edges.append(float(max_range))
    return np.asarray(edges, dtype=np.float64)


def _situation_cycles(
    result: CampaignResult, simulation: int, criterion: str, usage: FloatArray
) -> Iterator[tuple[int, Cycles]]:
    """Yield ``(j, cycles)`` of every situation the customer uses, its k roads joined.

    The campaign counts each of a situation's k roads on its own (each starts at rest, each has
    its residue) and sums their spectra; joining their cycles is that sum.
    """
    settings = result.settings
    cars = {p: result.vehicle.quarter_car(p) for p in {s.payload for s in SITUATIONS}}
    for j, situation in enumerate(SITUATIONS):
        # A situation of zero usage weighs nothing: not simulated.
        if not usage[j] > 0.0:
            continue
        parts = []
        model = None
        for road in range(settings.roads_per_situation):
            _, _, speed, profile = regenerate_road(
                result.dataset,
                settings,
                result.seed,
                simulation,
                j,
                road=road,
                streams=result.random_streams,
            )
            if model is None:  # the speed, so the model, is the situation's, shared by its roads
                dt = settings.spatial_step_m / (speed / 3.6)
                model = discretize(cars[situation.payload], dt, hold="foh")
            y = simulate_discrete(model, profile.heights, outputs=(criterion,))
            parts.append(rainflow_cycles(y[:, 0]))
        yield j, Cycles.concatenate(parts)


def _mean_edges(cycles: list[Cycles], top_range: float) -> FloatArray:
    """Return `MATRIX_MEAN_BINS` equal bins over the span of the cycles' means."""
    means = [c.means for c in cycles if len(c)]
    lo = min(float(m.min()) for m in means)
    hi = max(float(m.max()) for m in means)
    if not hi > lo:
        # One mean value (a single cycle, a constant road): a span of the cycles' scale.
        half = 0.5 * max(abs(lo), top_range, math.ulp(1.0))
        lo, hi = lo - half, hi + half
    return np.linspace(lo, hi, MATRIX_MEAN_BINS + 1)


def customer_range_mean(
    result: CampaignResult,
    customer: int,
    criterion: str,
    *,
    range_edges: npt.ArrayLike | None = None,
    mean_edges: npt.ArrayLike | None = None,
    outside: OutsidePolicy = "raise",
) -> RangeMeanMatrix:
    """Return virtual customer ``customer``'s range × mean rainflow matrix at the target mileage.

    Recomputed on demand (the campaign stores range spectra only): the customer's simulated
    customer s_c's roads of every situation it uses are regenerated, simulated and counted as
    the campaign did (module docstring), each situation weighted by ``usage[c, j] · mileage / L``
    as `CampaignResult.customer_spectrum` weights its spectra.

    Parameters
    ----------
    result : CampaignResult
        A campaign's result; its dataset, settings, seed, streams and effective vehicle are
        those the roads are rebuilt and driven with.
    customer : int
        Virtual-customer index c, 0..M−1 (e.g. `CampaignResult.quantile_customer`).
    criterion : str
        One of the campaign's criteria.
    range_edges : array_like of float, shape (p + 1,), optional
        Range bin edges, output unit. Default: `matrix_range_edges` of the customer's spectrum,
        10 a decade over the span its cycles reach (0.0 first when some lie below the spectra's
        lowest edge), so that the matrix holds every cycle, then cut to the first and last rows
        that hold cycles; this needs the result's spectra.
    mean_edges : array_like of float, shape (q + 1,), optional
        Mean bin edges, output unit. Default: 24 equal bins from the smallest to the largest
        cycle mean of the situations the customer uses (a first pass over its cycles).
    outside : {"raise", "drop"}
        Cycles outside given edges raise ``ValueError`` or are left out (`cycles_matrix`).
        The default edges hold every cycle.

    Returns
    -------
    RangeMeanMatrix
        Counts over the target mileage per (range, mean) bin.

    Raises
    ------
    ValueError
        An unknown criterion, a customer outside 0..M−1, bad edges, or (``outside="raise"``)
        a cycle outside given edges.
    ResultError
        Default range edges asked of a result without spectra.

    Notes
    -----
    ``counts.sum(axis=1)`` equals the customer's spectrum (`CampaignResult.customer_spectrum`)
    re-binned on ``range_edges`` up to rounding of the weights when the edges are a subset of
    the spectrum's bin edges (the cycles are the very ones the spectrum counted), and its total
    equals the spectrum's cycle count with the default edges.
    """
    settings = result.settings
    if criterion not in settings.criteria:
        raise ValueError(
            f"criterion must be one of {', '.join(settings.criteria)}, got {criterion!r}"
        )
    m = int(result.population.assignment.shape[0])
    if isinstance(customer, bool) or not 0 <= int(customer) < m:
        raise ValueError(f"customer must be in 0..{m - 1}, got {customer!r}")
    c = int(customer)
    spectrum = None
    if range_edges is None:
        if not result.has_spectra:
            raise ResultError(
                "default range edges come from the customer's range spectrum, and this result "
                "holds none: give range_edges"
            )
        spectrum = result.customer_spectrum(c, criterion)
    s = int(result.customer_simulation[c])
    usage = np.asarray(result._usage_fractions(c), dtype=np.float64)

    def stack(
        edges_r: npt.ArrayLike, edges_m: npt.ArrayLike, found: Iterator[tuple[int, Cycles]]
    ) -> FloatArray:
        total: FloatArray | None = None
        for j, cycles in found:
            term = usage[j] * cycles_matrix(cycles, edges_r, edges_m, outside=outside)
            total = term if total is None else total + term
        assert total is not None  # usage sums to 1: some situation is used
        # Usage first, the mileage factor last: customer_spectrum's order of the two products.
        out: FloatArray = result.scale * total
        return out

    if range_edges is not None and mean_edges is not None:
        # Both given: one pass, each situation's cycles dropped once binned.
        counts = stack(range_edges, mean_edges, _situation_cycles(result, s, criterion, usage))
        r_edges, m_edges = range_edges, mean_edges
    else:
        kept = list(_situation_cycles(result, s, criterion, usage))
        cycles = [cy for _, cy in kept]
        largest = max((float(cy.ranges.max()) for cy in cycles if len(cy)), default=0.0)
        if spectrum is not None:
            r_edges = matrix_range_edges(spectrum, max_range=largest)
        else:
            r_edges = np.asarray(range_edges, dtype=np.float64)
        if mean_edges is None:
            if not any(len(cy) for cy in cycles):
                raise ValueError(f"customer {c} has no {criterion} cycles: no mean span to bin")
            top = float(np.max(r_edges)) if np.size(r_edges) else 0.0
            m_edges = _mean_edges(cycles, top)
        else:
            m_edges = mean_edges
        counts = stack(r_edges, m_edges, iter(kept))
        if spectrum is not None:
            # A spectrum bin that straddles a coarse edge can leave the end rows empty: the
            # default axis stops at the first and last rows the cycles reach.
            rows = np.flatnonzero(counts.sum(axis=1) > 0.0)
            if rows.size:
                counts = counts[rows[0] : rows[-1] + 1]
                r_edges = np.asarray(r_edges)[rows[0] : rows[-1] + 2]
    return RangeMeanMatrix(
        range_edges=np.asarray(r_edges, dtype=np.float64),
        mean_edges=np.asarray(m_edges, dtype=np.float64),
        counts=counts,
        criterion=criterion,
        customer=c,
        unit=OUTPUT_UNITS.get(criterion, "signal unit"),
    )
