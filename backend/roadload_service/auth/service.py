"""Users and API keys: sign-in, creation, role changes, key issue and revocation; sign-out.

Functions commit their unit of work (with its audit entry) and raise the domain errors below,
which views map to HTTP statuses.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from functools import cache

from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from roadload_service.audit.service import record
from roadload_service.auth.models import ApiKey, KeyScope, RevokedToken, Role, User
from roadload_service.auth.tokens import TokenClaims
from roadload_service.db import delete_older_than
from roadload_service.queries import get_or_raise, page_of, where_given
from roadload_service.security import (
    generate_api_key,
    hash_password,
    password_needs_rehash,
    verify_password,
)


@cache
def _dummy_hash() -> str:
    # Verified against when the username is unknown, so a sign-in takes as long for a missing
    # user as for a wrong password and response times do not reveal which usernames exist.
    # Made on first use: hashing is deliberately slow and importing this module should not be.
    return hash_password("roadload-dummy-password")


class NotFoundError(LookupError):
    """The user or key does not exist."""


class ConflictError(RuntimeError):
    """The change collides with existing data (e.g. a taken username)."""


class ForbiddenError(PermissionError):
    """The change is not allowed for this user (e.g. an admin-scope key for an engineer)."""


def authenticate(
    session: Session, username: str, password: str, *, via: str, address: str
) -> User | None:
    """Return the enabled user with these credentials, or None; audit the attempt and commit.

    A hash made with weaker parameters than today's is upgraded on successful sign-in.

    Parameters
    ----------
    session : Session
        With no transaction of the caller's open: the attempt's audit entry is committed.
    username, password : str
        The credentials, as sent.
    via : str
        The sign-in endpoint (``"token"``, ``"session"``), kept in the audit entry.
    address : str
        The client's address (``limits.client_address``), kept in the audit entry.

    Notes
    -----
    Every attempt writes one entry: ``user.login`` for the user, or ``user.login_failed``
    with no actor. A failed sign-in is an anonymous write, so the caller must have counted
    it against the sign-in rate limits first (``limits.check_login_rate``): the address's
    bucket bounds how fast any one client can add rows, and an attempt refused there reaches
    no password check and writes nothing. A name that matches no user is not stored (a
    password typed into the name field would be kept otherwise), only that it was unknown.
    """
    user = session.scalar(select(User).where(User.username == username))
    if user is None:
        verify_password(_dummy_hash(), password)
        record(
            session,
            None,
            "user.login_failed",
            None,
            via=via,
            address=address,
            reason="unknown_user",
        )
        session.commit()
        return None
    failure = None
    if not verify_password(user.password_hash, password):
        failure = "wrong_password"
    elif user.disabled:
        failure = "disabled"
    if failure is not None:
        record(
            session,
            None,
            "user.login_failed",
            user.id,
            via=via,
            address=address,
            reason=failure,
            username=user.username,
        )
        session.commit()
        return None
    if password_needs_rehash(user.password_hash):
        user.password_hash = hash_password(password)
    record(session, user.id, "user.login", user.id, via=via, address=address)
    session.commit()
    return user


def list_users(session: Session, *, limit: int, offset: int) -> tuple[list[User], int]:
    """Return a page of users ordered by id, and their total number."""
    total = session.scalar(select(func.count()).select_from(User)) or 0
    rows = session.scalars(select(User).order_by(User.id).limit(limit).offset(offset)).all()
    return list(rows), total


def get_user(session: Session, user_id: int) -> User:
    """Return user ``user_id``; raise `NotFoundError` if missing."""
    return get_or_raise(session, User, user_id, NotFoundError, "user")


def create_user(
    session: Session, *, username: str, password: str, role: Role, actor_id: int | None
) -> User:
    """Create a user and commit.

    Raises
    ------
    ConflictError
        If the username is taken.
    """
    user = User(username=username, password_hash=hash_password(password), role=role.value)
    try:
        with session.begin_nested():
            session.add(user)
    except IntegrityError as exc:
        raise ConflictError(f"username {username!r} is taken") from exc
    record(session, actor_id, "user.create", user.id, username=username, role=role.value)
    session.commit()
    return user


def update_user(
    session: Session,
    user_id: int,
    *,
    actor_id: int,
    role: Role | None = None,
    disabled: bool | None = None,
    password: str | None = None,
) -> User:
    """Change a user's role, disabled flag or password, and commit.

    Any of these changes (a role that differs, disabling, a password set) also ends every
    session and bearer token of the user: their session epoch moves on, so tokens signed
    before are refused (`roadload_service.api.deps`). An admin setting their own password
    signs themselves out too. API keys are not tokens: a disabled user's keys are refused for
    the disable itself, and a key's rights are capped by its owner's current role on every
    request.

    Raises
    ------
    NotFoundError
        If the user does not exist.
    ForbiddenError
        If an admin would demote or disable themselves (locking everyone out is one request
        away otherwise).
    """
    user = get_user(session, user_id)
    changes: dict[str, object] = {}
    if user.id == actor_id and ((role is not None and role != Role.ADMIN) or disabled is True):
        raise ForbiddenError("admins cannot demote or disable themselves")
    if role is not None and role.value != user.role:
        changes["role"] = [user.role, role.value]
        user.role = role.value
    if disabled is not None and disabled != user.disabled:
        changes["disabled"] = [user.disabled, disabled]
        user.disabled = disabled
    if password is not None:
        user.password_hash = hash_password(password)
        changes["password"] = "changed"
    # Enabling a user ends nothing (their old tokens ended when they were disabled).
    if "role" in changes or "password" in changes or ("disabled" in changes and disabled):
        user.session_epoch += 1
        changes["sessions_ended"] = True
    if changes:
        record(session, actor_id, "user.update", user.id, changes=changes)
    session.commit()
    return user


@dataclass(frozen=True)
class IssuedKey:
    """A newly created key and its plaintext, which is returned to the client exactly once."""

    key: ApiKey
    plaintext: str


_SCOPE_LEVEL = {KeyScope.READ: 0, KeyScope.WRITE: 1, KeyScope.ADMIN: 2}
_ROLE_LEVEL = {Role.VIEWER.value: 0, Role.ENGINEER.value: 1, Role.ADMIN.value: 2}


def create_api_key(
    session: Session,
    owner: User,
    *,
    name: str,
    scope: KeyScope,
    expires_at: datetime | None,
    actor_id: int,
) -> IssuedKey:
    """Issue an API key for ``owner`` and commit.

    Raises
    ------
    ForbiddenError
        If ``scope`` exceeds the owner's role (only admins hold admin keys).
    ValueError
        If ``expires_at`` is naive or in the past.
    """
    if _SCOPE_LEVEL[scope] > _ROLE_LEVEL.get(owner.role, 0):
        raise ForbiddenError(f"a {owner.role} cannot hold a {scope.value}-scope key")
    if expires_at is not None:
        if expires_at.tzinfo is None:
            raise ValueError("expires_at must include a time zone")
        if expires_at <= datetime.now(UTC):
            raise ValueError("expires_at must be in the future")
    new = generate_api_key()
    key = ApiKey(
        owner_id=owner.id,
        name=name,
        key_hash=new.key_hash,
        prefix=new.prefix,
        scope=scope.value,
        expires_at=expires_at,
    )
    session.add(key)
    session.flush()
    record(
        session,
        actor_id,
        "api_key.create",
        key.id,
        owner_id=owner.id,
        name=name,
        scope=scope.value,
    )
    session.commit()
    return IssuedKey(key=key, plaintext=new.plaintext)


def list_api_keys(
    session: Session, *, owner_id: int | None, limit: int, offset: int
) -> tuple[list[ApiKey], int]:
    """Return a page of keys (of one owner, or everyone's when ``owner_id`` is None)."""
    query = where_given(select(ApiKey), (ApiKey.owner_id, owner_id))
    return page_of(session, query, limit, offset, ApiKey.id)


def get_api_key(session: Session, key_id: int) -> ApiKey:
    """Return key ``key_id``; raise `NotFoundError` if missing."""
    return get_or_raise(session, ApiKey, key_id, NotFoundError, "API key")


def revoke_api_key(session: Session, key: ApiKey, *, actor_id: int) -> ApiKey:
    """Mark ``key`` revoked (idempotent: an already revoked key keeps its time) and commit."""
    if key.revoked_at is None:
        key.revoked_at = datetime.now(UTC)
        record(session, actor_id, "api_key.revoke", key.id, owner_id=key.owner_id)
        session.commit()
    return key


def revoke_token(session: Session, claims: TokenClaims) -> bool:
    """Revoke the token of ``claims`` until it expires, and commit.

    Idempotent: revoking a token twice (two concurrent sign-outs) keeps the first row.

    Parameters
    ----------
    session : Session
        With no transaction of the caller's open: this one is committed.
    claims : TokenClaims
        The checked claims of the token that signs out.

    Returns
    -------
    bool
        False if the token cannot be revoked: a bearer token signed before tokens carried an
        id, which only expiry ends.
    """
    token_id = claims.revocation_id
    if token_id is None:
        return False
    _add_revocation(session, claims, token_id)
    session.commit()
    return True


def sign_out(session: Session, user_id: int, claims: TokenClaims | None, *, via: str) -> bool:
    """Revoke the signing-out request's token, if it has one, audit the sign-out, and commit.

    Parameters
    ----------
    session : Session
        With no transaction of the caller's open: this one is committed.
    user_id : int
        Who signs out.
    claims : TokenClaims or None
        The checked claims of the session or bearer token used; None for an API key (keys are
        revoked by ``DELETE /api-keys/{id}``, not by signing out).
    via : str
        How the request authenticated (``"cookie"``, ``"token"``, ``"api_key"``).

    Returns
    -------
    bool
        Whether a token was revoked (see `revoke_token`).
    """
    revoked = False
    if claims is not None and claims.revocation_id is not None:
        _add_revocation(session, claims, claims.revocation_id)
        revoked = True
    record(session, user_id, "user.logout", user_id, via=via, token_revoked=revoked)
    session.commit()
    return revoked


def _add_revocation(session: Session, claims: TokenClaims, token_id: str) -> None:
    row = RevokedToken(token_id=token_id, user_id=claims.user_id, expires_at=claims.expires_at)
    try:
        with session.begin_nested():
            session.add(row)
    except IntegrityError:
        pass  # already revoked; the savepoint undid only this insert


def token_revoked(session: Session, claims: TokenClaims) -> bool:
    """Return whether the token of ``claims`` was revoked (one primary-key lookup)."""
    token_id = claims.revocation_id
    if token_id is None:
        return False
    found = session.scalar(select(RevokedToken.token_id).where(RevokedToken.token_id == token_id))
    return found is not None


def purge_expired_revocations(session: Session, now: datetime | None = None) -> int:
    """Delete the revocations of tokens that have expired anyway; return how many.

    An expired token is refused for its ``exp`` claim alone, so its row protects nothing. The
    caller commits (the sweeper runs this in its own short transaction).
    """
    cutoff = now if now is not None else datetime.now(UTC)
    return delete_older_than(session, RevokedToken.expires_at, cutoff)
