"""Comparisons of campaigns against a reference: life tables (METHOD.md §8), stored once.

The numbers come from `roadload.compare`, which refuses populations of different mileage, β
or criteria; its document is stored in the ``comparisons`` table, so a comparison stays
readable exactly as computed. The plots re-read the campaigns' results for the curves.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from roadload import (
    TABLE_QUANTILES,
    CampaignResult,
    ComparisonError,
    compare,
    mean_fatigue_life,
    quantile_key,
)
from roadload_service.audit.service import record
from roadload_service.campaigns.models import Campaign
from roadload_service.campaigns.models import Comparison as ComparisonRow
from roadload_service.campaigns.plots import campaign_color, damage_unit
from roadload_service.campaigns.result_files import (
    campaign_result,
    check_criterion,
    result_document,
)
from roadload_service.campaigns.results import get_campaign
from roadload_service.campaigns.service import (
    CampaignInputError,
    CampaignNotFoundError,
    CampaignStateError,
)
from roadload_service.jobs.models import Job, JobStatus
from roadload_service.settings import Settings


def label(campaign: Campaign, region: str) -> str:
    """Return how a campaign is named in tables and legends, e.g. ``"#12 A kt×1.25"``."""
    return f"#{campaign.id} {campaign.name or region}"


def _succeeded(session: Session, campaign_id: int) -> Campaign:
    try:
        campaign = get_campaign(session, campaign_id)
    except CampaignNotFoundError as exc:
        # The id came in the request body: the URL is fine, the reference in it is not.
        raise CampaignInputError(str(exc)) from None
    job = session.get(Job, campaign.job_id) if campaign.job_id is not None else None
    if job is None or job.status != JobStatus.SUCCEEDED.value or campaign.result_path is None:
        status = job.status if job is not None else "unknown"
        raise CampaignStateError(
            f"campaign {campaign_id} is {status}; only succeeded campaigns can be compared"
        )
    return campaign


def create_comparison(
    session: Session,
    settings: Settings,
    *,
    owner_id: int,
    campaign_ids: list[int],
    reference_campaign_id: int,
    design_quantile: float,
    criterion: str,
) -> ComparisonRow:
    """Compare succeeded campaigns against a reference one and store the life tables.

    Parameters
    ----------
    session : sqlalchemy.orm.Session
        Committed by this call.
    settings : Settings
        Data directory of the results.
    owner_id : int
        Who asked.
    campaign_ids : list of int
        The campaigns compared; the reference is added first when missing, repeats dropped.
    reference_campaign_id : int
        The population whose design quantile sets the target R_t.
    design_quantile : float
        q*, in (0, 1).
    criterion : str
        The pseudo-damage criterion.

    Returns
    -------
    Comparison row
        Its ``result`` is `roadload.Comparison.to_dict` with, per table, ``campaign_id`` and
        ``label``; table ``name`` is the campaign id as text.

    Raises
    ------
    CampaignInputError
        A campaign does not exist, or the populations cannot be compared (mileage, β,
        criteria), or a bad quantile.
    CampaignStateError
        A campaign has not succeeded.
    """
    # The caller's order is kept (it is the tables' and legends' order); a reference left out
    # of the list leads it.
    given = list(dict.fromkeys(campaign_ids))
    ids = given if reference_campaign_id in given else [reference_campaign_id, *given]
    campaigns = {i: _succeeded(session, i) for i in ids}
    # End the transaction before the bootstrap, which may take seconds: on SQLite it holds the
    # write lock, which the workers need meanwhile. The rows stay loaded (expire_on_commit off).
    session.commit()
    results: dict[str, CampaignResult] = {
        str(i): campaign_result(settings, c) for i, c in campaigns.items()
    }
    try:
        comparison = compare(
            results,
            str(reference_campaign_id),
            criterion=criterion,
            design_quantile=design_quantile,
        )
    except (ComparisonError, ValueError) as exc:
        raise CampaignInputError(str(exc)) from None
    doc = comparison.to_dict()
    for table in doc["tables"]:
        campaign = campaigns[int(table["name"])]
        table["campaign_id"] = campaign.id
        table["label"] = label(campaign, str(table["region"]))
        table["color"] = campaign_color(campaign.id)
        table["life_ratio"] = life_ratio(table["design_ratio"])
    row = ComparisonRow(
        owner_id=owner_id,
        reference_campaign_id=reference_campaign_id,
        design_quantile=design_quantile,
        criterion=criterion,
        campaign_ids=ids,
        result=doc,
    )
    session.add(row)
    session.flush()  # its id, for the audit entry
    record(
        session,
        owner_id,
        "comparison.create",
        row.id,
        campaign_ids=ids,
        reference_campaign_id=reference_campaign_id,
        criterion=criterion,
    )
    session.commit()
    return row


def get_comparison(session: Session, comparison_id: int) -> ComparisonRow:
    """Return comparison ``comparison_id``.

    Raises
    ------
    CampaignNotFoundError
        No such comparison.
    """
    row = session.get(ComparisonRow, comparison_id)
    if row is None:
        raise CampaignNotFoundError(f"no comparison {comparison_id}")
    return row


def delete_comparison(session: Session, comparison_id: int) -> None:
    """Delete comparison ``comparison_id`` (its campaigns stay).

    Raises
    ------
    CampaignNotFoundError
        No such comparison.
    """
    session.delete(get_comparison(session, comparison_id))
    session.commit()


def list_comparisons(
    session: Session, *, limit: int, offset: int, owner_id: int | None = None
) -> tuple[list[ComparisonRow], int]:
    """Return a page of comparisons, newest first, and the total count."""
    query = select(ComparisonRow)
    if owner_id is not None:
        query = query.where(ComparisonRow.owner_id == owner_id)
    total = int(session.scalar(select(func.count()).select_from(query.subquery())) or 0)
    rows = session.scalars(
        query.order_by(ComparisonRow.created_at.desc(), ComparisonRow.id.desc())
        .limit(limit)
        .offset(offset)
    )
    return list(rows), total


def comparison_curves(
    session: Session, settings: Settings, row: ComparisonRow
) -> list[tuple[str, dict[str, Any]]]:
    """Return (label, result document) of every compared campaign, in the tables' order.

    Raises
    ------
    CampaignStateError
        A compared campaign (or its result) has been deleted since: its curve cannot be drawn.
    """
    if row.result is None:
        raise CampaignStateError(f"comparison {row.id} has no result")
    curves = []
    for table in row.result["tables"]:
        campaign_id = int(table["campaign_id"])
        campaign = session.get(Campaign, campaign_id)
        if campaign is None or campaign.result_path is None:
            raise CampaignStateError(
                f"campaign {campaign_id} of comparison {row.id} has been deleted; its curve "
                "cannot be drawn (the life tables remain)"
            )
        curves.append((str(table["label"]), result_document(settings, campaign)))
    return curves


def life_ratio(design_ratio: dict[str, Any]) -> dict[str, Any]:
    """Return the design customer's life relative to the reference's, with its interval.

    Parameters
    ----------
    design_ratio : dict
        ``D(q*) / R_t`` as `roadload.LifeTable.to_dict` stores it: ``estimate``, ``low``,
        ``high`` (bootstrap, paired when the campaigns share seed and sizes) and
        ``confidence_level``.

    Returns
    -------
    dict
        ``M_fl(q*) / mileage = R_t / D(q*)``, dimensionless (0.01: a hundredth of the
        reference's life), as ``estimate``, ``low``, ``high`` and ``confidence_level``. The
        life is the reciprocal of the damage ratio, so the damage interval's high end gives
        the life's low end: a monotone map keeps a percentile interval's coverage.
    """
    return {
        "estimate": 1.0 / float(design_ratio["estimate"]),
        "low": 1.0 / float(design_ratio["high"]),
        "high": 1.0 / float(design_ratio["low"]),
        "confidence_level": float(design_ratio["confidence_level"]),
    }


def _life_part(damages: Any, target: float, mileage_km: float, q: float) -> dict[str, Any]:
    d_q = float(np.quantile(np.asarray(damages, dtype=np.float64), q))
    return {
        "target_damage": target,
        "life_km": mean_fatigue_life(damages, target, mileage_km),
        "design_life_km": target / d_q * mileage_km,
    }


def life_table(
    session: Session,
    settings: Settings,
    campaign_id: int,
    *,
    reference_campaign_id: int | None = None,
    criterion: str | None = None,
    design_quantile: float | None = None,
) -> dict[str, Any]:
    """Return a campaign's mean fatigue life per quantile against its own and a reference target.

    Parameters
    ----------
    session : sqlalchemy.orm.Session
        Read only.
    settings : Settings
        Data directory of the results.
    campaign_id : int
        The campaign (must have succeeded).
    reference_campaign_id : int, optional
        The campaign whose D(q*) is the second target; default: the campaign itself.
    criterion : str, optional
        Default: the campaign's first criterion.
    design_quantile : float, optional
        q*, in (0, 1); default: the campaign's setting.

    Returns
    -------
    dict
        ``criterion``, ``design_quantile``, ``mileage_km``, ``basquin_beta``, ``damage_unit``,
        ``quantiles`` (keys), ``damage`` (D(q) by key, in ``damage_unit``), ``own`` and
        ``reference``, each with ``target_damage`` (its D(q*)), ``life_km`` (M_fl(q) = R_t /
        D(q) · mileage, km, by key) and ``design_life_km`` (M_fl(q*)); ``reference`` also has
        ``campaign_id``, ``label`` and ``color``, ``life_ratio`` is M_fl(q*) against the
        reference over the mileage. No bootstrap: the interval of the ratio is a comparison's
        (`create_comparison`), which stores it.

    Raises
    ------
    CampaignNotFoundError
        No campaign ``campaign_id``.
    CampaignInputError
        No such reference, a criterion either lacks, a quantile outside (0, 1), or a reference
        of another mileage or β (their lives are not on one scale).
    CampaignStateError
        The campaign or the reference has not succeeded.
    """
    campaign = get_campaign(session, campaign_id)
    doc = result_document(settings, campaign)
    name = check_criterion(doc, criterion)
    q = float(doc["settings"]["design_quantile"] if design_quantile is None else design_quantile)
    if not 0.0 < q < 1.0:
        raise CampaignInputError(f"design quantile must be strictly between 0 and 1, got {q}")
    if reference_campaign_id is None or reference_campaign_id == campaign_id:
        ref, ref_doc = campaign, doc
    else:
        ref = _succeeded(session, reference_campaign_id)
        ref_doc = result_document(settings, ref)
        if name not in ref_doc["settings"]["criteria"]:
            raise CampaignInputError(f"the reference campaign {ref.id} has no criterion {name!r}")
        for setting in ("mileage_km", "basquin_beta"):
            mine, theirs = doc["settings"][setting], ref_doc["settings"][setting]
            if mine != theirs:
                raise CampaignInputError(
                    f"cannot compare with campaign {ref.id}: {setting} differs ({theirs} vs {mine})"
                )
    mileage = float(doc["settings"]["mileage_km"])
    beta = float(doc["settings"]["basquin_beta"])
    damages = doc["customers"][name]
    own_target = float(np.quantile(np.asarray(damages, dtype=np.float64), q))
    ref_target = float(np.quantile(np.asarray(ref_doc["customers"][name], dtype=np.float64), q))
    reference = _life_part(damages, ref_target, mileage, q)
    keys = [quantile_key(x) for x in TABLE_QUANTILES]
    return {
        "campaign_id": campaign.id,
        "criterion": name,
        "design_quantile": q,
        "mileage_km": mileage,
        "basquin_beta": beta,
        "damage_unit": damage_unit(name, beta),
        "quantiles": keys,
        "damage": {
            k: float(v)
            for k, v in zip(
                keys,
                np.quantile(np.asarray(damages, dtype=np.float64), TABLE_QUANTILES),
                strict=True,
            )
        },
        "own": _life_part(damages, own_target, mileage, q),
        "reference": {
            "campaign_id": ref.id,
            "label": label(ref, str(ref_doc["region"])),
            "color": campaign_color(ref.id),
            **reference,
        },
        "life_ratio": reference["design_life_km"] / mileage,
    }
