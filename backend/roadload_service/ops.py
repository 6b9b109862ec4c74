"""Operations the ``roadload`` console script runs on a deployment: users and the serve lock.

Backup and restore are in `roadload_service.backup`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from roadload_service.audit.service import record
from roadload_service.auth.models import Role, User
from roadload_service.security import hash_password

SERVE_LOCK_NAME = "serve.lock"
"""File in the data directory that ``roadload serve`` holds locked while it runs (not backed up)."""

_MAX_USERNAME = 64  # the column's length


class OpsError(ValueError):
    """An operation refused or failed for a reason the user can act on; one line of text.

    A `ValueError`, so the console script prints it as one line and exits with code 2.
    """


class UserExistsError(OpsError):
    """A user of that name exists already."""


class DataDirBusyError(OpsError):
    """A ``roadload serve`` holds the data directory."""


# -- the serve lock ---------------------------------------------------------------------------
@contextmanager
def data_dir_lock(data_dir: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``data_dir`` for the duration of the block.

    ``roadload serve`` holds it while it runs, so a second server on the same directory and a
    restore under a running server are refused instead of corrupting the data. The lock is an
    ``flock`` on `SERVE_LOCK_NAME`: the kernel releases it when the process dies, however it
    dies, so a crash never leaves a stale lock.

    Raises
    ------
    DataDirBusyError
        If another process holds it.
    """
    import fcntl

    data_dir.mkdir(parents=True, exist_ok=True)
    fd = os.open(data_dir / SERVE_LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o600)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise DataDirBusyError(
                f"{data_dir} is in use by a running `roadload serve`: stop it first"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield
    finally:
        os.close(fd)  # closing releases the lock


# -- users ------------------------------------------------------------------------------------
def create_user(session: Session, username: str, role: str, password: str) -> User:
    """Create a user, record it in the audit log, and commit.

    Parameters
    ----------
    session : sqlalchemy.orm.Session
        A session on a migrated database.
    username : str
        1 to 64 characters, no whitespace.
    role : str
        ``viewer``, ``engineer`` or ``admin``.
    password : str
        The plaintext password; only its argon2id hash is stored.

    Returns
    -------
    User
        The new row.

    Raises
    ------
    UserExistsError
        If the username is taken.
    OpsError
        If the username, role or password is not acceptable.
    """
    if not username or len(username) > _MAX_USERNAME or any(c.isspace() for c in username):
        raise OpsError(f"invalid username {username!r}: 1 to {_MAX_USERNAME} characters, no spaces")
    try:
        role_value = Role(role).value
    except ValueError:
        choices = ", ".join(r.value for r in Role)
        raise OpsError(f"unknown role {role!r}: choose one of {choices}") from None
    if not password:
        raise OpsError("the password must not be empty")
    if session.scalar(select(User.id).where(User.username == username)) is not None:
        raise UserExistsError(f"user {username!r} already exists")
    user = User(username=username, password_hash=hash_password(password), role=role_value)
    try:
        # A concurrent creation of the same name fails on the unique constraint; the savepoint
        # turns it into the same error as the check above.
        with session.begin_nested():
            session.add(user)
    except IntegrityError:
        raise UserExistsError(f"user {username!r} already exists") from None
    record(session, None, "user.create", user.id, username=username, role=role_value, via="cli")
    session.commit()
    return user
