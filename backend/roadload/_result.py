"""A campaign's result: simulations, population, quantiles, intervals — and its result.json."""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import secrets
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import IO, Any

import numpy as np
import numpy.typing as npt
import orjson

from roadload._campaign import (
    ProgressCallback,
    SimulationBlock,
    effective_vehicle,
    run_simulations,
)
from roadload._datasets import RegionDataset
from roadload._fused import RangeBins, RangeSpectrum
from roadload._population import (
    CONVERGENCE_STREAM,
    Interval,
    PopulationDraws,
    bootstrap_quantile,
    campaign_bootstrap_plan,
    convergence_curve,
    convergence_sizes,
    customer_damage,
    damage_contributions,
    draw_population,
    percentile_interval,
    quantile_table,
    stream_generator,
)
from roadload._quarter_car import Vehicle
from roadload._settings import CampaignSettings
from roadload._situations import N_SITUATIONS, SITUATIONS
from roadload._version import __version__

SCHEMA_VERSION = 2
"""Schema of the result.json this release writes; `READABLE_SCHEMA_VERSIONS` are read."""

READABLE_SCHEMA_VERSIONS = (1, 2)
"""Schema 1 is the previous release's; every one of its keys keeps its meaning in schema 2."""

RANDOM_STREAMS = 2
"""Design of the random streams this release draws from (schema-1 results used streams 1)."""

INLINE_CUSTOMERS_MAX = 100_000
"""Above this many virtual customers the per-customer arrays go to a binary sidecar."""

SIDECAR_SUFFIX = ".customers.bin"
"""The sidecar of ``result.json`` is ``result.json.customers.bin``, in the same directory."""

SPECTRA_SIDECAR_SUFFIX = ".spectra.bin"
"""The range spectra of ``result.json`` are in ``result.json.spectra.bin``, beside it."""

SPECTRUM_QUANTITIES = ("counts", "range_sums", "range_sq_sums")
"""The three sums along axis 2 of every stored spectrum: Σn, Σn·Δ and Σn·Δ² per bin."""

SIDECAR_ALIGNMENT = 64
"""Byte alignment of every array in the sidecar (a cache line; any dtype's alignment divides it)."""

CONVERGENCE_REPLICATES = 200
"""Bootstrap replicates per point of the convergence curve (a curve needs less than a table)."""

USAGE_MODEL_LABELS = {
    "dirichlet": "dirichlet: shares ~ Dirichlet(usage_concentration × mean table); roadload's own "
    "model, the dataset holds only the mean usage table",
    "survey": "survey: each virtual customer takes one individual survey answer",
}


class ResultError(ValueError):
    """A result file is not a roadload campaign result, or is damaged."""


# -- per-customer arrays and their sidecar -----------------------------------------------------
# The four per-customer keys of result.json; above INLINE_CUSTOMERS_MAX they live in the sidecar.
_SIDECAR_DTYPES = {
    "customers": "<f8",
    "customer_simulation": "<i8",
    "customer_assignment": "<f8",
    "customer_usage_percent": "<f8",
}


def sidecar_name(result_name: str) -> str:
    """Return the sidecar's file name for a result file name.

    ``result.json`` → ``result.json.customers.bin``; the sidecar sits in the same directory.
    """
    return result_name + SIDECAR_SUFFIX


def spectra_sidecar_name(result_name: str) -> str:
    """Return the spectra sidecar's file name: ``result.json`` → ``result.json.spectra.bin``."""
    return result_name + SPECTRA_SIDECAR_SUFFIX


