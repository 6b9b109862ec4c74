"""Regional datasets: road statistics per road type, usage per situation, survey size.

Outside the code a dataset uses the keys and units of the packaged ``reference_campaign.json``:
S0 in m³, θ dimensionless, speed in km/h, usage in percent of mileage, payloads "0%", "50%", "100%".
A road type's S0 mean must lie within `S0_MEAN_BOUNDS_M3` and its std be at most
`S0_STD_MAX_RATIO` times the mean, which catches a table value typed without its 10⁻⁶.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import InitVar, dataclass, field
from functools import cache
from importlib import resources
from typing import Any

import numpy as np
import numpy.typing as npt

from roadload._road import ISO_CLASS_BOUNDS
from roadload._situations import N_SITUATIONS, PAYLOADS, ROAD_TYPES, SITUATIONS

USAGE_TOLERANCE_PERCENT = 0.1
"""How far the usage table may sum away from 100 % (the paper's table is rounded to 0.1 %)."""

# ISO 8608 leaves class H open above. Every class spans a factor 4 and the standard's geometric
# mean of H (262 144e-6 m³) sits at the log-centre of [lower, 4 · lower), so 4 · lower is the
# upper bound of H those figures imply; the product is exact (a power of two times the core's
# bound). The floor is not an ISO figure: 1e-8 m³ is 1/1600 of class A's geometric mean, far
# smoother than any road, where a table value multiplied by 1e-6 twice would land.
S0_MEAN_BOUNDS_M3: tuple[float, float] = (1e-8, 4.0 * ISO_CLASS_BOUNDS["H"][0])
"""(lowest, highest) accepted mean S0 of a road type, m³: 1e-8 to class H's upper bound."""

S0_STD_MAX_RATIO = 3.0
"""Largest accepted S0_std / S0_mean of a road type.

The campaign draws S0 from N(mean, std²) truncated at 0: at std = 3 · mean the truncation
removes 37 % of that normal and the draws average 2.8 × the table's mean. A wider spread is
more likely a unit slip (the std in 10⁻⁶ m³ against a mean in m³) than a surveyed road.
"""

_MICRO = 1e-6  # the tables give S0 in 10⁻⁶ m³; messages quote both units

_STAT_KEYS = ("S0_mean", "S0_std", "theta_mean", "theta_std", "speed_mean", "speed_std")


class DatasetError(ValueError):
    """A regional dataset is incomplete or inconsistent."""


@dataclass(frozen=True, slots=True)
class RoadTypeStats:
    """Statistics of one road type in one region.

    Attributes
    ----------
    s0_mean, s0_std : float
        Mean and standard deviation of the ISO 8608 roughness S0 over sections, m³.
    theta_mean, theta_std : float
        Mean and standard deviation of the gamma shape θ of section variances (dimensionless).
    speed_mean_kmh, speed_std_kmh : float
        Mean and standard deviation of the customers' mean speed on this road type, km/h.
    """

    s0_mean: float
    s0_std: float
    theta_mean: float
    theta_std: float
    speed_mean_kmh: float
    speed_std_kmh: float

    def to_dict(self) -> dict[str, float]:
        """Return the statistics with the keys of reference_campaign.json."""
        return {
            "S0_mean": self.s0_mean,
            "S0_std": self.s0_std,
            "theta_mean": self.theta_mean,
            "theta_std": self.theta_std,
            "speed_mean": self.speed_mean_kmh,
            "speed_std": self.speed_std_kmh,
        }


@dataclass(frozen=True)
class RegionDataset:
    """Everything the simulation needs to know about one region.

    Attributes
    ----------
    name : str
        Region label, e.g. ``"A"``.
    road_types : Mapping[str, RoadTypeStats]
        Statistics for each of the five road types.
    usage_percent : Mapping[str, Mapping[str, float]]
        Mean share of mileage per road type and payload, percent (sums to 100).
    surveyed_customers : int
        Size of the usage survey; the default number of virtual customers.
    survey_rows : numpy.ndarray or None
        Individual survey answers, shape (respondents, 15), percent per situation, or None.
    source : str
        Where the numbers come from (recorded in result provenance).
    """

    name: str
    road_types: Mapping[str, RoadTypeStats]
    usage_percent: Mapping[str, Mapping[str, float]]
    surveyed_customers: int
    survey_rows: npt.NDArray[np.float64] | None = None
    source: str = ""
    extra: Mapping[str, Any] = field(default_factory=dict)
    # Plausibility of S0 (`_check_s0`) is asked of new data only: see `from_dict`'s ``stored``.
    check_plausibility: InitVar[bool] = True

    def __post_init__(self, check_plausibility: bool) -> None:
        missing = [r for r in ROAD_TYPES if r not in self.road_types]
        if missing:
            raise DatasetError(f"region {self.name}: road types missing: {', '.join(missing)}")
        for road, st in self.road_types.items():
            if road not in ROAD_TYPES:
                raise DatasetError(f"region {self.name}: unknown road type {road!r}")
            where = f"region {self.name}, road_types.{road}"
            values = st.to_dict()  # by the file's keys, so a message names what to fix
            wrong = [k for k, v in values.items() if not math.isfinite(v)]
            if wrong:
                raise DatasetError(f"{where}: {', '.join(wrong)} must be finite numbers")
            wrong = [k for k in ("S0_mean", "theta_mean", "speed_mean") if values[k] <= 0]
            if wrong:
                raise DatasetError(f"{where}: {', '.join(wrong)} must be positive")
            wrong = [k for k in ("S0_std", "theta_std", "speed_std") if values[k] < 0]
            if wrong:
                raise DatasetError(f"{where}: {', '.join(wrong)} must be >= 0")
            if check_plausibility:
                _check_s0(where, st.s0_mean, st.s0_std)
        unknown = [r for r in self.usage_percent if r not in ROAD_TYPES]
        if unknown:
            raise DatasetError(
                f"region {self.name}: usage_percent has unknown road type {unknown[0]!r}"
            )
        for road in ROAD_TYPES:
            row = self.usage_percent.get(road)
            if row is None or any(p not in row for p in PAYLOADS):
                raise DatasetError(
                    f"region {self.name}: usage for {road} needs payloads {', '.join(PAYLOADS)}"
                )
            unknown = [p for p in row if p not in PAYLOADS]
            if unknown:
                raise DatasetError(
                    f"region {self.name}: usage for {road} has unknown payload {unknown[0]!r} "
                    f"(payloads are {', '.join(PAYLOADS)})"
                )
            if any(not math.isfinite(row[p]) or row[p] < 0 for p in PAYLOADS):
                raise DatasetError(f"region {self.name}: usage for {road} must be >= 0 percent")
        total = float(self.usage_vector().sum())
        if abs(total - 100.0) > USAGE_TOLERANCE_PERCENT:
            raise DatasetError(
                f"region {self.name}: usage sums to {total:.3f} %, expected 100 % "
                f"(within {USAGE_TOLERANCE_PERCENT})"
            )
        if self.surveyed_customers < 1:
            raise DatasetError(f"region {self.name}: surveyed_customers must be >= 1")
        if self.survey_rows is not None:
            rows = np.asarray(self.survey_rows, dtype=np.float64)
            if rows.ndim != 2 or rows.shape[1] != N_SITUATIONS or rows.shape[0] == 0:
                raise DatasetError(
                    f"region {self.name}: survey rows must be (respondents, {N_SITUATIONS})"
                )
            if not np.all(np.isfinite(rows)) or np.any(rows < 0):
                raise DatasetError(f"region {self.name}: survey shares must be finite and >= 0")
            sums = rows.sum(axis=1)
            bad = np.flatnonzero(np.abs(sums - 100.0) > USAGE_TOLERANCE_PERCENT)
            if bad.size:
                raise DatasetError(
                    f"region {self.name}: survey row {int(bad[0]) + 1} sums to "
                    f"{sums[bad[0]]:.3f} %, expected 100 %"
                )

    def usage_vector(self) -> npt.NDArray[np.float64]:
        """Return the mean usage as 15 percentages in situation order."""
        return np.array(
            [self.usage_percent[s.road_type][s.payload] for s in SITUATIONS], dtype=np.float64
        )

    def situation_stats(self) -> list[RoadTypeStats]:
        """Return the road-type statistics of each of the 15 situations, in order."""
        return [self.road_types[s.road_type] for s in SITUATIONS]

    def to_dict(self) -> dict[str, Any]:
        """Return the dataset with the keys and units of reference_campaign.json."""
        out: dict[str, Any] = {
            "surveyed_customers": self.surveyed_customers,
            "virtual_customers": self.surveyed_customers,
            "road_types": {r: self.road_types[r].to_dict() for r in ROAD_TYPES},
            "usage_percent": {
                r: {p: float(self.usage_percent[r][p]) for p in PAYLOADS} for r in ROAD_TYPES
            },
        }
        if self.survey_rows is not None:
            out["survey_rows"] = np.asarray(self.survey_rows).tolist()
        return out

    @classmethod
    def from_dict(
        cls, name: str, data: Mapping[str, Any], *, source: str = "", stored: bool = False
    ) -> RegionDataset:
        """Build a dataset from the reference_campaign.json layout of one region.

        ``stored=True`` reads data that was accepted before (a dataset version, the dataset
        inside a result): it skips the plausibility bounds of S0 (`S0_MEAN_BOUNDS_M3`,
        `S0_STD_MAX_RATIO`), which are a guard on new input and may be newer than the data,
        so that a result or version of an earlier release still loads. Every check the
        simulation needs (keys, finite and positive values, the usage table) still applies.

        Raises
        ------
        DatasetError
            When a key is missing, a value is not a number, or the dataset is inconsistent
            (the checks of the class, e.g. an S0 mean outside `S0_MEAN_BOUNDS_M3`).
        """
        try:
            road_types = {}
            for road, st in _mapping(data, "road_types", name).items():
                st = _mapping({road: st}, road, f"{name}, road_types")
                absent = [k for k in _STAT_KEYS if k not in st]
                if absent:
                    raise DatasetError(f"region {name}, {road}: missing {', '.join(absent)}")
                road_types[road] = RoadTypeStats(
                    s0_mean=float(st["S0_mean"]),
                    s0_std=float(st["S0_std"]),
                    theta_mean=float(st["theta_mean"]),
                    theta_std=float(st["theta_std"]),
                    speed_mean_kmh=float(st["speed_mean"]),
                    speed_std_kmh=float(st["speed_std"]),
                )
            usage = {
                road: {
                    p: float(v)
                    for p, v in _mapping({road: row}, road, f"{name}, usage_percent").items()
                }
                for road, row in _mapping(data, "usage_percent", name).items()
            }
            surveyed = int(data.get("surveyed_customers", data.get("virtual_customers", 0)))
            rows = data.get("survey_rows")
            survey = None if rows is None else np.asarray(rows, dtype=np.float64)
        except KeyError as exc:
            raise DatasetError(f"region {name}: missing key {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            if isinstance(exc, DatasetError):
                raise
            raise DatasetError(f"region {name}: {exc}") from None
        return cls(
            name=name,
            road_types=road_types,
            usage_percent=usage,
            surveyed_customers=surveyed,
            survey_rows=survey,
            source=source,
            check_plausibility=not stored,
        )


def _check_s0(where: str, mean: float, std: float) -> None:
    """Refuse an S0 mean outside `S0_MEAN_BOUNDS_M3` or an std above `S0_STD_MAX_RATIO` · mean.

    Parameters
    ----------
    where : str
        Region and road type, the start of the message.
    mean, std : float
        S0_mean and S0_std, m³; finite, mean > 0 and std >= 0 (checked before).

    Raises
    ------
    DatasetError
        Naming the value in m³ and in 10⁻⁶ m³ and the bounds in both units.
    """
    low, high = S0_MEAN_BOUNDS_M3
    if not low <= mean <= high:
        # Above the range is nearly always a table value typed without its factor 1e-6.
        hint = (
            "; S0 is in m³, a table value in 10⁻⁶ m³ needs the factor 1e-6" if mean > high else ""
        )
        raise DatasetError(
            f"{where}: S0_mean {mean:.10g} m³ ({mean / _MICRO:.10g}·10⁻⁶ m³) is outside the "
            f"ISO 8608 bounds {low:g} to {high:g} m³ ({low / _MICRO:g} to {high / _MICRO:g}"
            f"·10⁻⁶ m³, the upper one class H's){hint}"
        )
    if std > S0_STD_MAX_RATIO * mean:
        raise DatasetError(
            f"{where}: S0_std {std:.10g} m³ ({std / _MICRO:.10g}·10⁻⁶ m³) is more than "
            f"{S0_STD_MAX_RATIO:g} × S0_mean {mean:.10g} m³ ({mean / _MICRO:.10g}·10⁻⁶ m³)"
        )


def _mapping(parent: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    """Return ``parent[key]`` if it is a mapping; else a `DatasetError` naming it."""
    value = parent[key]
    if not isinstance(value, Mapping):
        raise DatasetError(
            f"region {where}: {key} must be an object keyed by name, not {type(value).__name__}"
        )
    return value


@cache
def _reference_document() -> dict[str, Any]:
    text = resources.files("roadload").joinpath("data/reference_campaign.json").read_text("utf-8")
    doc: dict[str, Any] = json.loads(text)
    return doc


def reference_document() -> dict[str, Any]:
    """Return a copy of the packaged reference campaign (the paper's tables 2–4 and §4.2)."""
    return json.loads(json.dumps(_reference_document()))  # type: ignore[no-any-return]


def reference_region(name: str) -> RegionDataset:
    """Return the paper's dataset for region ``"A"`` or ``"B"``.

    Raises
    ------
    DatasetError
        For an unknown region name.
    """
    doc = _reference_document()
    regions: dict[str, Any] = doc["regions"]
    if name not in regions:
        raise DatasetError(f"unknown region {name!r}; the reference data has {', '.join(regions)}")
    return RegionDataset.from_dict(name, regions[name], source=doc["source"])


def reference_region_names() -> Sequence[str]:
    """Return the names of the regions in the packaged reference data."""
    return tuple(_reference_document()["regions"])
