"""Comparisons of campaigns against a reference: life tables (METHOD.md §8), stored once.

The numbers come from `roadload.compare`, which refuses populations of different mileage, β
or criteria; its document is stored in the ``comparisons`` table, so a comparison stays
readable exactly as computed. The plots re-read the campaigns' results for the curves.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from roadload import CampaignResult, ComparisonError, compare
from roadload_service.campaigns.models import Campaign
from roadload_service.campaigns.models import Comparison as ComparisonRow
from roadload_service.campaigns.result_files import campaign_result, result_document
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
    row = ComparisonRow(
        owner_id=owner_id,
        reference_campaign_id=reference_campaign_id,
        design_quantile=design_quantile,
        criterion=criterion,
        campaign_ids=ids,
        result=doc,
    )
    session.add(row)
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
