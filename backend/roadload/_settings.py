"""Campaign settings: every open choice of the method, by its canonical name.

The same names are used in result.json ``settings``, in API bodies and, with dashes, as CLI flags.
Each field of `CampaignSettings` carries its `SettingInfo` (what it is, its unit, its static
bounds) in the dataclass field metadata: the validation here, the service's request schema and
the CLI's flags and help are all derived from it, so a new setting is declared once, here.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from roadload._situations import CRITERIA, DEFAULT_CRITERIA

USAGE_MODELS = ("dirichlet", "survey")

S0_DISTRIBUTIONS = ("normal", "lognormal", "gamma")
"""Distributions S0 may be drawn from, each with the road type's tabulated mean and std."""

VEHICLE_FACTORS = (
    "sprung_mass_factor",
    "unsprung_mass_factor",
    "suspension_stiffness_factor",
    "suspension_damping_factor",
    "tyre_stiffness_factor",
)
"""Settings that multiply one vehicle parameter each (see `roadload.effective_vehicle`)."""

SETTING_INFO_KEY = "roadload.setting"
"""Key of a `SettingInfo` in the metadata of a `CampaignSettings` field."""

SettingKind = Literal["int", "float", "float_pair", "choice", "names"]


class SettingsError(ValueError):
    """A campaign setting is missing, of the wrong type or out of range.

    Parameters
    ----------
    message : str
        What is wrong, naming the setting.
    field : str, optional
        The canonical name of the setting at fault (``"simulations_per_situation"``), for the
        API's ``errors[].field`` and the dashboard's placing beside a field; None when no one
        setting is at fault.
    errors : sequence of (str, str), optional
        Every setting at fault with its message, ``field``'s first, when several are (the
        dashboard shows them all at once); default: ``field`` and ``message`` alone.
    """

    def __init__(
        self,
        message: str,
        *,
        field: str | None = None,
        errors: Sequence[tuple[str, str]] | None = None,
    ) -> None:
        super().__init__(message)
        self.field = field
        self.errors: tuple[tuple[str | None, str], ...] = (
            tuple(errors) if errors else ((field, message),)
        )


