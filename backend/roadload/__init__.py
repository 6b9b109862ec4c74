"""roadload: stochastic simulation of road-induced fatigue loads across a customer population.

The numerical core of roadload, as a pure library (numpy, scipy, numba): road model and its
identification, quarter car, rainflow pseudo-damage, speed and usage models, simulated campaigns,
virtual-customer populations and fatigue life. It imports nothing from the web, database, queue or
plotting layers.

Road model
    `iso8608_psd`, `iso8608_class`, `generate_profile`, `RoadProfile`, `envelope_response`
Identification
    `welch_psd`, `fit_s0`, `estimate_theta`, `identify_profile`, `iri`
Vehicle
    `QuarterCar`, `Vehicle`, `DEFAULT_VEHICLE`, `discretize`, `simulate`, `simulate_discrete`
Damage
    `pseudo_damage`, `rainflow_cycles`, `rainflow_matrix`, `turning_points`, `RainflowCounter`,
    `simulate_damage` (fused, with `RangeBins` / `RangeSpectrum` range spectra), `OUTPUT_UNITS`,
    `customer_range_mean` (`RangeMeanMatrix`: one customer's range × mean matrix, rebuilt)
Spectral cross-check
    `response_psd`, `spectral_moments`, `SpectralMoments`, `dirlik_damage`,
    `tovo_benasciutti_damage`, `gamma_modulation_factor`, `expected_profile_damage`
Campaign and population
    `CampaignSettings` (`declared_settings`, `SettingInfo`), `RegionDataset`, `reference_region`,
    `run_campaign`, `simulate_customers`, `build_result`, `CampaignResult`, `compare`
Studies
    `run_study`, `plan_study`, `parse_factor`, `factor_from_dict`, `preset_factors`, `PRESETS`,
    `variant_result`, `study_document`, `Factor`, `Variant`, `StudyPlan`, `Study`, `StudyError`
Proving-ground schedules
    `plan_schedule`, `ScheduleResult`, `parse_event`, `EventSpec`, `EventRoad`, `event_road`,
    `lap_damage`, `event_lap`, `EventLap`, `ScheduleError`, `EventError`
Result files
    `SCHEMA_VERSION`, `READABLE_SCHEMA_VERSIONS`, `RANDOM_STREAMS`, `INLINE_CUSTOMERS_MAX`,
    `CustomerArrays`, `sidecar_name`, `encode_document`; spectra: `spectra_sidecar_name`,
    `SPECTRA_SIDECAR_SUFFIX`, `SPECTRUM_QUANTITIES`, `spectra_damage`
Profile files
    `write_profile_csv`, `read_profile_csv`, `write_opencrg`, `read_opencrg`
Workers and plots
    `limit_math_threads`, `warm_up_kernels`, `ISO_CLASS_BOUNDS`, `ISO_CLASS_GEOMETRIC_MEAN`
"""

