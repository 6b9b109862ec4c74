"""Campaign admission: the size rules of a submission and comparisons counted as jobs.

Sizes (road samples, profile length, bootstrap draws) are checked before a submission takes a
token of the user's bucket; then the rate (`roadload_service.api.limits.check_submit_rate`)
and the active jobs (`roadload_service.jobs.limits.check_active_jobs`).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Any

from fastapi import Request
from sqlalchemy.orm import Session

from roadload import N_SITUATIONS, CampaignSettings, bootstrap_work
from roadload_service.api.errors import ProblemError
from roadload_service.api.limits import check_submit_rate, limiters
from roadload_service.datasets.models import DatasetVersion, Region
from roadload_service.datasets.service import NotFoundError, get_version
from roadload_service.jobs.limits import active_jobs, check_active_jobs, too_many_active
from roadload_service.settings import Settings


@contextmanager
def comparison_slot(
    request: Request, session: Session, settings: Settings, user_id: int
) -> Iterator[None]:
    """Admit a comparison, computed in the request, as a job: rate, then active jobs.

    It takes a token of the user's submission bucket (`check_submit_rate`) and counts as one
    of their active jobs while the block runs: with ``max_active_jobs_per_user`` queued or
    running already (comparisons computing in this process included) it is refused.

    Raises
    ------
    ProblemError
        429 with ``Retry-After``, before the block runs.
    """
    # The view's reads (authentication) are over; the take is a write transaction of its own.
    session.commit()
    check_submit_rate(request, user_id, session)
    try:
        others = active_jobs(session, user_id)
    finally:
        session.commit()
    computing = limiters(request).comparisons
    refused_at = computing.try_add(user_id, others, settings.max_active_jobs_per_user)
    if refused_at is not None:
        raise too_many_active(refused_at, settings.max_active_jobs_per_user)
    try:
        yield
    finally:
        computing.remove(user_id)


def campaign_samples(settings_overrides: Mapping[str, Any]) -> int | None:
    """Return the road samples a campaign simulates: N × situations × L / Δx.

    Parameters
    ----------
    settings_overrides : mapping
        Campaign settings by canonical name, as submitted; the others take their defaults.

    Returns
    -------
    int or None
        None when the settings are invalid: the campaign service reports those with the
        library's own message.

    Notes
    -----
    Each of the N simulated customers drives all situations on a profile of length L sampled
    every Δx, and the quarter car and the rainflow count visit every sample, so the workers'
    time is proportional to this figure. The population's size M adds a cost proportional to
    M × situations only (and is capped on its own by ``max_virtual_customers``).
    """
    try:
        resolved = CampaignSettings.from_dict(dict(settings_overrides))
    except (ValueError, TypeError):
        return None
    n = resolved.simulations_per_situation
    length_m = resolved.profile_length_km * 1000.0
    step_m = resolved.spatial_step_m
    if not (step_m > 0 and math.isfinite(length_m) and length_m > 0):
        return None
    return math.ceil(n * N_SITUATIONS * (length_m / step_m))


def check_campaign_size(settings: Settings, settings_overrides: Mapping[str, Any]) -> None:
    """Refuse a campaign whose `campaign_samples` exceed ``max_campaign_samples``.

    Raises
    ------
    ProblemError
        422 whose detail gives the computed size, how it was computed and the limit.
    """
    samples = campaign_samples(settings_overrides)
    limit = settings.max_campaign_samples
    if samples is None or samples <= limit:
        return
    resolved = CampaignSettings.from_dict(dict(settings_overrides))
    raise ProblemError(
        422,
        f"campaign too large: {resolved.simulations_per_situation} simulated customers × "
        f"{N_SITUATIONS} situations × {resolved.profile_length_km:g} km / "
        f"{resolved.spatial_step_m:g} m = {samples:.3g} road samples, above the limit of "
        f"{limit:.3g} on this service",
        title="Campaign too large",
        samples=samples,
        limit=limit,
        setting="ROADLOAD_MAX_CAMPAIGN_SAMPLES",
    )


def _resolved_or_none(settings_overrides: Mapping[str, Any]) -> CampaignSettings | None:
    try:
        return CampaignSettings.from_dict(dict(settings_overrides))
    except (ValueError, TypeError):
        return None  # the campaign service reports it with the library's own message


def profile_samples(settings_overrides: Mapping[str, Any]) -> int | None:
    """Return the samples of one simulated road, L / (k · Δx) (None: invalid settings).

    With ``roads_per_situation`` k > 1 a situation's L km are k roads of L / k each, generated
    one at a time, so one road is what bounds the memory.
    """
    resolved = _resolved_or_none(settings_overrides)
    if resolved is None:
        return None
    length_m = resolved.profile_length_km * 1000.0 / resolved.roads_per_situation
    step_m = resolved.spatial_step_m
    if not (step_m > 0 and math.isfinite(length_m) and length_m > 0):
        return None
    return math.ceil(length_m / step_m)


def check_profile_size(settings: Settings, settings_overrides: Mapping[str, Any]) -> None:
    """Refuse a campaign whose profiles have more than ``max_profile_samples`` samples.

    A profile is generated whole (in a worker, and again in the API for a road download),
    so its length bounds their memory however few customers drive it; the campaign-size
    rule (N × 15 × L / Δx) lets one customer drive a profile of any length.

    Raises
    ------
    ProblemError
        422 naming the figure, the limit and its setting.
    """
    samples = profile_samples(settings_overrides)
    limit = settings.max_profile_samples
    if samples is None or samples <= limit:
        return
    resolved = CampaignSettings.from_dict(dict(settings_overrides))
    k = resolved.roads_per_situation
    length = f"{resolved.profile_length_km:g} km" + (f" / {k} roads" if k > 1 else "")
    raise ProblemError(
        422,
        f"road profile too long: {length} / "
        f"{resolved.spatial_step_m:g} m = {samples:.3g} samples per profile, above the limit of "
        f"{limit:.3g} on this service (ROADLOAD_MAX_PROFILE_SAMPLES)",
        title="Road profile too long",
        samples=samples,
        limit=limit,
        setting="ROADLOAD_MAX_PROFILE_SAMPLES",
    )


def surveyed_customers(
    session: Session,
    region: str | None = None,
    region_id: int | None = None,
    dataset_version_id: int | None = None,
) -> int | None:
    """Return the population size a campaign of this region or version defaults to.

    A campaign that names no ``virtual_customers`` simulates the dataset version's surveyed
    customers (`roadload.CampaignSettings.resolved`). None when the reference is missing or
    ambiguous: the campaign service reports that.
    """
    if dataset_version_id is not None:
        version = session.get(DatasetVersion, dataset_version_id)
        return int(version.surveyed_customers) if version is not None else None
    if region is None and region_id is not None:
        row = session.get(Region, region_id)
        region = row.name if row is not None else None
    if region is None:
        return None
    try:
        return int(get_version(session, region).surveyed_customers)
    except NotFoundError:
        return None


def check_bootstrap_size(
    settings: Settings, settings_overrides: Mapping[str, Any], default_customers: int | None
) -> None:
    """Refuse a bootstrap of more than ``max_bootstrap_draws`` replicates × customers.

    Parameters
    ----------
    settings : Settings
        The limit.
    settings_overrides : mapping
        The campaign's settings as submitted (or a parent's, resolved).
    default_customers : int or None
        The population size when the settings name none (`surveyed_customers`); None: not
        known here, nothing is checked.

    Raises
    ------
    ProblemError
        422 naming the figure, the limit and its setting.

    Notes
    -----
    The bootstrap runs in the worker and again in the API for every comparison of the
    campaign (answered synchronously). Small populations resample the M customers one by one
    in each of B replicates (METHOD.md §7): B × M evaluations. Large ones draw the customers'
    stage as order-statistic ranks: one pass counting every customer's damage on every
    simulated customer's roads, plus B sums of N histograms (`roadload.bootstrap_work`).
    """
    resolved = _resolved_or_none(settings_overrides)
    if resolved is None:
        return
    customers = resolved.virtual_customers
    customers = customers if customers is not None else default_customers
    if customers is None:
        return
    work = bootstrap_work(
        resolved.simulations_per_situation, customers, resolved.bootstrap_replicates
    )
    draws = work.evaluations
    limit = settings.max_bootstrap_draws
    if draws <= limit:
        return
    raise ProblemError(
        422,
        f"bootstrap too large: {work.description} = {draws:.3g} customer evaluations, above "
        f"the limit of {limit:.3g} on this service (ROADLOAD_MAX_BOOTSTRAP_DRAWS); use fewer "
        "replicates, customers or simulated customers",
        title="Bootstrap too large",
        draws=draws,
        limit=limit,
        setting="ROADLOAD_MAX_BOOTSTRAP_DRAWS",
    )


def check_submission(
    request: Request,
    session: Session,
    settings: Settings,
    user_id: int,
    settings_overrides: Mapping[str, Any],
    default_customers: int | None = None,
) -> None:
    """Run the checks of a job submission: sizes, rate, then active jobs.

    An invalid request is refused before it takes a token from the user's bucket.
    ``default_customers`` is the population size when the settings name none
    (`surveyed_customers`).

    The read transaction of the count is ended before returning, so the service's writes
    start a transaction of their own (a read snapshot held into a write is what SQLite refuses
    when a worker committed in between).

    Raises
    ------
    ProblemError
        429 (rate, active jobs) or 422 (size).
    """
    check_campaign_size(settings, settings_overrides)
    check_profile_size(settings, settings_overrides)
    check_bootstrap_size(settings, settings_overrides, default_customers)
    # End any read of the view's (e.g. the parent campaign of a variant; nothing is pending):
    # the bucket's take is a write transaction of its own.
    session.commit()
    check_submit_rate(request, user_id, session)
    computing = limiters(request).comparisons.count(user_id)
    try:
        check_active_jobs(session, settings, user_id, computing)
    finally:
        session.commit()