def _aligned(n: int) -> int:
    return -(-n // SIDECAR_ALIGNMENT) * SIDECAR_ALIGNMENT


@dataclass(frozen=True)
class CustomerArrays:
    """The per-customer arrays of a result, laid out as its binary sidecar.

    The file is the arrays' raw little-endian, C-ordered bytes back to back, each starting at a
    multiple of `SIDECAR_ALIGNMENT` bytes (zero padding between); result.json's
    ``customer_arrays`` (`manifest`) names the file and gives each array's dtype, shape and
    offset, with the file's size and SHA-256.

    Attributes
    ----------
    file : str
        Sidecar file name (a base name: it sits next to result.json).
    arrays : tuple of (str, numpy.ndarray)
        Manifest name and array, in file order; little-endian and C-contiguous.
    """

    file: str
    arrays: tuple[tuple[str, npt.NDArray[Any]], ...]

    @functools.cached_property
    def offsets(self) -> tuple[int, ...]:
        """Byte offset of every array in the file."""
        out, end = [], 0
        for _, a in self.arrays:
            start = _aligned(end)
            out.append(start)
            end = start + a.nbytes
        return tuple(out)

    @property
    def nbytes(self) -> int:
        """Size of the sidecar file, bytes."""
        if not self.arrays:
            return 0
        return self.offsets[-1] + self.arrays[-1][1].nbytes

    def _chunks(self) -> list[memoryview | bytes]:
        # Views of the arrays' own buffers and the padding: nothing M-long is copied.
        out: list[memoryview | bytes] = []
        pos = 0
        for (_, a), start in zip(self.arrays, self.offsets, strict=True):
            if start > pos:
                out.append(bytes(start - pos))
            out.append(a.reshape(-1).view(np.uint8).data)
            pos = start + a.nbytes
        return out

    @functools.cached_property
    def sha256(self) -> str:
        """SHA-256 of the file's bytes, hex."""
        digest = hashlib.sha256()
        for chunk in self._chunks():
            digest.update(chunk)
        return digest.hexdigest()

    def manifest(self) -> dict[str, Any]:
        """Return result.json's ``customer_arrays`` entry describing this sidecar."""
        return {
            "file": self.file,
            "bytes": self.nbytes,
            "sha256": self.sha256,
            "arrays": {
                name: {"dtype": a.dtype.str, "shape": list(a.shape), "offset": offset}
                for (name, a), offset in zip(self.arrays, self.offsets, strict=True)
            },
        }

    def write(self, stream: IO[bytes]) -> None:
        """Write the sidecar's bytes to a binary stream (the caller makes it durable)."""
        for chunk in self._chunks():
            stream.write(chunk)


def _map_file(
    manifest: Any, base_dir: Path, member: str, kind: str, *, verify: bool
) -> npt.NDArray[np.uint8]:
    """Map the sidecar a manifest names read-only, after checking its name, size (and hash)."""
    if not isinstance(manifest, Mapping):
        raise ResultError(f"damaged result document: {member} is not an object")
    name = manifest["file"]
    # A bare file name only: a document must not point the reader anywhere else on the disk.
    if not isinstance(name, str) or name in ("", ".", "..") or "/" in name or "\\" in name:
        raise ResultError(f"{member}.file must be a file name, got {name!r}")
    path = base_dir / name
    expected = manifest["bytes"]
    if not isinstance(expected, int) or isinstance(expected, bool) or expected <= 0:
        raise ResultError(f"{member}.bytes must be a positive whole number, got {expected!r}")
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise ResultError(f"{path}: the {kind} sidecar named by result.json is missing") from None
    if size != expected:
        raise ResultError(
            f"{path}: sidecar of {size} bytes where result.json says {expected} "
            "(an incomplete copy, or the sidecar of another result)"
        )
    mapped = np.memmap(path, dtype=np.uint8, mode="r", shape=(size,))
    if verify:
        digest = hashlib.sha256(mapped.data).hexdigest()
        if digest != manifest["sha256"]:
            raise ResultError(f"{path}: sidecar SHA-256 {digest} differs from result.json's")
    return mapped


def _sidecar_present(manifest: Any, base_dir: Path) -> bool:
    """Return whether the file a sidecar manifest names exists.

    A bad name counts as present, so that `_map_file` refuses it.
    """
    name = manifest.get("file") if isinstance(manifest, Mapping) else None
    if not isinstance(name, str) or name in ("", ".", "..") or "/" in name or "\\" in name:
        return True
    return (base_dir / name).exists()


def _mapped_array(
    mapped: npt.NDArray[np.uint8], spec: Any, key: str, dtype: str, shape: tuple[int, ...]
) -> npt.NDArray[Any]:
    """Return one array of a mapped sidecar as a read-only view, after checking its spec."""
    got, offset = spec["dtype"], spec["offset"]
    if got != dtype:
        raise ResultError(f"sidecar array {key}: dtype {got!r}, expected {dtype!r}")
    if tuple(spec["shape"]) != shape:
        raise ResultError(f"sidecar array {key}: shape {tuple(spec['shape'])}, expected {shape}")
    nbytes = math.prod(shape) * np.dtype(dtype).itemsize
    if not isinstance(offset, int) or offset < 0 or offset + nbytes > mapped.shape[0]:
        raise ResultError(f"sidecar array {key}: offset {offset!r} outside the file")
    # np.asarray: a plain read-only ndarray view of the mapping (no copy, no read yet).
    return np.asarray(mapped[offset : offset + nbytes]).view(np.dtype(dtype)).reshape(shape)


def _map_sidecar(
    manifest: Any, base_dir: Path, criteria: tuple[str, ...], m: int, *, verify: bool
) -> dict[str, npt.NDArray[Any]]:
    """Map a sidecar read-only and return its arrays by manifest name (views, nothing read)."""
    mapped = _map_file(manifest, base_dir, "customer_arrays", "customer-array", verify=verify)
    specs = manifest["arrays"]
    wanted = {f"customers/{c}": ("customers", (m,)) for c in criteria} | {
        "customer_simulation": ("customer_simulation", (m,)),
        "customer_assignment": ("customer_assignment", (m,)),
        "customer_usage_percent": ("customer_usage_percent", (m, N_SITUATIONS)),
    }
    return {
        key: _mapped_array(mapped, specs[key], key, _SIDECAR_DTYPES[kind], shape)
        for key, (kind, shape) in wanted.items()
    }


def _spectrum_bins_from(entry: Any, criterion: str) -> RangeBins:
    """Return the `RangeBins` of one criterion from result.json's ``spectra.bins``."""
    if not isinstance(entry, Mapping):
        raise ResultError(f"spectra.bins.{criterion} is not an object")
    per_decade = entry["per_decade"]
    if not isinstance(per_decade, int) or isinstance(per_decade, bool):
        raise ResultError(f"spectra.bins.{criterion}.per_decade must be a whole number")
    try:
        return RangeBins(float(entry["lower"]), float(entry["upper"]), per_decade)
    except ValueError as exc:
        raise ResultError(f"spectra.bins.{criterion}: {exc}") from None


def _map_spectra(
    manifest: Any, base_dir: Path, criteria: tuple[str, ...], n: int, *, verify: bool
) -> tuple[dict[str, npt.NDArray[np.float64]], dict[str, RangeBins]]:
    """Map the spectra sidecar read-only: per criterion its (n, 15, 3, nbins + 2) view and bins."""
    mapped = _map_file(manifest, base_dir, "spectra", "spectra", verify=verify)
    if list(manifest["quantities"]) != list(SPECTRUM_QUANTITIES):
        raise ResultError(
            f"spectra.quantities {manifest['quantities']!r}, expected {list(SPECTRUM_QUANTITIES)}"
        )
    bins = {c: _spectrum_bins_from(manifest["bins"][c], c) for c in criteria}
    spectra = {
        c: _mapped_array(
            mapped, manifest["arrays"][c], c, "<f8", (n, N_SITUATIONS, 3, bins[c].n_bins + 2)
        )
        for c in criteria
    }
    return spectra, bins


_SPECTRA_BLOCK = 4096
"""Spectra per block of `spectra_damage` (4096 × 177 entries: about 6 MB per temporary)."""


def spectra_damage(moments: npt.ArrayLike, beta: float) -> npt.NDArray[np.float64]:
    """Return the pseudo-damage of stored spectra at any Basquin exponent, vectorised.

    `RangeSpectrum.damage` with ``method="mean"`` on every spectrum of an array at once.

    Parameters
    ----------
    moments : array_like, shape (..., 3, nbins + 2)
        Spectra as a result stores them: Σn, Σn·Δ and Σn·Δ² per bin along axis −2.
    beta : float
        Basquin exponent β ≥ 0.

    Returns
    -------
    numpy.ndarray, shape (...)
        ``Σ nᵢ Δᵢ^β`` estimated from each bin's count, mean and spread, in (output unit)^β.
    """
    b = float(beta)
    if not math.isfinite(b) or b < 0.0:
        raise ValueError(f"beta must be a finite number >= 0, got {beta!r}")
    a = np.asarray(moments, dtype=np.float64)
    if a.ndim < 2 or a.shape[-2] != 3:
        raise ValueError(f"spectra must have shape (..., 3, nbins + 2), got {a.shape}")
    lead = a.shape[:-2]
    flat = a.reshape(-1, 3, a.shape[-1])
    out = np.empty(flat.shape[0])
    # Blocks of spectra: the temporaries stay a few MB whatever N is.
    for start in range(0, flat.shape[0], _SPECTRA_BLOCK):
        part = np.asarray(flat[start : start + _SPECTRA_BLOCK])
        c, s1, s2 = part[:, 0], part[:, 1], part[:, 2]
        # The very operations of RangeSpectrum.damage, row by row (one spectrum per row).
        used = c > 0.0
        safe = np.where(used, c, 1.0)
        mean = np.where(used, s1 / safe, 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            rel_var = np.where(mean > 0.0, s2 / safe / (mean * mean) - 1.0, 0.0)
        terms = c * mean**b * (1.0 + 0.5 * b * (b - 1.0) * np.maximum(rel_var, 0.0))
        out[start : start + part.shape[0]] = np.sum(terms, axis=-1)
    return out.reshape(lead)


class _StoredPopulation(PopulationDraws):
    """A population mapped from a sidecar.

    Its arrays stay on disk until used: usage is stored in percent, so the fractions are computed
    on first use only, and the stored simulation index is returned for the campaign's own N.
    """

    usage_percent: npt.NDArray[np.float64]
    n_simulated: int
    stored_index: npt.NDArray[np.int64]

    def __init__(
        self,
        assignment: npt.NDArray[np.float64],
        usage_percent: npt.NDArray[np.float64],
        n_simulated: int,
        stored_index: npt.NDArray[np.int64],
    ) -> None:
        # PopulationDraws is frozen: set the attributes the way its own __init__ does.
        object.__setattr__(self, "assignment", assignment)
        object.__setattr__(self, "usage_percent", usage_percent)
        object.__setattr__(self, "n_simulated", n_simulated)
        object.__setattr__(self, "stored_index", stored_index)

    @functools.cached_property
    def usage(self) -> npt.NDArray[np.float64]:
        """Usage shares as fractions, shape (M, 15) (computed from the percent on first use)."""
        return self.usage_percent / 100.0

    def simulation_index(self, n_simulated: int) -> npt.NDArray[np.int64]:
        """Return s_c: the stored one for the campaign's N, derived for any other n."""
        if n_simulated == self.n_simulated:
            return self.stored_index
        return super().simulation_index(n_simulated)


def _check_finite(value: Any, where: str = "") -> None:
    """Refuse NaN and infinities anywhere in a document, as ``json.dumps(allow_nan=False)`` does.

    orjson would write them as null, silently; result.json has never held either.
    """
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f" and not np.isfinite(value).all():
            raise ValueError(f"Out of range float values are not JSON compliant: {where}")
    elif isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"Out of range float values are not JSON compliant: {where} = {value}")
    elif isinstance(value, Mapping):
        for k, v in value.items():
            _check_finite(v, f"{where}.{k}" if where else str(k))
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            _check_finite(v, f"{where}[{i}]")


def encode_document(doc: Mapping[str, Any]) -> bytes:
    """Return a result document as compact UTF-8 JSON (numpy arrays written directly).

    Floats are written in their shortest form that reads back to the same float64.

    Raises
    ------
    ValueError
        When the document holds NaN or an infinity.
    """
    _check_finite(doc)
    try:
        return orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY)
    except orjson.JSONEncodeError:
        # orjson stops at 64-bit integers (a CLI seed may be larger): the standard library
        # writes what it always wrote, only slower.
        return json.dumps(doc, allow_nan=False, default=_json_default).encode("utf-8")


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    raise TypeError(f"Object of type {type(value).__name__} is not JSON serializable")