from roadload._campaign import (
    CampaignCancelled,
    SimulationBlock,
    TruncationError,
    customer_generator,
    customer_speeds,
    effective_vehicle,
    limit_math_threads,
    regenerate_road,
    run_simulations,
    simulate_customers,
    split_indices,
    warm_up_kernels,
)
from roadload._datasets import (
    DatasetError,
    RegionDataset,
    RoadTypeStats,
    reference_document,
    reference_region,
    reference_region_names,
)
from roadload._fused import (
    DEFAULT_RANGE_SPANS,
    RangeBins,
    RangeSpectrum,
    default_range_bins,
    simulate_damage,
)
from roadload._identification import (
    ProfileStatistics,
    S0Fit,
    ThetaEstimate,
    estimate_theta,
    fit_s0,
    identify_profile,
    welch_psd,
)
from roadload._iri import IriResult, iri
from roadload._life import (
    Comparison,
    ComparisonError,
    LifeTable,
    check_comparable,
    compare,
    mean_fatigue_life,
)
from roadload._population import (
    EXACT_BOOTSTRAP_DRAWS,
    TABLE_QUANTILES,
    BootstrapPlan,
    BootstrapWork,
    Interval,
    OrderStatisticPlan,
    PopulationDraws,
    StreamedBootstrapPlan,
    bootstrap_plan,
    bootstrap_quantile,
    bootstrap_work,
    campaign_bootstrap_plan,
    customer_damage,
    draw_population,
    quantile_key,
    quantile_table,
    streamed_bootstrap_plan,
)
from roadload._profile_io import (
    iter_opencrg,
    iter_profile_csv,
    read_opencrg,
    read_profile_csv,
    write_opencrg,
    write_profile_csv,
)
from roadload._quarter_car import (
    ALL_OUTPUTS,
    DEFAULT_VEHICLE,
    FORCE_OUTPUTS,
    OUTPUT_UNITS,
    OUTPUTS,
    DiscreteModel,
    QuarterCar,
    Vehicle,
    discretize,
    simulate,
    simulate_discrete,
)
from roadload._rainflow import (
    Cycles,
    RainflowCounter,
    pseudo_damage,
    rainflow_cycles,
    rainflow_matrix,
    turning_points,
)
from roadload._range_mean import (
    MATRIX_MEAN_BINS,
    MATRIX_RANGE_PER_DECADE,
    RangeMeanMatrix,
    customer_range_mean,
    matrix_range_edges,
)
from roadload._result import (
    INLINE_CUSTOMERS_MAX,
    RANDOM_STREAMS,
    READABLE_SCHEMA_VERSIONS,
    SCHEMA_VERSION,
    SIDECAR_SUFFIX,
    SPECTRA_SIDECAR_SUFFIX,
    SPECTRUM_QUANTITIES,
    CampaignResult,
    CustomerArrays,
    ResultError,
    build_result,
    encode_document,
    run_campaign,
    sidecar_name,
    spectra_damage,
    spectra_sidecar_name,
)
from roadload._road import (
    ISO_CLASS_BOUNDS,
    ISO_CLASS_GEOMETRIC_MEAN,
    RoadProfile,
    envelope_response,
    generate_profile,
    iso8608_class,
    iso8608_psd,
)
from roadload._schedule import (
    DEFAULT_SLOPES,
    SCHEDULE_KIND,
    SCHEDULE_METHOD,
    SCHEDULE_SCHEMA_VERSION,
    EventLap,
    ScheduleResult,
    event_lap,
    plan_schedule,
    slope_key,
)
from roadload._schedule_events import (
    EventError,
    EventRoad,
    EventSpec,
    event_road,
    lap_damage,
    parse_event,
)
from roadload._schedule_solver import ScheduleError
from roadload._settings import (
    SETTING_INFO_KEY,
    VEHICLE_FACTORS,
    CampaignSettings,
    DeclaredSetting,
    SettingInfo,
    SettingsError,
    declared_settings,
)
from roadload._situations import (
    CRITERIA,
    DEFAULT_CRITERIA,
    N_SITUATIONS,
    PAYLOADS,
    ROAD_TYPES,
    SITUATIONS,
    Situation,
)
from roadload._spectral import (
    SPECTRAL_METHODS,
    SpectralMoments,
    dirlik_damage,
    expected_profile_damage,
    gamma_modulation_factor,
    response_psd,
    spectral_moments,
    tovo_benasciutti_damage,
)
from roadload._speed import SpeedModelError, draw_speeds
from roadload._study import (
    POPULATION_SETTINGS,
    PRESETS,
    Factor,
    Study,
    StudyError,
    StudyPlan,
    Variant,
    factor_from_dict,
    parse_factor,
    plan_study,
    preset_factors,
    run_study,
    study_document,
    variant_result,
)
from roadload._usage import draw_usage
from roadload._version import __version__

__all__ = [
    "CRITERIA",
    "DEFAULT_CRITERIA",
    "DEFAULT_VEHICLE",
    "EXACT_BOOTSTRAP_DRAWS",
    "N_SITUATIONS",
    "OUTPUTS",
    "PAYLOADS",
    "ROAD_TYPES",
    "SCHEMA_VERSION",
    "SETTING_INFO_KEY",
    "SITUATIONS",
    "TABLE_QUANTILES",
    "BootstrapPlan",
    "BootstrapWork",
    "CampaignCancelled",
    "CampaignResult",
    "CampaignSettings",
    "Comparison",
    "ComparisonError",
    "Cycles",
    "DatasetError",
    "DeclaredSetting",
    "DiscreteModel",
    "Interval",
    "IriResult",
    "LifeTable",
    "OrderStatisticPlan",
    "PopulationDraws",
    "ProfileStatistics",
    "QuarterCar",
    "RainflowCounter",
    "RegionDataset",
    "ResultError",
    "RoadProfile",
    "RoadTypeStats",
    "S0Fit",
    "SettingInfo",
    "SettingsError",
    "SimulationBlock",
    "Situation",
    "SpeedModelError",
    "StreamedBootstrapPlan",
    "ThetaEstimate",
    "TruncationError",
    "Vehicle",
    "__version__",
    "bootstrap_plan",
    "bootstrap_quantile",
    "bootstrap_work",
    "build_result",
    "campaign_bootstrap_plan",
    "check_comparable",
    "compare",
    "customer_damage",
    "customer_generator",
    "customer_speeds",
    "declared_settings",
    "discretize",
    "draw_population",
    "draw_speeds",
    "draw_usage",
    "effective_vehicle",
    "envelope_response",
    "estimate_theta",
    "fit_s0",
    "generate_profile",
    "identify_profile",
    "iri",
    "iso8608_class",
    "iso8608_psd",
    "iter_opencrg",
    "iter_profile_csv",
    "mean_fatigue_life",
    "pseudo_damage",
    "quantile_key",
    "quantile_table",
    "rainflow_cycles",
    "rainflow_matrix",
    "read_opencrg",
    "read_profile_csv",
    "reference_document",
    "reference_region",
    "reference_region_names",
    "regenerate_road",
    "run_campaign",
    "run_simulations",
    "simulate",
    "simulate_customers",
    "simulate_discrete",
    "split_indices",
    "streamed_bootstrap_plan",
    "turning_points",
    "welch_psd",
    "write_opencrg",
    "write_profile_csv",
]

