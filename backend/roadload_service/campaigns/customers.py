"""A campaign's virtual customers for the API: pages and the streamed CSV.

Both read straight from the per-customer arrays of `roadload_service.campaigns.result_files`
(memory-mapped or parsed once), never from JSON lists, so a million customers page and stream
in constant memory.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterator
from typing import Any

import numpy as np
import numpy.typing as npt

from roadload import (
    SITUATIONS,
)
from roadload_service.campaigns.models import Campaign
from roadload_service.campaigns.result_files import (
    RANKINGS,
    PopulationArrays,
    ResultDocument,
    check_criterion,
    document,
    file_key,
)
from roadload_service.campaigns.service import (
    CampaignInputError,
)
from roadload_service.settings import Settings

CSV_BLOCK_ROWS = 20_000
"""Rows of the customers CSV made at a time: about 1 MB of text, whatever M is."""

MAX_CUSTOMER_PAGE = 1000
"""Largest page of ``GET /campaigns/{id}/customers``."""

CUSTOMER_ORDERS = ("index", "severity")


def iter_customers_csv(doc: dict[str, Any]) -> Iterator[str]:
    """Yield the customers CSV a block of `CSV_BLOCK_ROWS` rows at a time.

    One row per virtual customer: index, simulated customer, damage per criterion (repr: the
    shortest text that reads back as the same float64). Only one block's text exists at once,
    so a million customers stream in constant memory.
    """
    criteria = list(doc["settings"]["criteria"])
    header = io.StringIO()
    csv.writer(header, lineterminator="\n").writerow(
        ["customer", "simulated_customer", *(f"damage_{c}" for c in criteria)]
    )
    yield header.getvalue()
    arrays = _doc_arrays(doc)
    columns = [arrays.damage[c] for c in criteria]
    for start in range(0, arrays.size, CSV_BLOCK_ROWS):
        stop = min(start + CSV_BLOCK_ROWS, arrays.size)
        rows = zip(
            range(start, stop),
            arrays.simulation[start:stop].tolist(),
            *(col[start:stop].tolist() for col in columns),
            strict=True,
        )
        # Python ints and floats from tolist(): repr is str for an int, shortest for a float.
        yield "".join(",".join(map(repr, row)) + "\n" for row in rows)


def customers_csv(doc: dict[str, Any]) -> str:
    """Return the whole customers CSV as text (small results; the API streams it instead)."""
    return "".join(iter_customers_csv(doc))


def _doc_arrays(doc: dict[str, Any]) -> PopulationArrays:
    """Return a document's per-customer arrays: a `ResultDocument`'s, or a plain dict's."""
    if isinstance(doc, ResultDocument):
        return doc.customer_arrays()
    criteria = list(doc["settings"]["criteria"])
    return PopulationArrays(
        damage={c: np.asarray(doc["customers"][c], dtype=np.float64) for c in criteria},
        simulation=np.asarray(doc["customer_simulation"], dtype=np.int64),
        assignment=np.asarray(doc["customer_assignment"]),
        usage_percent=np.asarray(doc["customer_usage_percent"], dtype=np.float64).reshape(
            -1, len(SITUATIONS)
        ),
    )


def customer_page(
    settings: Settings,
    campaign: Campaign,
    *,
    limit: int,
    offset: int,
    criterion: str | None = None,
    order: str = "index",
) -> dict[str, Any]:
    """Return a page of virtual customers, read straight from the per-customer arrays.

    Parameters
    ----------
    settings : Settings
        Data directory of the results.
    campaign : Campaign
        A succeeded campaign.
    limit : int
        Customers in the page, 1..`MAX_CUSTOMER_PAGE`.
    offset : int
        Customers skipped, ≥ 0 (past the end: an empty page).
    criterion : str or None
        The criterion that ranks the customers when ``order`` is "severity" (default: the
        result's first).
    order : {"index", "severity"}
        By customer index, or most damaging first (ties in index order).

    Returns
    -------
    dict
        ``criterion``, ``order``, ``total`` (M), ``limit``, ``offset`` and ``items``: per
        customer its index, simulated customer s_c, damage per criterion (at the target
        mileage) and usage percent per life situation (keys ``road_type:payload``).

    Raises
    ------
    CampaignInputError
        Unknown criterion or order, or a limit outside 1..`MAX_CUSTOMER_PAGE`.
    CampaignStateError
        The campaign has not succeeded, or its result is damaged.
    """
    if not 1 <= limit <= MAX_CUSTOMER_PAGE:
        raise CampaignInputError(f"limit must be within 1..{MAX_CUSTOMER_PAGE}")
    if offset < 0:
        raise CampaignInputError("offset must be at least 0")
    if order not in CUSTOMER_ORDERS:
        raise CampaignInputError(f"order must be one of {', '.join(CUSTOMER_ORDERS)}")
    path, key = file_key(settings, campaign)
    doc = document(path, key)
    name = check_criterion(doc, criterion)
    arrays = doc.customer_arrays()
    m = arrays.size
    if order == "severity":

        def rank() -> npt.NDArray[np.int64]:
            # Stable sort of the negated damage: ties keep index order, pages are reproducible.
            ranking = np.argsort(-np.asarray(arrays.damage[name]), kind="stable")
            return ranking.astype(np.int64, copy=False)

        index = RANKINGS.get((key, name), rank)[offset : offset + limit]
    else:
        index = np.arange(min(offset, m), min(offset + limit, m), dtype=np.int64)
    criteria = list(doc["settings"]["criteria"])
    damage = {c: arrays.damage[c][index].tolist() for c in criteria}
    usage = arrays.usage_percent[index].tolist()
    keys = [s.key for s in SITUATIONS]
    items = [
        {
            "customer": i,
            "simulated_customer": s,
            "damage": {c: damage[c][k] for c in criteria},
            "usage_percent": dict(zip(keys, usage[k], strict=True)),
        }
        for k, (i, s) in enumerate(
            zip(index.tolist(), arrays.simulation[index].tolist(), strict=True)
        )
    ]
    return {
        "criterion": name,
        "order": order,
        "total": m,
        "limit": limit,
        "offset": offset,
        "items": items,
    }