def _durable_write(target: Path, write: Callable[[IO[bytes]], None]) -> None:
    """Write a file under a unique temporary name, fsync it, rename it into place."""
    tmp = target.with_name(f"{target.name}.{secrets.token_hex(6)}.part")
    # O_EXCL: the name is ours alone; mode 0o666 lets the umask decide, as open() would.
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    try:
        with os.fdopen(fd, "wb") as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _fsync_directory(directory: Path) -> None:
    """Make the renames in a directory durable (POSIX; Windows has no directory handles)."""
    if os.name != "posix":
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@dataclass(frozen=True)
class CampaignResult:
    """Everything a campaign produced.

    Attributes
    ----------
    region : str
        Region name.
    seed : int
        Campaign seed; the same seed and inputs give the same numbers.
    settings : CampaignSettings
        Settings with the region-dependent defaults resolved.
    vehicle : Vehicle
        Effective vehicle (overrides, then the settings' vehicle factors applied).
    vehicle_overrides : dict
        Overrides as given, e.g. ``{"tyre_stiffness_factor": 1.25}``.
    dataset : RegionDataset
        The inputs the campaign used (a result reports its own inputs).
    simulations : SimulationBlock
        Pseudo-damage per simulated customer and situation, and the draws behind them.
    population : PopulationDraws
        The virtual customers' assignment and usage.
    customers : dict of str to numpy.ndarray, shape (M,)
        Damage of every virtual customer at the target mileage, per criterion.
    quantiles : dict
        Criterion → quantile key → damage.
    design_quantile_interval : dict of str to Interval
        Bootstrap interval of the design-quantile damage, per criterion.
    convergence : dict
        Criterion → rows ``{n, estimate, low, high}``.
    contributions : dict of str to numpy.ndarray, shape (15,)
        Each situation's share of the population damage, per criterion.
    provenance : dict
        Package version, dataset source, timings.
    random_streams : int
        Design of the random streams the draws came from: `RANDOM_STREAMS` for a result of this
        release, 1 for one read from a schema-1 file (its roads cannot be rebuilt by streams 2).
    spectra_unavailable : str or None
        Why a result whose file has spectra carries none (read by `from_dict` without
        ``base_dir``); None otherwise. The spectra methods say it in their error.

    Notes
    -----
    The range spectra of the simulated profiles are ``simulations.spectra`` (`has_spectra`):
    from them `profile_damage_at` and `customer_damage_at` give the damage at any Basquin
    exponent, `customer_spectrum` a virtual customer's spectrum at the target mileage. Results
    written before spectra were counted (schema 1, earlier schema 2) have none; the spectra
    methods then raise `ResultError`.
    """

    region: str
    seed: int
    settings: CampaignSettings
    vehicle: Vehicle
    vehicle_overrides: dict[str, Any]
    dataset: RegionDataset
    simulations: SimulationBlock
    population: PopulationDraws
    customers: dict[str, npt.NDArray[np.float64]]
    quantiles: dict[str, dict[str, float]]
    design_quantile_interval: dict[str, Interval]
    convergence: dict[str, list[dict[str, float]]]
    contributions: dict[str, npt.NDArray[np.float64]]
    provenance: dict[str, Any] = field(default_factory=dict)
    random_streams: int = RANDOM_STREAMS
    spectra_unavailable: str | None = field(default=None, compare=False)

    @property
    def customer_simulation(self) -> npt.NDArray[np.int64]:
        """s_c of every virtual customer, shape (M,) (the stored one when read from a sidecar)."""
        return self.population.simulation_index(self.settings.simulations_per_situation)

    @property
    def customer_usage_percent(self) -> npt.NDArray[np.float64]:
        """Usage of every virtual customer, percent, shape (M, 15) (as result.json stores it).

        Read from a sidecar, this is the mapped array itself: slicing it reads only the slice.
        """
        if isinstance(self.population, _StoredPopulation):
            return self.population.usage_percent
        return 100.0 * self.population.usage

    @property
    def realised(self) -> dict[str, dict[str, dict[str, float]]]:
        """Mean and std of the S0, θ and speeds drawn, per situation (`SimulationBlock.realised`).

        result.json writes it as ``realised``; it is always recomputed from the draws, so a
        file written before the key existed reads the same.
        """
        return self.simulations.realised()

    @property
    def scale(self) -> float:
        """Return mileage / L: profiles of length L extrapolated to the target mileage."""
        return self.settings.mileage_km / self.settings.profile_length_km

    # -- range spectra ----------------------------------------------------------------------
    @property
    def has_spectra(self) -> bool:
        """Whether the result holds the range spectra of its simulated profiles."""
        return self.simulations.has_spectra

    def _need_spectra(self, criterion: str | None = None) -> None:
        if not self.simulations.has_spectra:
            why = self.spectra_unavailable or (
                "it was written before campaigns stored spectra (or by a run without them)"
            )
            raise ResultError(f"this result holds no rainflow range spectra: {why}")
        if criterion is not None and criterion not in self.simulations.spectra:
            raise ValueError(
                f"criterion must be one of {', '.join(self.simulations.spectra)}, got {criterion!r}"
            )

    @property
    def spectrum_bins(self) -> dict[str, RangeBins]:
        """Range bins of each criterion's spectra.

        Raises
        ------
        ResultError
            When the result holds no spectra (`has_spectra` False).
        """
        self._need_spectra()
        return dict(self.simulations.spectrum_bins)

    def profile_spectra(self, criterion: str) -> npt.NDArray[np.float64]:
        """Return the spectra of every simulated profile of one criterion.

        Returns
        -------
        numpy.ndarray of float64, shape (N, 15, 3, nbins + 2)
            Per simulated customer and situation (L km, summed over the situation's roads),
            the Σn, Σn·Δ and Σn·Δ² of its cycles in each entry of ``spectrum_bins[criterion]``
            (`SPECTRUM_QUANTITIES`); memory-mapped and read-only for a loaded result.

        Raises
        ------
        ResultError
            When the result holds no spectra.
        ValueError
            For a criterion the campaign did not count.
        """
        self._need_spectra(criterion)
        return self.simulations.spectra[criterion]

    def profile_spectrum(self, criterion: str, simulation: int, situation: int) -> RangeSpectrum:
        """Return the spectrum of one simulated profile (customer s, situation j; L km).

        Raises
        ------
        ResultError
            When the result holds no spectra.
        ValueError
            For an unknown criterion, or ``simulation`` / ``situation`` out of range.
        """
        self._need_spectra(criterion)
        n = self.settings.simulations_per_situation
        if not 0 <= simulation < n:
            raise ValueError(f"simulation must be in 0..{n - 1}, got {simulation}")
        if not 0 <= situation < N_SITUATIONS:
            raise ValueError(f"situation must be in 0..{N_SITUATIONS - 1}, got {situation}")
        counts, sums, squares = self.simulations.spectra[criterion][simulation, situation]
        return RangeSpectrum(self.simulations.spectrum_bins[criterion], counts, sums, squares)

    def profile_damage_at(self, beta: float) -> dict[str, npt.NDArray[np.float64]]:
        """Return every simulated profile's pseudo-damage at Basquin exponent ``beta``.

        At the campaign's own β (``settings.basquin_beta``) this is the stored damage, exact;
        at any other, the estimate from the spectra (`spectra_damage`, the semantics of
        `RangeSpectrum.damage`), within the binning error docs/spectra.md gives.

        Returns
        -------
        dict of str to numpy.ndarray, shape (N, 15)
            Per criterion, in (output unit)^β.

        Raises
        ------
        ResultError
            When the result holds no spectra.
        ValueError
            For a β that is not a finite number >= 0.
        """
        self._need_spectra()
        b = float(beta)
        if not math.isfinite(b) or b < 0.0:
            raise ValueError(f"beta must be a finite number >= 0, got {beta!r}")
        if b == self.settings.basquin_beta:
            return dict(self.simulations.damage)
        return {c: spectra_damage(a, b) for c, a in self.simulations.spectra.items()}

    def customer_damage_at(self, beta: float) -> dict[str, npt.NDArray[np.float64]]:
        """Return every virtual customer's damage at the target mileage at exponent ``beta``.

        ``customer_damage(profile_damage_at(beta)[c], s_c, usage, mileage / L)``, the
        campaign's own formula; at the campaign's β it is the stored ``customers`` itself (which
        that formula gave when the result was built).

        Returns
        -------
        dict of str to numpy.ndarray, shape (M,)
            Per criterion, in (output unit)^β.

        Raises
        ------
        ResultError
            When the result holds no spectra.
        ValueError
            For a β that is not a finite number >= 0.
        """
        profiles = self.profile_damage_at(beta)
        if float(beta) == self.settings.basquin_beta:
            return dict(self.customers)
        index, usage = self.customer_simulation, self.population.usage
        return {c: customer_damage(d, index, usage, self.scale) for c, d in profiles.items()}

    def _usage_fractions(self, customer: int) -> npt.NDArray[np.float64]:
        # One row: a mapped population is not turned into (M, 15) fractions for it.
        if isinstance(self.population, _StoredPopulation):
            return np.asarray(self.population.usage_percent[customer]) / 100.0
        return np.asarray(self.population.usage[customer])

    def customer_spectrum(self, customer: int, criterion: str) -> RangeSpectrum:
        """Return virtual customer c's range spectrum at the target mileage.

        ``(mileage / L) · Σ_j usage[c, j] · spectrum[s_c, j]``: its simulated customer's 15
        profile spectra weighted by its usage shares and extrapolated to the mileage, as its
        damage is. Counts are then cycles over the whole mileage.

        Raises
        ------
        ResultError
            When the result holds no spectra.
        ValueError
            For an unknown criterion or a customer outside 0..M−1.
        """
        self._need_spectra(criterion)
        m = self.population.assignment.shape[0]
        if not 0 <= customer < m:
            raise ValueError(f"customer must be in 0..{m - 1}, got {customer}")
        s = int(self.customer_simulation[customer])
        moments = self.scale * np.einsum(
            "j,jqb->qb", self._usage_fractions(customer), self.simulations.spectra[criterion][s]
        )
        return RangeSpectrum(self.simulations.spectrum_bins[criterion], *moments)

    def quantile_customer(self, q: float, criterion: str, *, beta: float | None = None) -> int:
        """Return the index of the virtual customer whose damage is the q-quantile.

        Nearest rank: with the M customers sorted by damage (stable, so ties keep index order),
        the one at sorted position ``max(ceil(q · M), 1) − 1``; q is read as the decimal it
        prints as (0.9 is 9/10, not its binary value just above), so q = 0.9 of M = 300 is
        position 269, the 270th smallest. This is a customer's own damage, never an
        interpolation between two, unlike ``quantiles`` (numpy's linear interpolation).

        Parameters
        ----------
        q : float
            Quantile level in [0, 1].
        criterion : str
            One of the campaign's criteria.
        beta : float, optional
            Rank by the damage at this exponent (`customer_damage_at`); default the
            campaign's β (the stored ``customers``).

        Raises
        ------
        ResultError
            When the result holds no spectra.
        ValueError
            For q outside [0, 1] or an unknown criterion.
        """
        self._need_spectra(criterion)
        level = float(q)
        if not 0.0 <= level <= 1.0:
            raise ValueError(f"q must be in [0, 1], got {q!r}")
        damage = (
            self.customers[criterion] if beta is None else self.customer_damage_at(beta)[criterion]
        )
        m = damage.shape[0]
        position = max(math.ceil(Fraction(repr(level)) * m), 1) - 1
        order = np.argsort(damage, kind="stable")
        return int(order[position])

    # -- JSON -------------------------------------------------------------------------------
    def _document(
        self,
        *,
        lists: bool,
        sidecar: CustomerArrays | None,
        spectra: CustomerArrays | None = None,
    ) -> dict[str, Any]:
        # One builder for both forms: JSON-ready lists (to_dict) or numpy arrays that
        # encode_document writes directly, without an M-long list of Python floats.
        def out(a: npt.NDArray[Any]) -> Any:
            return a.tolist() if lists else np.ascontiguousarray(a)

        sim = self.simulations
        doc: dict[str, Any] = {
            "schema_version": SCHEMA_VERSION,
            "kind": "roadload.campaign_result",
            "random_streams": self.random_streams,
            "region": self.region,
            "seed": self.seed,
            "settings": self.settings.to_dict(),
            "vehicle": self.vehicle.to_dict(),
            "vehicle_overrides": dict(self.vehicle_overrides),
            "provenance": dict(self.provenance),
            "dataset": self.dataset.to_dict(),
            "usage_model": USAGE_MODEL_LABELS[self.settings.usage_model or "dirichlet"],
            "situations": [{"road_type": s.road_type, "payload": s.payload} for s in SITUATIONS],
            "simulations": {c: out(d) for c, d in sim.damage.items()},
            # S0 and θ are (N, 15), or (N, 15, k) with k > 1 roads per situation.
            "draws": {
                "S0": out(sim.s0),
                "theta": out(sim.theta),
                "speed_kmh": out(sim.speed_kmh),
            },
            # Derived from the draws (a reader recomputes it, so older files need not have it).
            "realised": sim.realised(),
        }
        if sidecar is None:
            doc["customers"] = {c: out(d) for c, d in self.customers.items()}
            doc["customer_simulation"] = out(self.customer_simulation)
            doc["customer_assignment"] = out(self.population.assignment)
            doc["customer_usage_percent"] = out(self.customer_usage_percent)
        else:
            doc["customer_arrays"] = sidecar.manifest()
        if spectra is not None:
            doc["spectra"] = spectra.manifest() | {
                "bins": {
                    c: {"lower": b.lower, "upper": b.upper, "per_decade": b.per_decade}
                    for c, b in sim.spectrum_bins.items()
                },
                "quantities": list(SPECTRUM_QUANTITIES),
            }
        doc |= {
            "quantiles": self.quantiles,
            "design_quantile_interval": {
                c: iv.to_dict() | {"quantile": self.settings.design_quantile}
                for c, iv in self.design_quantile_interval.items()
            },
            "convergence": self.convergence,
            "contributions": {
                c: {s.key: float(v) for s, v in zip(SITUATIONS, share, strict=True)}
                for c, share in self.contributions.items()
            },
        }
        return doc

    def to_dict(self) -> dict[str, Any]:
        """Return the result.json document with every per-customer array inline, as lists.

        This is the whole result at any M (readers accept it at any M) but for the range
        spectra, which JSON does not hold (N × 15 × 3 × 177 numbers per criterion): `save`
        writes them to their own sidecar (`spectra_arrays`). `save` and
        `document_and_sidecar` move the per-customer arrays to a sidecar above
        `INLINE_CUSTOMERS_MAX` customers.
        """
        return self._document(lists=True, sidecar=None)

    def spectra_arrays(self, result_name: str = "result.json") -> CustomerArrays | None:
        """Return the spectra laid out as the spectra sidecar of ``result_name`` (None: none).

        One float64 array per criterion, shape (N, 15, 3, nbins + 2), named by the criterion,
        in the layout of `CustomerArrays`.
        """
        if not self.simulations.has_spectra:
            return None
        return CustomerArrays(
            file=spectra_sidecar_name(result_name),
            arrays=tuple(
                (c, np.ascontiguousarray(a, dtype="<f8"))
                for c, a in self.simulations.spectra.items()
            ),
        )

    def customer_arrays(self, result_name: str = "result.json") -> CustomerArrays:
        """Return the per-customer arrays laid out as the sidecar of ``result_name``."""
        arrays: list[tuple[str, npt.NDArray[Any]]] = [
            (f"customers/{c}", d) for c, d in self.customers.items()
        ]
        arrays += [
            ("customer_simulation", self.customer_simulation),
            ("customer_assignment", self.population.assignment),
            ("customer_usage_percent", self.customer_usage_percent),
        ]
        kinds = [name.split("/")[0] for name, _ in arrays]
        return CustomerArrays(
            file=sidecar_name(result_name),
            arrays=tuple(
                (name, np.ascontiguousarray(a, dtype=_SIDECAR_DTYPES[kind]))
                for (name, a), kind in zip(arrays, kinds, strict=True)
            ),
        )

    def document_and_sidecar(
        self, result_name: str = "result.json", *, inline_max: int | None = None
    ) -> tuple[bytes, CustomerArrays | None]:
        """Return result.json's bytes and, above the inline limit, its sidecar.

        For a caller with its own durable writer: write ``sidecar`` (when not None) as
        ``sidecar.file`` next to the result file first, then the bytes as ``result_name``.
        The document has no ``spectra`` member (its sidecar is not returned): to keep the
        spectra, use `document_and_sidecars`.

        Parameters
        ----------
        result_name : str
            Base name result.json will have; the sidecar is named after it.
        inline_max : int, optional
            Most customers kept inline; defaults to `INLINE_CUSTOMERS_MAX`.

        Raises
        ------
        ValueError
            When the result holds NaN or an infinity.
        """
        content, sidecar, _ = self._encode(result_name, inline_max, spectra=False)
        return content, sidecar

    def document_and_sidecars(
        self, result_name: str = "result.json", *, inline_max: int | None = None
    ) -> tuple[bytes, CustomerArrays | None, CustomerArrays | None]:
        """Return result.json's bytes, its customer sidecar and its spectra sidecar.

        As `document_and_sidecar`, with the spectra: write each sidecar that is not None
        (``spectra`` whenever the result has spectra) next to the result file first, then
        the bytes as ``result_name``.

        Raises
        ------
        ValueError
            When the result holds NaN or an infinity.
        """
        return self._encode(result_name, inline_max, spectra=True)

    def _encode(
        self, result_name: str, inline_max: int | None, *, spectra: bool
    ) -> tuple[bytes, CustomerArrays | None, CustomerArrays | None]:
        limit = INLINE_CUSTOMERS_MAX if inline_max is None else inline_max
        m = self.population.assignment.shape[0]
        sidecar = self.customer_arrays(result_name) if m > limit else None
        binned = self.spectra_arrays(result_name) if spectra else None
        for part in (sidecar, binned):
            # The same refusal as inline: a sidecar is result.json's arrays, not a new format.
            for name, a in part.arrays if part is not None else ():
                _check_finite(a, name)
        doc = self._document(lists=False, sidecar=sidecar, spectra=binned)
        return encode_document(doc), sidecar, binned

    def save(self, path: str | os.PathLike[str], *, inline_max: int | None = None) -> None:
        """Write result.json, its spectra sidecar and (above the inline limit) its customers'.

        The sidecars first, then result.json: each under a unique temporary name in the same
        directory, flushed, fsynced and renamed into place, then the directory fsynced; a crash
        never leaves a result.json naming a missing or partial sidecar. A stale sidecar of an
        earlier save to the same path is removed when the new result keeps its arrays inline,
        and a stale spectra sidecar when the new result has no spectra.

        Parameters
        ----------
        path : path-like
            result.json to write.
        inline_max : int, optional
            Most customers kept inline; defaults to `INLINE_CUSTOMERS_MAX`.
        """
        target = Path(path)
        content, sidecar, spectra = self.document_and_sidecars(target.name, inline_max=inline_max)
        written = [part for part in (sidecar, spectra) if part is not None]
        for part in written:
            _durable_write(target.with_name(part.file), part.write)
        if written:
            _fsync_directory(target.parent)

        def write_document(stream: IO[bytes]) -> None:
            stream.write(content)

        _durable_write(target, write_document)
        if sidecar is None:
            target.with_name(sidecar_name(target.name)).unlink(missing_ok=True)
        if spectra is None:
            target.with_name(spectra_sidecar_name(target.name)).unlink(missing_ok=True)
        _fsync_directory(target.parent)

    @classmethod
    def from_dict(
        cls,
        doc: Mapping[str, Any],
        base_dir: str | os.PathLike[str] | None = None,
        *,
        verify: bool = False,
    ) -> CampaignResult:
        """Rebuild a result from its result.json document (schema 1 or 2).

        Parameters
        ----------
        doc : mapping
            The parsed result.json.
        base_dir : path-like, optional
            Directory of result.json; needed when the document names a customer sidecar.
            Without it the spectra sidecar is not mapped: the result then has no spectra
            (`has_spectra` False, and `spectra_unavailable` says why).
        verify : bool
            Check the sidecars' SHA-256 too (reads the whole files); their size is always
            checked.

        Raises
        ------
        ResultError
            When the document is not a campaign result of a known schema version, or is
            damaged, or names a sidecar that is missing, of the wrong size (or, with
            ``verify``, of the wrong content), or names a customer sidecar with no
            ``base_dir``.
        """
        if doc.get("kind") != "roadload.campaign_result":
            raise ResultError("not a roadload campaign result (no kind 'roadload.campaign_result')")
        version = doc.get("schema_version")
        if version not in READABLE_SCHEMA_VERSIONS or isinstance(version, bool):
            raise ResultError(
                f"unsupported result schema_version {version!r} (this release reads "
                f"{', '.join(map(str, READABLE_SCHEMA_VERSIONS))})"
            )
        try:
            settings = CampaignSettings.from_dict(doc["settings"])
            criteria = settings.criteria
            n = settings.simulations_per_situation
            # Schema 1 predates the key: its results all came from the first stream design.
            streams = 1 if version == 1 else doc["random_streams"]
            if not isinstance(streams, int) or isinstance(streams, bool):
                raise ResultError(f"random_streams must be a whole number, got {streams!r}")

            def arr(value: Any, shape: tuple[int, ...]) -> npt.NDArray[np.float64]:
                a = np.asarray(value, dtype=np.float64)
                if a.shape != shape:
                    raise ResultError(f"array of shape {a.shape}, expected {shape}")
                return a

            draws = doc["draws"]
            k = settings.roads_per_situation
            road_shape = (n, N_SITUATIONS) if k == 1 else (n, N_SITUATIONS, k)
            spectra: dict[str, npt.NDArray[np.float64]] = {}
            bins: dict[str, RangeBins] = {}
            unavailable = None
            if "spectra" in doc:
                if base_dir is None:
                    unavailable = (
                        f"its spectra are in the sidecar {doc['spectra'].get('file')!r}, not "
                        "mapped because the result was read without base_dir (the directory "
                        "of result.json; CampaignResult.load gives it)"
                    )
                elif not _sidecar_present(doc["spectra"], Path(base_dir)):
                    # Unlike the customers' sidecar, the spectra are not needed to read, show
                    # or compare the result: a result.json copied without them stays readable,
                    # only what needs spectra (schedules, exceedance plots) says why it can't.
                    unavailable = (
                        f"its spectra sidecar {doc['spectra'].get('file')!r} is not beside "
                        f"result.json in {base_dir}; copy it there to use the spectra"
                    )
                else:
                    spectra, bins = _map_spectra(
                        doc["spectra"], Path(base_dir), criteria, n, verify=verify
                    )
            block = SimulationBlock(
                indices=np.arange(n, dtype=np.int64),
                damage={c: arr(doc["simulations"][c], (n, N_SITUATIONS)) for c in criteria},
                s0=arr(draws["S0"], road_shape),
                theta=arr(draws["theta"], road_shape),
                speed_kmh=arr(draws["speed_kmh"], (n, N_SITUATIONS)),
                spectra=spectra,
                spectrum_bins=bins,
            )
            m = int(settings.virtual_customers or 0)
            population: PopulationDraws
            if "customer_arrays" in doc:
                if base_dir is None:
                    raise ResultError(
                        "this result keeps its customers in the sidecar "
                        f"{doc['customer_arrays'].get('file')!r}: give base_dir (the directory "
                        "of result.json) or use CampaignResult.load"
                    )
                mapped = _map_sidecar(
                    doc["customer_arrays"], Path(base_dir), criteria, m, verify=verify
                )
                population = _StoredPopulation(
                    assignment=mapped["customer_assignment"],
                    usage_percent=mapped["customer_usage_percent"],
                    n_simulated=n,
                    stored_index=mapped["customer_simulation"],
                )
                customers = {c: mapped[f"customers/{c}"] for c in criteria}
            else:
                population = PopulationDraws(
                    assignment=arr(doc["customer_assignment"], (m,)),
                    usage=arr(doc["customer_usage_percent"], (m, N_SITUATIONS)) / 100.0,
                )
                customers = {c: arr(doc["customers"][c], (m,)) for c in criteria}
            intervals = {
                c: Interval(
                    float(v["estimate"]),
                    float(v["low"]),
                    float(v["high"]),
                    float(v["confidence_level"]),
                )
                for c, v in doc["design_quantile_interval"].items()
            }
            return cls(
                region=str(doc["region"]),
                seed=int(doc["seed"]),
                settings=settings,
                vehicle=Vehicle.from_dict(doc["vehicle"]),
                vehicle_overrides=dict(doc.get("vehicle_overrides", {})),
                dataset=RegionDataset.from_dict(str(doc["region"]), doc["dataset"], stored=True),
                simulations=block,
                population=population,
                customers=customers,
                quantiles={
                    c: {k: float(v) for k, v in q.items()} for c, q in doc["quantiles"].items()
                },
                design_quantile_interval=intervals,
                convergence={c: list(rows) for c, rows in doc.get("convergence", {}).items()},
                contributions={
                    c: np.array([float(v[s.key]) for s in SITUATIONS])
                    for c, v in doc.get("contributions", {}).items()
                },
                provenance=dict(doc.get("provenance", {})),
                random_streams=streams,
                spectra_unavailable=unavailable,
            )
        except ResultError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            what = f"missing field {exc.args[0]!r}" if isinstance(exc, KeyError) else str(exc)
            raise ResultError(f"damaged result document: {what}") from None

    @classmethod
    def load(cls, path: str | os.PathLike[str], *, verify: bool = False) -> CampaignResult:
        """Read a result.json file (schema 1 or 2), mapping its sidecar lazily if it has one.

        Parameters
        ----------
        path : path-like
            The result.json; its sidecars (customers, spectra) are looked for in the same
            directory.
        verify : bool
            Check the sidecars' SHA-256 too (reads the whole files); their size is always
            checked.

        Raises
        ------
        ResultError
            When the file is not valid JSON or not a campaign result, or its sidecar is missing
            or damaged (see `from_dict`).
        """
        target = Path(path)
        try:
            content = target.read_bytes()
            doc = orjson.loads(content)
            if isinstance(doc, dict) and isinstance(doc.get("seed"), float):
                # orjson reads integers beyond 64 bits as floats; a CLI seed may be one.
                doc = json.loads(content)
        except orjson.JSONDecodeError as exc:
            if "UTF-8" in exc.msg:
                raise ResultError(f"{path}: not a text file") from None
            raise ResultError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
        if not isinstance(doc, dict):
            raise ResultError(f"{path}: not a roadload campaign result")
        return cls.from_dict(doc, base_dir=target.parent, verify=verify)