def _finite(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _whole(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _number(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else format(v, "g")


@dataclass(frozen=True)
class SettingInfo:
    """What one campaign setting is: the declaration its validation, API field and CLI flag use.

    Attributes
    ----------
    help : str
        One line saying what the setting is (without its unit or default).
    kind : {"int", "float", "float_pair", "choice", "names"}
        A whole number, a finite number, two increasing numbers, one of `choices`, or a
        non-empty list of distinct `choices`.
    unit : str or None
        Unit of the value, e.g. ``"km"``; None for a pure number.
    ge, gt, le, lt : float or None
        Static bounds (>=, >, <=, <) of the value, or of each number of a ``float_pair``.
        Rules across settings (the Nyquist edge, a section of ten steps, a profile of one
        section) are in `CampaignSettings.validate`.
    choices : tuple of str
        The allowed names of a ``choice`` or ``names`` setting.
    none_means : str or None
        When not None the setting may be None, which means this (resolved against the
        region's dataset by `CampaignSettings.resolved`).
    requirement_text : str or None
        The phrase of the error message when it differs from the one derived from the bounds.
    """

    help: str
    kind: SettingKind
    unit: str | None = None
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    choices: tuple[str, ...] = ()
    none_means: str | None = None
    requirement_text: str | None = None

    def accepts(self, value: Any) -> bool:
        """Return whether ``value`` has this setting's type and lies within its static bounds."""
        if value is None:
            return self.none_means is not None
        if self.kind == "int":
            return _whole(value) and self._within(value)
        if self.kind == "float":
            return _finite(value) and self._within(value)
        if self.kind == "float_pair":
            return (
                isinstance(value, tuple)
                and len(value) == 2
                and all(_finite(v) and self._within(v) for v in value)
                and value[0] < value[1]
            )
        if self.kind == "choice":
            return value in self.choices
        return (  # names
            isinstance(value, tuple)
            and len(value) >= 1
            and all(v in self.choices for v in value)
            and len(set(value)) == len(value)
        )

    def _within(self, v: float) -> bool:
        return (
            (self.ge is None or v >= self.ge)
            and (self.gt is None or v > self.gt)
            and (self.le is None or v <= self.le)
            and (self.lt is None or v < self.lt)
        )

    def requirement(self) -> str:
        """Return what a valid value is, as the error message says it ("a positive number")."""
        if self.requirement_text is not None:
            return self.requirement_text
        if self.kind == "choice":
            return f"one of {', '.join(self.choices)}"
        if self.kind == "names":
            return f"distinct names among {', '.join(self.choices)}"
        if self.kind == "float_pair":
            return "two increasing positive numbers" if self.gt == 0 else "two increasing numbers"
        noun = "a whole number" if self.kind == "int" else "a number"
        bounds = [
            (op, b)
            for op, b in ((">=", self.ge), (">", self.gt), ("<=", self.le), ("<", self.lt))
            if b is not None
        ]
        ops = [op for op, _ in bounds]
        if ops == [">"] and self.gt == 0:
            return "a positive number" if self.kind == "float" else "a positive whole number"
        if ops == [">=", "<="]:
            low, high = _number(bounds[0][1]), _number(bounds[1][1])
            return (
                f"{noun} from {low} to {high}"
                if self.kind == "int"
                else f"{noun} in [{low}, {high}]"
            )
        if ops == [">", "<"]:
            return f"{noun} strictly between {_number(bounds[0][1])} and {_number(bounds[1][1])}"
        if not bounds:
            return noun if self.kind == "int" else "a finite number"
        return f"{noun} " + " and ".join(f"{op} {_number(b)}" for op, b in bounds)

    def described(self) -> str:
        """Return the help text with its unit: ``"L, length of each simulated profile, km"``."""
        return f"{self.help}, {self.unit}" if self.unit else self.help


@dataclass(frozen=True)
class DeclaredSetting:
    """One field of `CampaignSettings`: its canonical name, its default and its `SettingInfo`."""

    name: str
    default: Any
    info: SettingInfo


def _info(help: str, kind: SettingKind, **more: Any) -> dict[str, SettingInfo]:
    """Return the field metadata declaring one setting (see `SettingInfo`)."""
    return {SETTING_INFO_KEY: SettingInfo(help, kind, **more)}


@dataclass(frozen=True)
class CampaignSettings:
    """Settings of a simulated campaign and of the population built from it.

    Every field declares its `SettingInfo` in its metadata (`declared_settings` lists them).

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
        θ is drawn from its normal truncated below at it (by inversion).
    speed_min_kmh : float
        Each mean speed is drawn from its normal truncated below at it (by inversion), km/h.
    usage_model : {"dirichlet", "survey"} or None
        How each virtual customer's usage is drawn; None: ``survey`` when the dataset has
        individual rows, else ``dirichlet``.
    usage_concentration : float
        α₀ of the Dirichlet usage model.
    criteria : tuple of str
        Pseudo-damage criteria, a subset of sprung_acceleration, unsprung_acceleration,
        suspension_travel, tyre_force, suspension_force.
    design_quantile : float
        Population quantile that sets the durability target.
    bootstrap_replicates : int
        Replicates of the bootstrap confidence intervals.
    confidence_level : float
        Two-sided level of the bootstrap percentile intervals.
    s0_distribution : {"normal", "lognormal", "gamma"}
        Distribution of S0, always with the road type's tabulated mean and std: the normal
        truncated at S0 > 0 (the method's own), or a lognormal or gamma with exactly that mean
        and std. Each is drawn by inversion from the same single uniform of the S0 stream, so
        the three variants of one road share their random number (common random numbers).
    s0_scale : float
        Multiplies every drawn S0 (after the draw; the random numbers are unchanged). At β = 6
        the damage of every profile scales by s0_scale³.
    speed_scale : float
        Multiplies every drawn mean speed (after its truncated draw).
    roads_per_situation : int
        k, independent roads (S0, θ, profile) each simulated customer drives per situation,
        each L / k long; the damage of the situation is the sum of the k roads' damages and the
        mean speed stays one per situation. With k > 1 the draws of S0 and θ have shape
        (N, 15, k). L / k must be at least one section and one wavelength of the band's lower
        edge.
    tyre_envelope_m : float
        Length of the tyre's enveloping filter applied to generated profiles, m; 0 for none.
    sprung_mass_factor, unsprung_mass_factor, suspension_stiffness_factor,
    suspension_damping_factor, tyre_stiffness_factor : float
        Multiply that vehicle parameter (the sprung mass of every payload), after vehicle.json
        and the campaign's vehicle overrides: an override ``{"tyre_stiffness_factor": 1.25}``
        and the setting 1.25 together multiply kt by 1.5625.
    """

    simulations_per_situation: int = field(
        default=50,
        metadata=_info("N, simulated customers (each drives all 15 situations)", "int", ge=1),
    )
    profile_length_km: float = field(
        default=20.0,
        metadata=_info("L, length of each simulated profile", "float", unit="km", gt=0),
    )
    virtual_customers: int | None = field(
        default=None,
        metadata=_info("M, population size", "int", ge=1, none_means="the region's survey size"),
    )
    mileage_km: float = field(
        default=200_000.0, metadata=_info("target life mileage", "float", unit="km", gt=0)
    )
    speed_correlation: float = field(
        default=0.8,
        metadata=_info("correlation between one customer's situation speeds", "float", ge=0, le=1),
    )
    basquin_beta: float = field(
        default=6.0,
        metadata=_info("exponent of the pseudo-damage sum n * range^beta", "float", gt=0),
    )
    spatial_step_m: float = field(
        default=0.05,
        metadata=_info("spatial step of generated profiles", "float", unit="m", gt=0),
    )
    band_per_m: tuple[float, float] = field(
        default=(0.01, 10.0),
        metadata=_info(
            "spatial-frequency band of generated profiles (two numbers)",
            "float_pair",
            unit="1/m",
            gt=0,
        ),
    )
    section_length_m: float = field(
        default=200.0,
        metadata=_info(
            "length of a stationary road section (at least 10 spatial steps)",
            "float",
            unit="m",
            gt=0,
            requirement_text="a number of at least 10 spatial steps",
        ),
    )
    theta_min: float = field(
        default=0.2, metadata=_info("theta is drawn truncated below at it", "float", gt=0)
    )
    speed_min_kmh: float = field(
        default=5.0,
        metadata=_info("mean speeds are drawn truncated below at it", "float", unit="km/h", gt=0),
    )
    usage_model: str | None = field(
        default=None,
        metadata=_info(
            "how each virtual customer's usage is drawn",
            "choice",
            choices=USAGE_MODELS,
            none_means="survey when the dataset has survey rows, else dirichlet",
        ),
    )
    usage_concentration: float = field(
        default=20.0, metadata=_info("alpha0 of the Dirichlet usage model", "float", gt=0)
    )
    criteria: tuple[str, ...] = field(
        default=DEFAULT_CRITERIA,
        metadata=_info("pseudo-damage criteria", "names", choices=CRITERIA),
    )
    design_quantile: float = field(
        default=0.99,
        metadata=_info("population quantile that sets the durability target", "float", gt=0, lt=1),
    )
    bootstrap_replicates: int = field(
        default=1000,
        metadata=_info("replicates of the bootstrap intervals", "int", ge=10, le=100_000),
    )
    confidence_level: float = field(
        default=0.95,
        metadata=_info("two-sided level of the bootstrap intervals", "float", gt=0, lt=1),
    )
    s0_distribution: str = field(
        default="normal",
        metadata=_info(
            "distribution of S0 (table mean and std; normal truncated at S0 > 0)",
            "choice",
            choices=S0_DISTRIBUTIONS,
        ),
    )
    s0_scale: float = field(default=1.0, metadata=_info("factor on every drawn S0", "float", gt=0))
    speed_scale: float = field(
        default=1.0, metadata=_info("factor on every drawn mean speed", "float", gt=0)
    )
    roads_per_situation: int = field(
        default=1,
        metadata=_info(
            "k, independent roads of length L/k per customer and situation", "int", ge=1
        ),
    )
    tyre_envelope_m: float = field(
        default=0.0,
        metadata=_info("tyre enveloping length (0: none)", "float", unit="m", ge=0),
    )
    sprung_mass_factor: float = field(
        default=1.0, metadata=_info("factor on the sprung mass of every payload", "float", gt=0)
    )
    unsprung_mass_factor: float = field(
        default=1.0, metadata=_info("factor on the unsprung mass", "float", gt=0)
    )
    suspension_stiffness_factor: float = field(
        default=1.0, metadata=_info("factor on the suspension stiffness", "float", gt=0)
    )
    suspension_damping_factor: float = field(
        default=1.0, metadata=_info("factor on the suspension damping", "float", gt=0)
    )
    tyre_stiffness_factor: float = field(
        default=1.0,
        metadata=_info(
            "factor on the tyre stiffness (after any vehicle override, e.g. 1.25)", "float", gt=0
        ),
    )

    def __post_init__(self) -> None:
        self.validate()

    # -- validation -------------------------------------------------------------------------
    def validate(self) -> None:
        """Check every setting; raise `SettingsError` naming the first bad one.

        First each setting on its own against its declaration (type and static bounds), in
        declaration order; then the rules across settings.
        """

        def message(name: str, what: str) -> str:
            return f"{name} must be {what} (got {getattr(self, name)!r})"

        def need(ok: bool, name: str, what: str) -> None:
            if not ok:
                raise SettingsError(message(name, what), field=name)

        # Every setting bad on its own is named at once (a form marks them all); the rules
        # across settings need each one valid, so they come after.
        bad = [
            (s.name, message(s.name, s.info.requirement()))
            for s in declared_settings(type(self))
            if not s.info.accepts(getattr(self, s.name))
        ]
        if bad:
            raise SettingsError(bad[0][1], field=bad[0][0], errors=bad)
        band = self.band_per_m
        need(
            band[1] <= 0.5 / self.spatial_step_m * (1 + 1e-12),
            "band_per_m",
            f"at most the Nyquist frequency {0.5 / self.spatial_step_m:g} 1/m at its upper edge",
        )
        need(
            self.section_length_m >= 10 * self.spatial_step_m,
            "section_length_m",
            "a number of at least 10 spatial steps",
        )
        need(
            self.profile_length_km * 1000.0 >= self.section_length_m,
            "profile_length_km",
            "at least one section long",
        )
        k = self.roads_per_situation
        if k > 1:
            road_m = self.profile_length_m / k
            # The relative slack forgives the rounding of L / k (20 km over 3 roads, say).
            need(
                road_m * (1 + 1e-12) >= max(self.section_length_m, 1.0 / band[0]),
                "roads_per_situation",
                f"small enough that each road (L/k = {road_m:g} m) is at least one section "
                f"({self.section_length_m:g} m) and one wavelength 1/band_per_m[0] "
                f"({1.0 / band[0]:g} m) long",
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
            raise SettingsError(
                "usage_model 'survey' needs individual survey rows in the dataset",
                field="usage_model",
            )
        m = self.virtual_customers if self.virtual_customers is not None else surveyed_customers
        return dataclasses.replace(self, usage_model=model, virtual_customers=m)

    # -- (de)serialisation ------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Return every setting by its canonical name (JSON-ready)."""
        out = dataclasses.asdict(self)
        for s in declared_settings(type(self)):
            if s.info.kind in ("float_pair", "names"):
                out[s.name] = list(out[s.name])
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
            raise SettingsError(f"unknown setting(s): {', '.join(unknown)}", field=unknown[0])
        kwargs = dict(data)
        for s in declared_settings(cls):
            v = kwargs.get(s.name)
            if s.info.kind in ("float_pair", "names") and isinstance(v, list):
                kwargs[s.name] = tuple(v)
            # JSON has no int/float distinction for whole floats; accept 50.0 for a count.
            elif s.info.kind == "int" and isinstance(v, float) and v.is_integer():
                kwargs[s.name] = int(v)
            elif s.info.kind == "float" and isinstance(v, int) and not isinstance(v, bool):
                kwargs[s.name] = float(v)
        return cls(**kwargs)


def declared_settings(settings_class: type[Any] | None = None) -> tuple[DeclaredSetting, ...]:
    """Return every campaign setting's declaration, in field order.

    The service builds its request schema and the CLI its flags from this, so neither keeps a
    list of its own.

    Parameters
    ----------
    settings_class : dataclass type, optional
        `CampaignSettings` (the default) or a dataclass extending it; every field must carry
        a `SettingInfo` under `SETTING_INFO_KEY`.
    """
    if settings_class is None or settings_class is CampaignSettings:
        return _DECLARED
    return _read_declaration(settings_class)


def _read_declaration(settings_class: type[Any]) -> tuple[DeclaredSetting, ...]:
    return tuple(
        DeclaredSetting(f.name, f.default, f.metadata[SETTING_INFO_KEY])
        for f in dataclasses.fields(settings_class)
    )


_DECLARED = _read_declaration(CampaignSettings)
