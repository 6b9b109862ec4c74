"""What the service's queries share: a row by id or a not-found error, filters, pages.

Every list endpoint narrows a ``SELECT`` by the filters its caller gave (None: not given) and
reports how many rows match besides the page it returns; every read of one row by id raises
its domain's not-found error, naming the row, when there is none.
"""

from __future__ import annotations

from typing import Any, TypeVar

from sqlalchemy import Select, func, select
from sqlalchemy.orm import Session

# Any ``SELECT``, of one entity or several (`Select` is generic in its row's columns).
SelectT = TypeVar("SelectT", bound="Select[*tuple[Any, ...]]")
T = TypeVar("T")


def get_or_raise(
    session: Session, model: type[T], row_id: int, missing: type[Exception], what: str
) -> T:
    """Return the ``model`` row ``row_id``; else raise ``missing("no <what> <row_id>")``."""
    row = session.get(model, row_id)
    if row is None:
        raise missing(f"no {what} {row_id}")
    return row


def where_given(query: SelectT, *conditions: tuple[Any, object]) -> SelectT:
    """Add ``column == value`` to ``query`` for each ``(column, value)`` whose value is not None."""
    for column, value in conditions:
        if value is not None:
            query = query.where(column == value)
    return query


def count_of(session: Session, query: Select[*tuple[Any, ...]]) -> int:
    """Return how many rows ``query`` selects (before any limit or offset)."""
    return int(session.scalar(select(func.count()).select_from(query.subquery())) or 0)


def page_of(
    session: Session, query: Select[T], limit: int, offset: int, *order_by: Any
) -> tuple[list[T], int]:
    """Return at most ``limit`` rows of ``query`` from ``offset`` in ``order_by``, and the count."""
    total = count_of(session, query)
    return list(session.scalars(query.order_by(*order_by).limit(limit).offset(offset))), total