def build_result(
    dataset: RegionDataset,
    vehicle: Vehicle,
    settings: CampaignSettings,
    seed: int,
    simulations: SimulationBlock,
    *,
    vehicle_overrides: Mapping[str, Any] | None = None,
    provenance: Mapping[str, Any] | None = None,
    population_progress: Callable[[str, int, int], None] | None = None,
) -> CampaignResult:
    """Turn the simulations of all N customers into a population and its statistics.

    Parameters
    ----------
    dataset : RegionDataset
        The region the campaign ran on (usage table, survey rows).
    vehicle : Vehicle
        The effective vehicle (overrides and vehicle factors already applied,
        `roadload.effective_vehicle`).
    settings : CampaignSettings
        Resolved settings (see `CampaignSettings.resolved`).
    seed : int
        Campaign seed (drives the population and bootstrap streams).
    simulations : SimulationBlock
        Customers 0..N−1, e.g. merged from chunks.
    vehicle_overrides, provenance : mapping, optional
        Recorded as given.
    population_progress : callable, optional
        Called as ``population_progress(stage, done, total)`` after each step: ``stage`` is
        the step just finished (``"usage"``, ``"damage"``, ``"bootstrap"``,
        ``"convergence"``), ``done`` of ``total`` steps (one per stage and criterion, one per
        point of each convergence curve).

    Notes
    -----
    The design-quantile bootstrap resamples the virtual customers one by one up to
    `roadload._population.EXACT_BOOTSTRAP_DRAWS` replicates × customers (as before), and draws
    their stage as order-statistic ranks above (`OrderStatisticPlan`, the same distribution);
    the estimates are always the quantiles of the customers' damages.
    """
    n = settings.simulations_per_situation
    if not np.array_equal(simulations.indices, np.arange(n)):
        raise ValueError(f"simulations must hold customers 0..{n - 1} exactly")
    if settings.virtual_customers is None or settings.usage_model is None:
        raise ValueError("settings must be resolved against the dataset first")
    m = settings.virtual_customers
    draws = draw_population(
        seed,
        m,
        settings.usage_model,
        dataset.usage_vector(),
        concentration=settings.usage_concentration,
        survey_rows=dataset.survey_rows,
    )
    steps = 1 + len(simulations.damage) * (2 + len(convergence_sizes(n)))
    done = 0

    def step(stage: str, count: int = 1) -> None:
        nonlocal done
        done += count
        if population_progress is not None:
            population_progress(stage, done, steps)

    step("usage")
    index = draws.simulation_index(n)
    scale = settings.mileage_km / settings.profile_length_km
    q = settings.design_quantile
    b = settings.bootstrap_replicates
    # Small campaigns: customer by customer, drawn block by block whenever it is used (the
    # whole plan is B × (N + M) indices). Large ones: the customers' stage as ranks, whose
    # cost does not grow with M.
    plan = campaign_bootstrap_plan(seed, n, m, b, q)
    customers, quantiles, intervals, convergence, contributions = {}, {}, {}, {}, {}
    for criterion, d in simulations.damage.items():
        damage = customer_damage(d, index, draws.usage, scale)
        customers[criterion] = damage
        quantiles[criterion] = quantile_table(damage)
        contributions[criterion] = damage_contributions(d, index, draws.usage)
        step("damage")
        reps = bootstrap_quantile(d, index, draws.usage, scale, q, plan)
        intervals[criterion] = percentile_interval(
            float(np.quantile(damage, q)), reps, settings.confidence_level
        )
        step("bootstrap")
        convergence[criterion] = convergence_curve(
            d,
            draws,
            scale,
            q,
            CONVERGENCE_REPLICATES,
            settings.confidence_level,
            stream_generator(seed, CONVERGENCE_STREAM),
            progress=lambda count: step("convergence", count),
        )
    prov = {"package": "roadload", "version": __version__, "dataset_source": dataset.source}
    prov.update(provenance or {})
    return CampaignResult(
        region=dataset.name,
        seed=seed,
        settings=settings,
        vehicle=vehicle,
        vehicle_overrides=dict(vehicle_overrides or {}),
        dataset=dataset,
        simulations=simulations,
        population=draws,
        customers=customers,
        quantiles=quantiles,
        design_quantile_interval=intervals,
        convergence=convergence,
        contributions=contributions,
        provenance=prov,
    )


