"""Which comparisons use a campaign: what deleting it would take from other users.

A comparison names its campaigns in ``campaign_ids`` (a JSON list, the reference included) and
its reference in ``reference_campaign_id`` (``ON DELETE CASCADE``). Deleting a campaign used
by another user's comparison would silently delete that comparison (as its reference) or leave
it unable to draw its curves; so `delete_campaign` refuses it with a 409 naming them. The
owner's own comparisons go (reference) or stay with their life tables, as before: deleting is
their own choice.
"""

from __future__ import annotations

from datetime import timedelta

from sqlalchemy import or_, select
from sqlalchemy.orm import Session

from roadload_service.campaigns.models import Campaign, Comparison

CLOCK_MARGIN = timedelta(hours=1)


def comparisons_using(session: Session, campaign: Campaign) -> list[Comparison]:
    """Return the comparisons whose campaigns (or reference) include ``campaign``, by id.

    Only comparisons created since the campaign (it had to succeed first) can name it, which
    bounds the scan, with an hour's margin for the clocks of several API hosts; the JSON list
    is filtered here, the same on SQLite and PostgreSQL.
    """
    since = campaign.created_at - CLOCK_MARGIN
    rows = session.scalars(
        select(Comparison)
        .where(
            or_(
                Comparison.reference_campaign_id == campaign.id,
                Comparison.created_at >= since,
            )
        )
        .order_by(Comparison.id)
    )
    return [
        row
        for row in rows
        if row.reference_campaign_id == campaign.id
        or campaign.id in (int(i) for i in (row.campaign_ids or []))
    ]


def others_comparisons(session: Session, campaign: Campaign) -> list[Comparison]:
    """Return the comparisons using ``campaign`` that belong to someone other than its owner."""
    return [c for c in comparisons_using(session, campaign) if c.owner_id != campaign.owner_id]


def deletion_refusal(session: Session, campaign: Campaign) -> str | None:
    """Return why ``campaign`` cannot be deleted (other users' comparisons use it), or None."""
    blocking = others_comparisons(session, campaign)
    if not blocking:
        return None
    names = ", ".join(f"{c.id} (user {c.owner_id})" for c in blocking)
    which = "comparison" if len(blocking) == 1 else "comparisons"
    return (
        f"campaign {campaign.id} is used by another user's {which} {names}; deleting it would "
        f"delete or break {'it' if len(blocking) == 1 else 'them'}: ask the owner (or an admin) "
        "to delete the comparison first"
    )
