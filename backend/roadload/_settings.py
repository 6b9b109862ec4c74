"""Campaign settings: every open choice of the method, by its canonical name.

The same names are used in result.json ``settings``, in API bodies and, with dashes, as CLI flags.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from roadload._situations import CRITERIA, DEFAULT_CRITERIA

USAGE_MODELS = ("dirichlet", "survey")


class SettingsError(ValueError):
    """A campaign setting is missing, of the wrong type or out of range."""


@dataclass(frozen=True)
class CampaignSettings:
    """Settings of a simulated campaign and of the population built from it.

    Attributes
    ----------
    simulations_per_situation : int
        N, simulated customers; each drives all 15 situations.
    profile_length_km : float
        L, length of each simulated profile, km.
    virtual_customers : int or None
        M, population size; None takes the region's survey size.
    mileage_km : float
        Target life mileage, km.
    speed_correlation : float
        ρ between the mean speeds of one customer's situations, in [0, 1].
    basquin_beta : float
        Exponent β of the pseudo-damage Σ n Δ^β.
    spatial_step_m : float
        Δx of generated profiles, m.
    band_per_m : tuple of float
        Spatial-frequency band of generated profiles, cycles/m.
    section_length_m : float
        Length of a stationary section, m.
    theta_min : float
        Draws of θ below it are redrawn.
    speed_min_kmh : float
        Speed vectors with a component below it are redrawn, km/h.
    usage_model : {"dirichlet", "survey"} or None
        How each virtual customer's usage is drawn; None: ``survey`` when the dataset has
        individual rows, else ``dirichlet``.
    usage_concentration : float
        α₀ of the Dirichlet usage model.
    criteria : tuple of str
        Pseudo-damage criteria, a subset of sprung_acceleration, unsprung_acceleration,
        suspension_travel.
    design_quantile : float
        Population quantile that sets the durability target.
    bootstrap_replicates : int
        Replicates of the bootstrap confidence intervals.
    confidence_level : float
        Two-sided level of the bootstrap percentile intervals.
    """

    simulations_per_situation: int = 50
    profile_length_km: float = 20.0
    virtual_customers: int | None = None
    mileage_km: float = 200_000.0
    speed_correlation: float = 0.8
    basquin_beta: float = 6.0
    spatial_step_m: float = 0.05
    band_per_m: tuple[float, float] = (0.01, 10.0)
    section_length_m: float = 200.0
    theta_min: float = 0.2
    speed_min_kmh: float = 5.0
    usage_model: str | None = None
    usage_concentration: float = 20.0
    criteria: tuple[str, ...] = field(default=DEFAULT_CRITERIA)
    design_quantile: float = 0.99
    bootstrap_replicates: int = 1000
    confidence_level: float = 0.95

    def __post_init__(self) -> None:
        self.validate()

    # -- validation -------------------------------------------------------------------------
    def validate(self) -> None:
        """Check every setting; raise `SettingsError` naming the first bad one."""

        def need(ok: bool, name: str, what: str) -> None:
            if not ok:
                value = getattr(self, name)
                raise SettingsError(f"{name} must be {what} (got {value!r})")

        def finite(v: Any) -> bool:
            return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)

        def whole(v: Any) -> bool:
            return isinstance(v, int) and not isinstance(v, bool)

        need(
            whole(self.simulations_per_situation) and self.simulations_per_situation >= 1,
            "simulations_per_situation",
            "a whole number >= 1",
        )
        need(
            finite(self.profile_length_km) and self.profile_length_km > 0,
            "profile_length_km",
            "a positive number",
        )
        need(
            self.virtual_customers is None
            or (whole(self.virtual_customers) and self.virtual_customers >= 1),
            "virtual_customers",
            "a whole number >= 1",
        )
        need(finite(self.mileage_km) and self.mileage_km > 0, "mileage_km", "a positive number")
        need(
            finite(self.speed_correlation) and 0.0 <= self.speed_correlation <= 1.0,
            "speed_correlation",
            "a number in [0, 1]",
        )
        need(
            finite(self.basquin_beta) and self.basquin_beta > 0, "basquin_beta", "a positive number"
        )
        need(
            finite(self.spatial_step_m) and self.spatial_step_m > 0,
            "spatial_step_m",
            "a positive number",
        )
        band = self.band_per_m
        need(
            isinstance(band, tuple)
            and len(band) == 2
            and all(finite(b) for b in band)
            and 0 < band[0] < band[1],
            "band_per_m",
            "two increasing positive numbers",
        )
        need(
            band[1] <= 0.5 / self.spatial_step_m * (1 + 1e-12),
            "band_per_m",
            f"at most the Nyquist frequency {0.5 / self.spatial_step_m:g} 1/m at its upper edge",
        )
        need(
            finite(self.section_length_m) and self.section_length_m >= 10 * self.spatial_step_m,
            "section_length_m",
            "a number of at least 10 spatial steps",
        )
        need(
            self.profile_length_km * 1000.0 >= self.section_length_m,
            "profile_length_km",
            "at least one section long",
        )
        need(finite(self.theta_min) and self.theta_min > 0, "theta_min", "a positive number")
        need(
            finite(self.speed_min_kmh) and self.speed_min_kmh > 0,
            "speed_min_kmh",
            "a positive number",
        )
        need(
            self.usage_model is None or self.usage_model in USAGE_MODELS,
            "usage_model",
            f"one of {', '.join(USAGE_MODELS)}",
        )
        need(
            finite(self.usage_concentration) and self.usage_concentration > 0,
            "usage_concentration",
            "a positive number",
        )
        crit = self.criteria
        need(
            isinstance(crit, tuple)
            and len(crit) >= 1
            and all(c in CRITERIA for c in crit)
            and len(set(crit)) == len(crit),
            "criteria",
            f"distinct names among {', '.join(CRITERIA)}",
        )
        need(
            finite(self.design_quantile) and 0 < self.design_quantile < 1,
            "design_quantile",
            "a number strictly between 0 and 1",
        )
        need(
            whole(self.bootstrap_replicates) and 10 <= self.bootstrap_replicates <= 100_000,
            "bootstrap_replicates",
            "a whole number from 10 to 100000",
        )
        need(
            finite(self.confidence_level) and 0 < self.confidence_level < 1,
            "confidence_level",
            "a number strictly between 0 and 1",
        )

    # -- derived quantities -----------------------------------------------------------------
    @property
    def profile_length_m(self) -> float:
        """L in metres."""
        return self.profile_length_km * 1000.0

    def resolved(self, *, surveyed_customers: int, has_survey_rows: bool) -> CampaignSettings:
        """Return a copy with the region-dependent defaults filled in.

        Raises
        ------
        SettingsError
            When ``usage_model="survey"`` is asked for a dataset without survey rows.
        """
        model = self.usage_model or ("survey" if has_survey_rows else "dirichlet")
        if model == "survey" and not has_survey_rows:
            raise SettingsError("usage_model 'survey' needs individual survey rows in the dataset")
        m = self.virtual_customers if self.virtual_customers is not None else surveyed_customers
        return dataclasses.replace(self, usage_model=model, virtual_customers=m)

    # -- (de)serialisation ------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Return every setting by its canonical name (JSON-ready)."""
        out = dataclasses.asdict(self)
        out["band_per_m"] = list(self.band_per_m)
        out["criteria"] = list(self.criteria)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> CampaignSettings:
        """Build settings from canonical names; unknown names are an error.

        Raises
        ------
        SettingsError
            For an unknown name or a bad value.
        """
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise SettingsError(f"unknown setting(s): {', '.join(unknown)}")
        kwargs = dict(data)
        for name in ("band_per_m", "criteria"):
            if name in kwargs and isinstance(kwargs[name], list):
                kwargs[name] = tuple(kwargs[name])
        # JSON has no int/float distinction for whole floats; accept 50.0 for a count.
        for name in ("simulations_per_situation", "virtual_customers", "bootstrap_replicates"):
            v = kwargs.get(name)
            if isinstance(v, float) and v.is_integer():
                kwargs[name] = int(v)
        for name in ("profile_length_km", "mileage_km", "basquin_beta", "spatial_step_m"):
            v = kwargs.get(name)
            if isinstance(v, int) and not isinstance(v, bool):
                kwargs[name] = float(v)
        return cls(**kwargs)