def run_campaign(
    dataset: RegionDataset,
    vehicle: Vehicle,
    settings: CampaignSettings,
    seed: int,
    *,
    vehicle_overrides: Mapping[str, Any] | None = None,
    workers: int = 1,
    progress: ProgressCallback | None = None,
    population_progress: Callable[[str, int, int], None] | None = None,
) -> CampaignResult:
    """Run a whole campaign: simulations, population, quantiles and intervals.

    Parameters
    ----------
    dataset : RegionDataset
        Region statistics.
    vehicle : Vehicle
        Base vehicle; ``vehicle_overrides`` and then the settings' vehicle factors are applied
        to it (`roadload.effective_vehicle`).
    settings : CampaignSettings
        Settings; region-dependent defaults are resolved here.
    seed : int
        Campaign seed (>= 0).
    vehicle_overrides : mapping, optional
        Parameter values by vehicle.json key and/or ``tyre_stiffness_factor``.
    workers : int
        Processes for the simulations.
    progress : callable, optional
        Called with the number of profiles finished (N × 15 in all).
    population_progress : callable, optional
        Called after each step of the population stage, as for `build_result`.
    """
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed must be a whole number >= 0, got {seed!r}")
    resolved = settings.resolved(
        surveyed_customers=dataset.surveyed_customers,
        has_survey_rows=dataset.survey_rows is not None,
    )
    effective = effective_vehicle(vehicle, vehicle_overrides, resolved)
    t0 = time.perf_counter()
    block = run_simulations(dataset, effective, resolved, seed, workers=workers, progress=progress)
    t1 = time.perf_counter()
    result = build_result(
        dataset,
        effective,
        resolved,
        seed,
        block,
        vehicle_overrides=vehicle_overrides,
        population_progress=population_progress,
    )
    t2 = time.perf_counter()
    # Timings are facts about this run, not results: they live in provenance only.
    result.provenance["timing_s"] = {
        "simulations": round(t1 - t0, 3),
        "population": round(t2 - t1, 3),
    }
    result.provenance["workers"] = workers
    return result
