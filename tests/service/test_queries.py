"""The shared list/read helpers of `roadload_service.queries`, on the migrated database."""

from __future__ import annotations

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session

from roadload_service.auth.models import Role, User
from roadload_service.queries import count_of, get_or_raise, page_of, where_given
from tests.service.factories import make_user


class _Missing(Exception):
    pass


def test_get_or_raise_returns_the_row_or_names_the_missing_one(session: Session) -> None:
    user = make_user(session)
    assert get_or_raise(session, User, user.id, _Missing, "user") is user
    with pytest.raises(_Missing, match=rf"^no user {user.id + 1000}$"):
        get_or_raise(session, User, user.id + 1000, _Missing, "user")


def test_where_given_skips_the_filters_not_given(session: Session) -> None:
    admin, engineer = make_user(session, Role.ADMIN), make_user(session, Role.ENGINEER)
    ids = (admin.id, engineer.id)
    base = select(User).where(User.id.in_(ids))
    # None is "not given": the query is unchanged, both rows match.
    assert count_of(session, where_given(base, (User.role, None))) == 2
    only_admins = where_given(base, (User.role, Role.ADMIN.value), (User.disabled, None))
    assert session.scalars(only_admins).all() == [admin]
    # Two filters given: both apply (an admin who is the engineer's id matches nothing).
    neither = where_given(base, (User.role, Role.ADMIN.value), (User.id, engineer.id))
    assert count_of(session, neither) == 0


def test_page_of_counts_every_match_and_returns_one_page(session: Session) -> None:
    users = [make_user(session) for _ in range(5)]
    query = select(User).where(User.id.in_([u.id for u in users]))
    rows, total = page_of(session, query, 2, 1, User.id.desc())
    assert total == 5
    assert [r.id for r in rows] == sorted((u.id for u in users), reverse=True)[1:3]
