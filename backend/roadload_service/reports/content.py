"""What a report of a campaign, a comparison, a study or a schedule holds.

Its tables and figures are read from the database and the result files.

Every builder raises the owning service's errors (not found, wrong state), which the views map
to problems; nothing here writes. Figures are the API's own Plotly figures
(`roadload_service.campaigns.plots`, `roadload_service.studies.plots`,
`roadload_service.schedules.plots`) drawn as SVG, so the report shows what the dashboard shows.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from typing import Any

from sqlalchemy.orm import Session

from roadload import SITUATIONS, declared_settings
from roadload_service.auth.models import User
from roadload_service.campaigns import comparisons, plots, result_files, results
from roadload_service.campaigns.models import Campaign
from roadload_service.campaigns.service import CampaignStateError
from roadload_service.datasets.models import DatasetVersion
from roadload_service.reports.document import Cell, Figure, Report, Section, Table, Text
from roadload_service.reports.document import key_values as _kv
from roadload_service.reports.svg import figure_svg
from roadload_service.schedules import plots as schedule_plots
from roadload_service.schedules import service as schedules
from roadload_service.settings import Settings
from roadload_service.studies import plots as study_plots
from roadload_service.studies import service as studies

PSEUDO_DAMAGE = (
    "Pseudo-damage D of a criterion is Σ n·Δ^β over the rainflow ranges Δ of the criterion's "
    "signal (an acceleration, m/s²) over the customer's mileage, with β the Basquin exponent: "
    "its unit is (m/s²)^β. It is relative only: ratios of pseudo-damage between customers, "
    "populations or vehicles are meaningful, absolute values are not a fatigue damage. "
    "D(q) is the q quantile of the virtual customers' pseudo-damage; its interval is a "
    "bootstrap percentile interval over the virtual customers."
)
"""The definition every report starts with (METHOD.md's pseudo-damage, in one paragraph)."""

LIFE = (
    "Mean fatigue life M_fl = R_t / D · mileage, in km: with the target damage R_t set to the "
    "reference population's design quantile D(q*), the reference's q* customer lives exactly "
    "the target mileage. The ratio to the reference is D(q*) of a campaign over that of the "
    "reference, with its paired bootstrap interval when the two share their roads (same seed "
    "and dataset version)."
)


def _now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")


def _when(value: datetime | str | None) -> str | None:
    if value is None:
        return None
    if isinstance(value, datetime):
        return value.strftime("%Y-%m-%d %H:%M:%S UTC")
    return str(value)


def _user(session: Session, user_id: int | None) -> str | None:
    if user_id is None:
        return None
    user = session.get(User, user_id)
    return user.username if user is not None else f"user {user_id} (deleted)"


def _value(value: Any) -> Cell:
    """Return a setting's value as a cell (lists and mappings written out)."""
    if isinstance(value, list | tuple):
        return ", ".join(str(_value(v)) for v in value)
    if isinstance(value, Mapping):
        return "; ".join(f"{k}: {_value(v)}" for k, v in value.items())
    if isinstance(value, str | int | float | bool) or value is None:
        return value
    return str(value)


def settings_table(columns: Sequence[tuple[str, Mapping[str, Any]]], slug: str) -> Table:
    """Return every declared campaign setting with its description, unit and value.

    ``columns`` are (label, settings) pairs: one campaign, or every campaign of a comparison.
    A value all of them share is written once; one that differs is written per campaign
    (``label: value; …``), so the table keeps its four columns (and its page width) however
    many campaigns are compared. Settings a document holds that are not declared (none
    today) follow, undescribed.
    """
    declared = declared_settings()
    names = [d.name for d in declared]
    extra = [n for _, s in columns for n in s if n not in names]
    rows = []
    by_name = {d.name: d for d in declared}
    for name in names + list(dict.fromkeys(extra)):
        info = by_name[name].info if name in by_name else None
        description = info.help if info is not None else ""
        unit = info.unit if info is not None and info.unit else ""
        values = [_value(s.get(name)) for _, s in columns]
        if len(set(map(repr, values))) <= 1:
            value: Cell = values[0] if values else None
        else:
            value = "; ".join(
                f"{label}: {v}" for (label, _), v in zip(columns, values, strict=True)
            )
        rows.append((name, description, unit, value))
    note = "Every campaign setting as run (defaults included), described as METHOD.md declares it."
    if len(columns) > 1:
        note += " A value that differs between the campaigns is given for each."
    return Table(slug, "Settings", ("setting", "description", "unit", "value"), tuple(rows), note)


def vehicle_table(vehicle: Mapping[str, Any], overrides: Mapping[str, Any], slug: str) -> Table:
    """Return the vehicle parameters as simulated (the snapshot, overrides applied)."""
    rows: list[tuple[Cell, ...]] = []
    for name, value in vehicle.items():
        if isinstance(value, Mapping):  # per payload (the sprung mass)
            rows += [(name, f"payload {k}", _value(v)) for k, v in value.items()]
        else:
            rows.append((name, "", _value(value)))
    for name, value in overrides.items():
        rows.append((f"override: {name}", "", _value(value)))
    return Table(slug, "Vehicle", ("parameter", "case", "value"), tuple(rows))


def dataset_tables(doc: Mapping[str, Any], prefix: str) -> list[Table]:
    """Return the dataset version's road-type statistics and usage table of a result."""
    dataset = doc.get("dataset", {})
    out = []
    road_types = dataset.get("road_types", {})
    if road_types:
        keys = ("S0_mean", "S0_std", "theta_mean", "theta_std", "speed_mean", "speed_std")
        out.append(
            Table(
                f"{prefix}dataset_road_types",
                "Dataset: road types",
                (
                    "road type",
                    "S0 mean (m³)",
                    "S0 std (m³)",
                    "θ mean",
                    "θ std",
                    "speed mean (km/h)",
                    "speed std (km/h)",
                ),
                tuple(
                    (name, *(_value(stats.get(k)) for k in keys))
                    for name, stats in road_types.items()
                ),
                "S0: road unevenness (ISO 8608 reference PSD level), θ: waviness; speeds km/h.",
            )
        )
    usage = dataset.get("usage_percent", {})
    if usage:
        payloads = list(dict.fromkeys(p for row in usage.values() for p in row))
        out.append(
            Table(
                f"{prefix}dataset_usage",
                "Dataset: mean usage (% of the mileage)",
                ("road type", *(f"payload {p}" for p in payloads)),
                tuple(
                    (name, *(_value(row.get(p)) for p in payloads)) for name, row in usage.items()
                ),
            )
        )
    return out


def quantile_tables(doc: Mapping[str, Any], prefix: str = "") -> list[Table]:
    """Return the quantile table and the design-quantile interval table of a result."""
    quantiles = doc.get("quantiles", {})
    keys = list(dict.fromkeys(k for row in quantiles.values() for k in row))
    beta = float(doc["settings"]["basquin_beta"])
    out = [
        Table(
            f"{prefix}quantiles",
            "Pseudo-damage quantiles of the population",
            ("criterion", *(f"D({k})" for k in keys)),
            tuple((name, *(_value(row.get(k)) for k in keys)) for name, row in quantiles.items()),
            f"Unit (m/s²)^{beta:g}, relative; at {doc['settings']['mileage_km']:g} km.",
        )
    ]
    intervals = doc.get("design_quantile_interval", {})
    if intervals:
        out.append(
            Table(
                f"{prefix}design_quantile_interval",
                "Design quantile and its bootstrap interval",
                ("criterion", "q", "D(q)", "low", "high", "confidence level"),
                tuple(
                    (
                        name,
                        _value(i.get("quantile", doc["settings"]["design_quantile"])),
                        _value(i["estimate"]),
                        _value(i["low"]),
                        _value(i["high"]),
                        _value(i["confidence_level"]),
                    )
                    for name, i in intervals.items()
                ),
                f"Percentile bootstrap over the virtual customers, "
                f"{doc['settings']['bootstrap_replicates']} replicates.",
            )
        )
    return out


def own_life_table(doc: Mapping[str, Any], slug: str = "life_table") -> Table:
    """Return each quantile's mean fatigue life against the campaign's own design quantile.

    M_fl(q) = D(q*) / D(q) · mileage, km, per criterion: the q* customer lives exactly the
    target mileage (METHOD.md §8 with the campaign as its own reference).
    """
    settings = doc["settings"]
    mileage = float(settings["mileage_km"])
    q_star = float(settings["design_quantile"])
    quantiles = doc.get("quantiles", {})
    keys = list(dict.fromkeys(k for row in quantiles.values() for k in row))
    rows: list[tuple[Cell, ...]] = []
    for name, row in quantiles.items():
        target = float(doc["design_quantile_interval"][name]["estimate"])
        rows.append(
            (
                name,
                *(
                    target / float(row[k]) * mileage if float(row.get(k, 0.0)) > 0 else None
                    for k in keys
                ),
            )
        )
    return Table(
        slug,
        f"Mean fatigue life M_fl (km) against the campaign's own target D({q_star:g})",
        ("criterion", *(f"M_fl({k})" for k in keys)),
        tuple(rows),
        f"M_fl(q) = D({q_star:g}) / D(q) · {mileage:g} km: the {q_star:g} customer lives the "
        "target mileage; a comparison gives the life against another reference.",
    )


def _inverse(ratio: Mapping[str, Any]) -> tuple[Cell, Cell, Cell]:
    """Return (estimate, low, high) of 1 / ratio: a percentile interval maps through 1/x."""

    def inv(value: Any) -> float | None:
        x = float(value)
        return 1.0 / x if x > 0 else None

    return inv(ratio["estimate"]), inv(ratio["high"]), inv(ratio["low"])


def _figure(slug: str, title: str, fig: Mapping[str, Any], note: str = "") -> Figure:
    return Figure(slug, title, figure_svg(fig, ident=slug), note)


def _provenance(pairs: list[tuple[str, Cell]], provenance: Mapping[str, Any], slug: str) -> Table:
    for key, value in provenance.items():
        pairs.append((f"provenance: {key}", _value(value)))
    return _kv(slug, "Provenance", pairs)


def _version(session: Session, version_id: int) -> DatasetVersion | None:
    return session.get(DatasetVersion, version_id)


def _version_rows(session: Session, version_id: int) -> list[tuple[str, Cell]]:
    version = _version(session, version_id)
    if version is None:
        return [("dataset version", f"id {version_id} (gone)")]
    return [
        ("region", version.region.name),
        ("dataset version", f"{version.region.name} v{version.number} (id {version.id})"),
        ("dataset version reason", version.reason),
        ("dataset source", version.source or None),
        ("surveyed customers", version.surveyed_customers),
        ("survey sha256", version.survey_sha256),
    ]


# -- campaign -------------------------------------------------------------------------------------
def campaign_report(session: Session, settings: Settings, campaign_id: int) -> Report:
    """Return the report of succeeded campaign ``campaign_id``.

    Raises
    ------
    CampaignNotFoundError
        No such campaign.
    CampaignStateError
        It has not succeeded (no result yet).
    """
    campaign = results.get_campaign(session, campaign_id)
    described = results.describe(session, campaign)
    doc = result_files.result_document(settings, campaign)
    criteria = [str(c) for c in doc["settings"]["criteria"]]
    label = comparisons.label(campaign, str(doc["region"]))
    summary: list[tuple[str, Cell]] = [
        ("campaign", label),
        ("status", described["status"]),
        ("owner", _user(session, campaign.owner_id)),
        *_version_rows(session, campaign.dataset_version_id),
        ("vehicle", f"vehicle id {campaign.vehicle_id}" if campaign.vehicle_id else "default"),
        ("seed", int(campaign.seed)),
        ("parent campaign (variant of)", campaign.parent_id),
        ("simulated customers N", doc["settings"]["simulations_per_situation"]),
        ("profile length L (km)", doc["settings"]["profile_length_km"]),
        ("virtual customers M", doc["settings"]["virtual_customers"]),
        ("criteria", ", ".join(criteria)),
    ]
    figures: list[Figure] = []
    for name in criteria:
        figures.append(
            _figure(
                f"quantile_{name}",
                f"Population quantiles of {name}",
                plots.quantile_figure([(label, doc)], name),
                "virtual customers on a normal-probability axis; diamond: the design quantile "
                "with its bootstrap interval",
            )
        )
    figures.append(
        _figure(
            "contributions",
            "Damage share per life situation",
            plots.contributions_figure(doc, criteria),
        )
    )
    for name in criteria:
        figures.append(
            _figure(
                f"convergence_{name}",
                f"Convergence of the design quantile of {name}",
                plots.convergence_figure(doc, name),
            )
        )
    contributions = Table(
        "contributions",
        "Damage share per life situation (%)",
        ("road type", "payload", *criteria),
        tuple(
            (
                s.road_type,
                s.payload,
                *(100.0 * float(doc["contributions"][c][s.key]) for c in criteria),
            )
            for s in SITUATIONS
        ),
    )
    provenance = _provenance(
        [
            ("created", _when(campaign.created_at)),
            ("started", _when(described["started_at"])),
            ("finished", _when(described["finished_at"])),
            ("result schema version", doc.get("schema_version")),
            ("random streams", doc.get("random_streams")),
        ],
        doc.get("provenance", {}),
        "provenance",
    )
    return Report(
        title=f"Campaign {label}: durability report",
        subtitle=f"region {doc['region']}, seed {campaign.seed}",
        filename_stem=f"campaign{campaign.id}_report",
        generated=_now(),
        sections=(
            Section(
                "Summary",
                (
                    Text(PSEUDO_DAMAGE),
                    _kv("summary", "Campaign", summary),
                    *quantile_tables(doc),
                    own_life_table(doc),
                ),
            ),
            Section("Figures", tuple(figures)),
            Section("Damage by life situation", (contributions,)),
            Section(
                "Settings",
                (settings_table([(f"campaign {campaign.id}", doc["settings"])], "settings"),),
            ),
            Section(
                "Vehicle and dataset",
                (
                    vehicle_table(doc["vehicle"], doc.get("vehicle_overrides", {}), "vehicle"),
                    *dataset_tables(doc, ""),
                ),
            ),
            Section("Provenance", (provenance,)),
        ),
    )


# -- comparison -----------------------------------------------------------------------------------
def comparison_report(session: Session, settings: Settings, comparison_id: int) -> Report:
    """Return the report of comparison ``comparison_id``: life tables, ratios, curves.

    The figures need the compared campaigns' results; when one has been deleted since, the
    report says so in their place (the life tables, stored with the comparison, remain).

    Raises
    ------
    CampaignNotFoundError
        No such comparison.
    CampaignStateError
        It has no result.
    """
    row = comparisons.get_comparison(session, comparison_id)
    if row.result is None:
        raise CampaignStateError(f"comparison {row.id} has no result")
    result = row.result
    tables = list(result["tables"])
    keys = [str(k) for k in result.get("quantiles", list(tables[0]["damage"]) if tables else [])]
    reference = next(
        (t for t in tables if int(t["campaign_id"]) == row.reference_campaign_id), None
    )
    reference_label = str(reference["label"]) if reference else f"#{row.reference_campaign_id}"
    summary: list[tuple[str, Cell]] = [
        ("comparison", f"#{row.id}"),
        ("owner", _user(session, row.owner_id)),
        ("reference", reference_label),
        ("criterion", row.criterion),
        ("design quantile q*", row.design_quantile),
        ("target mileage (km)", result["mileage_km"]),
        ("target damage R_t = D(q*) of the reference", result["target_damage"]),
    ]
    campaigns: list[tuple[str, Campaign | None]] = [
        (str(t["label"]), session.get(Campaign, int(t["campaign_id"]))) for t in tables
    ]
    compared_rows: list[tuple[Cell, ...]] = []
    for (label, campaign), table in zip(campaigns, tables, strict=True):
        if campaign is None:
            compared_rows.append((label, table["region"], None, None, None, "deleted"))
            continue
        version = _version(session, campaign.dataset_version_id)
        compared_rows.append(
            (
                label,
                table["region"],
                f"v{version.number} (id {version.id})" if version else None,
                int(campaign.seed),
                f"id {campaign.vehicle_id}" if campaign.vehicle_id else "default",
                ", ".join(f"{k}={v}" for k, v in campaign.vehicle_overrides.items()) or None,
            )
        )
    life = Table(
        "life_table",
        f"Life table: mean fatigue life M_fl (km) per quantile, {row.criterion}",
        ("campaign", *(f"M_fl({k})" for k in keys)),
        tuple((str(t["label"]), *(_value(t["life_km"][k]) for k in keys)) for t in tables),
        LIFE,
    )
    damage = Table(
        "damage_table",
        f"Pseudo-damage per quantile, {row.criterion}",
        ("campaign", *(f"D({k})" for k in keys)),
        tuple((str(t["label"]), *(_value(t["damage"][k]) for k in keys)) for t in tables),
    )
    level = f"{100 * float(tables[0]['design_ratio']['confidence_level']):g} %" if tables else ""
    ratios = Table(
        "ratios",
        f"Design quantile D({row.design_quantile:g}) against the reference, {level} intervals",
        (
            "campaign",
            "damage ratio",
            "damage ratio low",
            "damage ratio high",
            "life ratio",
            "life ratio low",
            "life ratio high",
            "paired",
        ),
        tuple(
            (
                str(t["label"]),
                _value(t["design_ratio"]["estimate"]),
                _value(t["design_ratio"]["low"]),
                _value(t["design_ratio"]["high"]),
                *_inverse(t["design_ratio"]),
                bool(t.get("paired", False)),
            )
            for t in tables
        ),
        "Damage ratio D(q*) / D_ref(q*); life ratio M_fl(q*) / M_fl,ref(q*), its inverse (the "
        "interval's ends swap). Paired: bootstrap over common random numbers (same roads); "
        "otherwise independent.",
    )
    design_life = Table(
        "design_life",
        f"Design life M_fl({row.design_quantile:g}) (km) with its {level} interval",
        ("campaign", "M_fl (km)", "low (km)", "high (km)", "confidence level"),
        tuple(
            (
                str(t["label"]),
                _value(t["design_life_km"]["estimate"]),
                _value(t["design_life_km"]["low"]),
                _value(t["design_life_km"]["high"]),
                _value(t["design_life_km"]["confidence_level"]),
            )
            for t in tables
        ),
    )
    try:
        curves = comparisons.comparison_curves(session, settings, row)
    except CampaignStateError as exc:
        figure_items: tuple[Figure | Text, ...] = (Text(f"No figures: {exc}."),)
        docs: list[tuple[str, Mapping[str, Any]]] = []
    else:
        docs = list(curves)
        figure_items = (
            _figure(
                "quantile",
                f"Population quantiles of {row.criterion}",
                plots.quantile_figure(curves, row.criterion, show_interval=False),
            ),
            _figure(
                "life",
                "Mean fatigue life against the cumulative proportion of the population",
                plots.life_figure(result, curves),
                "markers: the life table's quantiles; dashed: the target mileage",
            ),
        )
    setting_items: tuple[Table | Text, ...] = (
        (settings_table([(label, d["settings"]) for label, d in docs], "settings"),)
        if docs
        else (Text("Settings unavailable: a compared campaign has been deleted."),)
    )
    return Report(
        title=f"Comparison #{row.id}: life against {reference_label}",
        subtitle=f"criterion {row.criterion}, q* = {row.design_quantile:g}",
        filename_stem=f"comparison{row.id}_report",
        generated=_now(),
        sections=(
            Section(
                "Summary",
                (
                    Text(PSEUDO_DAMAGE),
                    _kv("summary", "Comparison", summary),
                    Table(
                        "campaigns",
                        "Compared campaigns",
                        ("campaign", "region", "dataset version", "seed", "vehicle", "overrides"),
                        tuple(compared_rows),
                    ),
                ),
            ),
            Section("Life tables and ratios", (life, ratios, design_life, damage)),
            Section("Figures", figure_items),
            Section("Settings", setting_items),
            Section(
                "Provenance",
                (
                    _kv(
                        "provenance",
                        "Provenance",
                        [
                            ("created", _when(row.created_at)),
                            ("campaign ids", ", ".join(str(i) for i in row.campaign_ids)),
                        ],
                    ),
                ),
            ),
        ),
    )


# -- study ----------------------------------------------------------------------------------------
def _variant_docs(
    session: Session, settings: Settings, study: Any
) -> list[tuple[str, Mapping[str, Any]]]:
    curves: list[tuple[str, Mapping[str, Any]]] = []
    for variant in study.plan["variants"]:
        path = studies.variant_path(session, settings, study, int(variant["index"]))
        stat = os.stat(path)
        doc = result_files.document(path, (str(path), stat.st_mtime_ns, stat.st_size))
        curves.append((str(variant["label"]), doc))
    return curves


def study_report(session: Session, settings: Settings, study_id: int) -> Report:
    """Return the report of succeeded study ``study_id``: variants, ratios, tornado, curves.

    Raises
    ------
    StudyNotFoundError
        No such study.
    StudyStateError
        It has not succeeded.
    """
    study = studies.get_study(session, study_id)
    described = studies.status_of(session, study_id)
    doc = studies.study_document(session, settings, study)
    criteria = [str(c) for c in doc["criteria"]]
    q = float(doc["design_quantile"])
    name = f"#{study.id} {study.name}" if study.name else f"#{study.id}"
    summary: list[tuple[str, Cell]] = [
        ("study", name),
        ("status", described["status"]),
        ("owner", _user(session, study.owner_id)),
        *_version_rows(session, study.dataset_version_id),
        ("vehicle", f"vehicle id {study.vehicle_id}" if study.vehicle_id else "default"),
        ("seed", int(study.seed)),
        ("reference campaign", study.reference_campaign_id),
        (
            "factors",
            "; ".join(
                f"{f['name']}: {', '.join(f'{v:g}' for v in f['levels'])}"
                for f in doc["factors"]
                if "levels" in f
            )
            or ", ".join(sorted({str(f["name"]) for f in doc["factors"]})),
        ),
        ("variants", len(study.plan["variants"])),
    ]
    variants = Table(
        "variants",
        "Study variants",
        ("index", "label", "factor", "level", "simulates"),
        tuple(
            (
                int(v["index"]),
                str(v["label"]),
                v.get("factor"),
                _value(v.get("level")),
                bool(v.get("simulates", False)),
            )
            for v in study.plan["variants"]
        ),
        "Each variant is a campaign with the baseline's seed and dataset version; a variant "
        "that does not simulate reuses the baseline's simulations.",
    )
    effect_tables = []
    for criterion in criteria:
        base = doc["baseline"]["design_quantile_interval"][criterion]
        rows: list[tuple[Cell, ...]] = [
            ("baseline", base["estimate"], base["low"], base["high"], 1.0, None, None, None)
        ]
        for f in doc["factors"]:
            interval = f["design_quantile_interval"][criterion]
            ratio = f["ratio"][criterion]
            rows.append(
                (
                    str(f["label"]),
                    _value(interval["estimate"]),
                    _value(interval["low"]),
                    _value(interval["high"]),
                    _value(ratio["value"]),
                    _value(ratio["low"]),
                    _value(ratio["high"]),
                    _value(f.get("elasticity", {}).get(criterion)),
                )
            )
        effect_tables.append(
            Table(
                f"effects_{criterion}",
                f"Design quantile D({q:g}) of {criterion} per variant, ratio to the baseline",
                (
                    "variant",
                    f"D({q:g})",
                    "low",
                    "high",
                    "ratio",
                    "ratio low",
                    "ratio high",
                    "elasticity",
                ),
                tuple(rows),
                "Intervals: bootstrap percentile; ratios paired over common random numbers. "
                "Elasticity: d ln D / d ln(factor).",
            )
        )
    baseline_quantiles = Table(
        "baseline_quantiles",
        "Baseline pseudo-damage quantiles",
        ("criterion", *(f"D({k})" for k in next(iter(doc["baseline"]["quantiles"].values())))),
        tuple(
            (c, *(_value(v) for v in row.values()))
            for c, row in doc["baseline"]["quantiles"].items()
        ),
    )
    curves = _variant_docs(session, settings, study)
    figures: list[Figure] = []
    for criterion in criteria:
        figures.append(
            _figure(
                f"tornado_{criterion}",
                f"Sensitivity of D({q:g}) of {criterion}",
                study_plots.tornado_figure(doc, criterion),
                "bars: ratio to the baseline on a log scale, whiskers: paired bootstrap interval",
            )
        )
    for criterion in criteria:
        figures.append(
            _figure(
                f"quantile_{criterion}",
                f"Population quantiles of {criterion}: study variants",
                study_plots.quantile_curves_figure(curves, criterion),
            )
        )
    baseline_doc = curves[0][1]
    return Report(
        title=f"Study {name}: sensitivity report",
        subtitle=f"region {doc['region']}, seed {study.seed}, {len(curves)} variants",
        filename_stem=f"study{study.id}_report",
        generated=_now(),
        sections=(
            Section(
                "Summary",
                (Text(PSEUDO_DAMAGE), _kv("summary", "Study", summary), variants),
            ),
            Section("Effects", (*effect_tables, baseline_quantiles)),
            Section("Figures", tuple(figures)),
            Section("Settings", (settings_table([("baseline", doc["settings"])], "settings"),)),
            Section(
                "Vehicle and dataset",
                (
                    vehicle_table(doc["vehicle"], doc.get("vehicle_overrides", {}), "vehicle"),
                    *dataset_tables(baseline_doc, ""),
                ),
            ),
            Section(
                "Provenance",
                (
                    _provenance(
                        [("created", _when(study.created_at))],
                        doc.get("provenance", {}),
                        "provenance",
                    ),
                ),
            ),
        ),
    )


# -- schedule -------------------------------------------------------------------------------------
SCHEDULE_RATIO = (
    "Achieved pseudo-damage A_k = Σ_e laps_e · d_e,k of the events' per-lap damage d_e,k, and "
    "its ratio to the target T_k, per criterion k and Basquin slope β: 1 is a perfect match; a "
    "ratio above 1 means the test is more severe than the target on that criterion at that "
    "slope. At the campaign's β both come from exact rainflow; at the other slopes from the "
    "range spectra (the campaign's bins), so target and events are binned alike."
)


def _slope_blocks(doc: Mapping[str, Any]) -> list[tuple[float, Mapping[str, Any]]]:
    """Return (β, block) of a schedule: the campaign's β first, then each other slope's.

    A block holds ``from``, ``target``, ``achieved`` and ``ratio`` per criterion. A slope
    equal to the campaign's β is the same block (the solver matched it once) and is not
    repeated, as the dashboard's ratio table does.
    """
    beta = float(doc["beta"])
    top = {"from": "exact rainflow", **{k: doc[k] for k in ("target", "achieved", "ratio")}}
    out: list[tuple[float, Mapping[str, Any]]] = [(beta, top)]
    out += [(float(k), b) for k, b in doc.get("slopes", {}).items() if float(k) != beta]
    return out


def _target_customer(doc: Mapping[str, Any]) -> str:
    """Return the target in words: whose damage the schedule reproduces."""
    q = float(doc["quantile"])
    customer = doc.get("target_customer")
    if doc["target_mode"] == "customer" and customer:
        return (
            f"virtual customer {customer['index']} (simulated customer "
            f"{customer['simulated_customer']}): the {q:g} quantile of {customer['quantile_of']}"
        )
    return f"each criterion's own {q:g} quantile of the customers' damage (envelope)"


def schedule_report(session: Session, settings: Settings, schedule_id: int) -> Report:
    """Return the report of succeeded schedule ``schedule_id``: laps, ratios, spectra, settings.

    The campaign's settings, vehicle and provenance come from schedule.json (as the schedule
    was derived); the dataset version from the campaign's row, while it exists.

    Raises
    ------
    ScheduleNotFoundError
        No such schedule.
    ScheduleStateError
        It has not succeeded (no schedule.json).
    """
    schedule = schedules.get_schedule(session, schedule_id)
    described = schedules.status_of(session, schedule_id)
    doc = schedules.schedule_document(session, settings, schedule)
    criteria = [str(c) for c in doc["criteria"]]
    source = doc["campaign"]
    region = str(source["region"])
    name = f"#{schedule.id} {schedule.name}" if schedule.name else f"#{schedule.id}"
    campaign = (
        session.get(Campaign, schedule.campaign_id) if schedule.campaign_id is not None else None
    )
    campaign_id = source.get("campaign_id", schedule.campaign_id)
    if campaign is not None:
        campaign_label: Cell = comparisons.label(campaign, region)
        version_rows = _version_rows(session, campaign.dataset_version_id)
    else:
        campaign_label = f"#{campaign_id} (deleted)" if campaign_id is not None else "deleted"
        version_rows = [("region", region), ("dataset version", "unknown: campaign deleted")]
    summary: list[tuple[str, Cell]] = [
        ("schedule", name),
        ("status", described["status"]),
        ("owner", _user(session, schedule.owner_id)),
        ("created", _when(schedule.created_at)),
        ("campaign", campaign_label),
        *version_rows,
        ("seed", int(source["seed"])),
        ("target mode", str(doc["target_mode"])),
        ("quantile q", float(doc["quantile"])),
        ("target", _target_customer(doc)),
        ("Basquin exponent β of the campaign", float(doc["beta"])),
        ("slopes matched β", ", ".join(f"{b:g}" for b, _ in _slope_blocks(doc))),
        ("criteria", ", ".join(criteria)),
        ("weights", _value(doc.get("weights", {}))),
    ]
    totals = _kv(
        "totals",
        "Totals",
        [
            ("test km", float(doc["test_km"])),
            ("target mileage (km)", float(doc["mileage_km"])),
            ("equivalence ratio (mileage / test km)", float(doc["equivalence_ratio"])),
            ("laps", sum(int(e["repetitions"]) for e in doc["events"])),
        ],
    )
    events = Table(
        "events",
        "Events and their laps",
        (
            "event",
            "road",
            "source",
            "speed (km/h)",
            "payload",
            "lap (km)",
            "laps",
            "km",
            "laps (continuous)",
        ),
        tuple(
            (
                str(e["name"]),
                str(e["road"]),
                _value(e.get("source")),
                float(e["speed_kmh"]),
                str(e["payload"]),
                float(e["lap_km"]),
                int(e["repetitions"]),
                int(e["repetitions"]) * float(e["lap_km"]),
                float(e["repetitions_continuous"]),
            )
            for e in doc["events"]
        ),
        "km = laps × lap km. Laps (continuous): the solver's optimum before it was made whole.",
    )
    beta = float(doc["beta"])
    damage = Table(
        "lap_damage",
        f"Pseudo-damage of one lap per event (β = {beta:g})",
        ("event", *criteria),
        tuple((str(e["name"]), *(float(e["damage"][c]) for c in criteria)) for e in doc["events"]),
        f"Unit: each criterion's signal unit to the power {beta:g} (e.g. (m/s²)^{beta:g}); "
        "relative, as every pseudo-damage.",
    )
    ratios = Table(
        "ratios",
        "Achieved / target pseudo-damage per criterion and slope",
        ("criterion", "β", "from", "target", "achieved", "ratio"),
        tuple(
            (
                c,
                b,
                str(block.get("from", "")),
                float(block["target"][c]),
                float(block["achieved"][c]),
                float(block["ratio"][c]),
            )
            for c in criteria
            for b, block in _slope_blocks(doc)
        ),
        SCHEDULE_RATIO,
    )
    target_items: list[Table] = []
    customer = doc.get("target_customer")
    if customer:
        usage = customer.get("usage_percent", {})
        speeds = customer.get("speed_kmh", {})
        target_items.append(
            Table(
                "target_customer",
                f"Target customer {customer['index']}: usage and speed per life situation",
                ("road type", "payload", "usage (% of the mileage)", "speed (km/h)"),
                tuple(
                    (s.road_type, s.payload, _value(usage.get(s.key)), _value(speeds.get(s.key)))
                    for s in SITUATIONS
                    if s.key in usage or s.key in speeds
                ),
                f"Assignment (the customer's position in the population): "
                f"{float(customer['assignment']):g}.",
            )
        )
    figures = []
    for criterion in criteria:
        # One criterion at a time: one log-log panel per figure, each kept whole on a page.
        single = {**doc, "criteria": [criterion], "spectra": {criterion: doc["spectra"][criterion]}}
        figures.append(
            _figure(
                f"spectra_{criterion}",
                f"Load spectrum of {criterion}: target and schedule",
                schedule_plots.spectra_figure(single),
                "cumulative cycles at or above each range level (log-log, steps); levels "
                "without a cycle are left out",
            )
        )
    kept = {"settings", "vehicle", "region", "seed"}
    provenance = _provenance(
        [
            ("created", _when(schedule.created_at)),
            ("started", _when(described["started_at"])),
            ("finished", _when(described["finished_at"])),
            ("schedule kind", doc.get("kind")),
            ("schedule schema version", doc.get("schema_version")),
        ],
        {k: v for k, v in source.items() if k not in kept},
        "provenance",
    )
    return Report(
        title=f"Schedule {name}: proving-ground schedule",
        subtitle=f"campaign {campaign_label}, region {region}, seed {source['seed']}",
        filename_stem=f"schedule{schedule.id}_report",
        generated=_now(),
        sections=(
            Section(
                "Summary",
                (Text(PSEUDO_DAMAGE), _kv("summary", "Schedule", summary), totals, events),
            ),
            Section("Damage match", (ratios, damage, Text(f"Solver: {doc['method']}."))),
            Section("Figures", tuple(figures)),
            Section("Target", (*target_items,) or (Text(_target_customer(doc)),)),
            Section(
                "Settings",
                (settings_table([(f"campaign {campaign_id}", source["settings"])], "settings"),),
            ),
            Section("Vehicle", (vehicle_table(source["vehicle"], {}, "vehicle"),)),
            Section("Provenance", (provenance,)),
        ),
    )