# Road estimation from measured responses (METHOD.md §10): readers, channel map, Kalman filter.
from roadload._calibration import CalibrationError, VehicleCalibration, calibrate_vehicle
from roadload._estimation import (
    DistanceMapping,
    RoadEstimate,
    SectionStatistics,
    estimate_road,
    time_to_distance,
)
from roadload._kalman import (
    KalmanTuning,
    ObservabilityError,
    RoadKalmanFilter,
    augmented_model,
    check_observability,
    kalman_filter_reference,
    steady_state,
)
from roadload._measurement import (
    Channel,
    ChannelMap,
    ChannelSpec,
    CsvDialect,
    Measurement,
    MeasurementError,
    guess_csv_dialect,
    propose_channel_map,
    read_measurement,
    to_si,
    unit_from_name,
)
from roadload._measurement_extent import MeasurementExtent, measurement_extent

# measurement intake guesses: dialect, units from names, a proposed channel map
__all__ += ["CsvDialect", "guess_csv_dialect", "propose_channel_map", "to_si", "unit_from_name"]

__all__ += ["MeasurementExtent", "measurement_extent"]
# result.json schema 2: readable versions, streams, the per-customer sidecar (README, result.json)
__all__ += [
    "INLINE_CUSTOMERS_MAX",
    "RANDOM_STREAMS",
    "READABLE_SCHEMA_VERSIONS",
    "SIDECAR_SUFFIX",
    "CustomerArrays",
    "encode_document",
    "sidecar_name",
]
__all__ += ["CalibrationError", "VehicleCalibration", "calibrate_vehicle"]
__all__ += [
    "Channel",
    "ChannelMap",
    "ChannelSpec",
    "DistanceMapping",
    "KalmanTuning",
    "Measurement",
    "MeasurementError",
    "ObservabilityError",
    "RoadEstimate",
    "RoadKalmanFilter",
    "SectionStatistics",
    "augmented_model",
    "check_observability",
    "estimate_road",
    "kalman_filter_reference",
    "read_measurement",
    "steady_state",
    "time_to_distance",
]

# Used by the service's plots and the worker's process hooks (public names only outside the core).
__all__ += ["ISO_CLASS_BOUNDS", "ISO_CLASS_GEOMETRIC_MEAN", "limit_math_threads", "warm_up_kernels"]
__all__ += [
    "POPULATION_SETTINGS",
    "PRESETS",
    "Factor",
    "Study",
    "StudyError",
    "StudyPlan",
    "Variant",
    "factor_from_dict",
    "parse_factor",
    "plan_study",
    "preset_factors",
    "run_study",
    "study_document",
    "variant_result",
]
__all__ += ["VEHICLE_FACTORS"]
# Spectral cross-check of the pseudo-damage (docs/spectral.md)
__all__ += [
    "SPECTRAL_METHODS",
    "SpectralMoments",
    "dirlik_damage",
    "expected_profile_damage",
    "gamma_modulation_factor",
    "response_psd",
    "spectral_moments",
    "tovo_benasciutti_damage",
]
__all__ += [
    "ALL_OUTPUTS",
    "DEFAULT_RANGE_SPANS",
    "FORCE_OUTPUTS",
    "OUTPUT_UNITS",
    "RangeBins",
    "RangeSpectrum",
    "default_range_bins",
    "simulate_damage",
]
# Proving-ground schedules (issue 14, docs/schedules.md)
__all__ += [
    "DEFAULT_SLOPES",
    "SCHEDULE_KIND",
    "SCHEDULE_METHOD",
    "SCHEDULE_SCHEMA_VERSION",
    "EventError",
    "EventLap",
    "EventRoad",
    "EventSpec",
    "ScheduleError",
    "ScheduleResult",
    "event_lap",
    "event_road",
    "lap_damage",
    "parse_event",
    "plan_schedule",
    "slope_key",
]
# Range spectra of every profile in a result (docs/spectra.md)
__all__ += [
    "SPECTRA_SIDECAR_SUFFIX",
    "SPECTRUM_QUANTITIES",
    "spectra_damage",
    "spectra_sidecar_name",
]
# Range × mean matrices of one customer, rebuilt on demand (docs/spectra.md)
__all__ += [
    "MATRIX_MEAN_BINS",
    "MATRIX_RANGE_PER_DECADE",
    "RangeMeanMatrix",
    "customer_range_mean",
    "matrix_range_edges",
]
