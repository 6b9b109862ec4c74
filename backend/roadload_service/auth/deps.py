"""Who makes a request: the principal dependencies (API key, bearer token, session cookie).

Views gate themselves with the ``Annotated`` aliases (``Reader``, ``Writer``, ``Admin``,
``SignedInReader``...) or ``Depends(require("write"))`` (``require_signed_in("write")`` where an
API key must not do: key management), so every route states its access level in its signature
and the role table test can hold each one to it. ``IdempotencyDep`` binds the HTTP layer's
`roadload_service.api.idempotency` to the principal's user.
"""

from __future__ import annotations

import secrets
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from typing import Annotated, Literal

from fastapi import Depends, Request
from fastapi.security import APIKeyHeader, OAuth2PasswordBearer
from sqlalchemy import select, update
from sqlalchemy.orm import Session

from roadload_service.api.deps import (
    API_KEY_HEADER,
    CSRF_HEADER,
    SAFE_METHODS,
    SESSION_COOKIE,
    SessionDep,
    SettingsDep,
)
from roadload_service.api.errors import ProblemError
from roadload_service.api.idempotency import Idempotency, deferred_guard, request_guard
from roadload_service.auth.models import ApiKey, User
from roadload_service.auth.service import token_revoked
from roadload_service.auth.tokens import InvalidTokenError, TokenClaims, decode_token
from roadload_service.security import hash_api_key
from roadload_service.settings import Settings

__all__ = ["API_KEY_HEADER", "CSRF_HEADER", "SESSION_COOKIE"]

Action = Literal["read", "write", "admin"]

# Levels compared by `require`: a role grants up to its level, a key's scope caps it further.
LEVELS: dict[str, int] = {"read": 0, "write": 1, "admin": 2}
ROLE_SCOPE: dict[str, Action] = {"viewer": "read", "engineer": "write", "admin": "admin"}
_SCOPES: tuple[Action, ...] = ("read", "write", "admin")
# last_used_at is written at most this often per key: a write on every read request would
# serialise all API traffic on SQLite's single writer lock.
LAST_USED_RESOLUTION = timedelta(seconds=60)


@dataclass
class Principal:
    """Who makes a request, and with what rights.

    Attributes
    ----------
    user : User
        The signed-in user, or the owner of the API key.
    scope : {"read", "write", "admin"}
        The effective rights: the user's role, capped by the key's scope for API keys.
    via : {"token", "api_key", "cookie"}
        How the request authenticated.
    api_key_id : int or None
        The key used, for API-key requests.
    token : TokenClaims or None
        The claims of the bearer or session token used (signing out revokes a session's).
    """

    user: User
    scope: Action
    via: Literal["token", "api_key", "cookie"]
    api_key_id: int | None = None
    token: TokenClaims | None = None
    touch_key: bool = field(default=False, repr=False)

    @property
    def is_admin(self) -> bool:
        """Whether the request has admin rights (an admin user, not through a lesser key)."""
        return self.scope == "admin"


def _unauthorized(detail: str) -> ProblemError:
    return ProblemError(401, detail, headers={"WWW-Authenticate": "Bearer"})


def _effective_scope(role: str, cap: str | None = None) -> Action:
    level = LEVELS[ROLE_SCOPE.get(role, "read")]
    if cap is not None:
        level = min(level, LEVELS.get(cap, 0))
    return _SCOPES[level]


def _active_user(session: Session, user_id: int) -> User:
    user = session.get(User, user_id)
    if user is None or user.disabled:
        # Checked on every request, so disabling a user ends their sessions at once.
        raise _unauthorized("user unknown or disabled")
    return user


SESSION_ENDED = (
    "signed out everywhere: the user's password, role or access changed since this was "
    "signed; sign in again"
)
"""Why a token older than its user's session epoch is refused."""


def _token_user(session: Session, claims: TokenClaims, revoked: str) -> User:
    # A token its holder signed out with (POST /auth/logout) is refused until it expires.
    if token_revoked(session, claims):
        raise _unauthorized(revoked)
    user = _active_user(session, claims.user_id)
    # A password reset, a disable or a role change moved the epoch on (auth.service.update_user):
    # every session and bearer token signed before is refused, not only the one signing out.
    if claims.epoch != user.session_epoch:
        raise _unauthorized(SESSION_ENDED)
    return user


def _from_api_key(session: Session, plaintext: str) -> Principal:
    key = session.scalar(select(ApiKey).where(ApiKey.key_hash == hash_api_key(plaintext)))
    now = datetime.now(UTC)
    if key is None:
        raise _unauthorized("invalid API key")
    if key.revoked_at is not None:
        raise _unauthorized("API key revoked")
    if key.expires_at is not None and key.expires_at <= now:
        raise _unauthorized("API key expired")
    user = _active_user(session, key.owner_id)
    return Principal(
        user=user,
        scope=_effective_scope(user.role, key.scope),
        via="api_key",
        api_key_id=key.id,
        touch_key=key.last_used_at is None or now - key.last_used_at >= LAST_USED_RESOLUTION,
    )


# Declared for the OpenAPI document (the "Authorize" button of /docs); auto_error=False because
# `current_principal` decides, with the cookie as a third way in.
_bearer_scheme = OAuth2PasswordBearer(tokenUrl="/api/v1/auth/token", auto_error=False)
_api_key_scheme = APIKeyHeader(name=API_KEY_HEADER, auto_error=False)


def current_principal(
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
    _bearer: Annotated[str | None, Depends(_bearer_scheme)] = None,
    _api_key: Annotated[str | None, Depends(_api_key_scheme)] = None,
) -> Principal:
    """Authenticate the request by API key, bearer token or session cookie.

    Raises
    ------
    ProblemError
        401 when no (valid) credentials are given or the user is disabled; 403 when a
        cookie-authenticated state-changing request lacks the right ``X-CSRF-Token``.
    """
    principal = authenticate(request, session, settings)
    # End the transaction of the lookup now. A view may stream a large upload before it
    # writes: holding a transaction that long would pin a pooled PostgreSQL connection and, on
    # SQLite, the write lock. Nothing is pending, so this commit writes nothing; the user
    # object stays loaded.
    session.commit()
    if principal.touch_key and principal.api_key_id is not None:
        # Its own transaction, whose first statement is the write: on SQLite a read-only
        # (deferred) transaction that read first could not start writing once another
        # connection had committed, but one that starts with a write waits for the lock.
        session.execute(
            update(ApiKey)
            .where(ApiKey.id == principal.api_key_id)
            .values(last_used_at=datetime.now(UTC))
            .execution_options(synchronize_session=False)
        )
        session.commit()
    return principal


def authenticate(request: Request, session: Session, settings: Settings) -> Principal:
    """Return the request's principal from its API key, bearer token or session cookie.

    Raises
    ------
    ProblemError
        401 for missing or invalid credentials, 403 for a cookie without its CSRF header.
    """
    api_key = request.headers.get(API_KEY_HEADER)
    if api_key:
        return _from_api_key(session, api_key)
    scheme, _, credentials = request.headers.get("Authorization", "").partition(" ")
    if scheme.lower() == "bearer" and credentials:
        token = credentials.strip()
        # Systems may send their API key as a bearer token too; keys are recognisable by prefix.
        if token.startswith("rl_"):
            return _from_api_key(session, token)
        try:
            claims = decode_token(settings, token)
        except InvalidTokenError as exc:
            raise _unauthorized(str(exc)) from exc
        user = _token_user(session, claims, "token revoked (signed out): request a new one")
        return Principal(user=user, scope=_effective_scope(user.role), via="token", token=claims)
    cookie = request.cookies.get(SESSION_COOKIE)
    if cookie:
        try:
            claims = decode_token(settings, cookie)
        except InvalidTokenError as exc:
            raise _unauthorized(f"session {exc}") from exc
        if claims.kind != "session" or claims.csrf is None:
            raise _unauthorized("invalid session")
        # Signing out revokes the token server-side: a copy of the cookie is refused too.
        user = _token_user(session, claims, "session ended (signed out): sign in again")
        if request.method not in SAFE_METHODS:
            sent = request.headers.get(CSRF_HEADER, "")
            if not secrets.compare_digest(sent.encode(), claims.csrf.encode()):
                raise ProblemError(403, f"missing or wrong {CSRF_HEADER} header")
        return Principal(user=user, scope=_effective_scope(user.role), via="cookie", token=claims)
    raise _unauthorized("authentication required: bearer token, X-API-Key or session cookie")


CurrentUser = Annotated[Principal, Depends(current_principal)]


def require(action: Action) -> Callable[..., Awaitable[Principal]]:
    """Return a dependency admitting principals whose rights reach ``action``.

    Parameters
    ----------
    action : {"read", "write", "admin"}
        ``read``: any user; ``write``: engineers and admins (through a write or admin key);
        ``admin``: admins (through an admin key).

    Returns
    -------
    callable
        A FastAPI dependency returning the `Principal`; it raises a 403 problem otherwise (401
        for anonymous requests, from `current_principal`).
    """
    needed = LEVELS[action]

    async def dependency(principal: CurrentUser) -> Principal:
        if LEVELS[principal.scope] < needed:
            via = "API key scope" if principal.via == "api_key" else "role"
            raise ProblemError(
                403, f"{action} access required; your {via} grants {principal.scope}"
            )
        return principal

    # The role-table test reads this to learn the level a route was declared with.
    dependency.roadload_action = action  # type: ignore[attr-defined]
    return dependency


def require_signed_in(action: Action) -> Callable[..., Awaitable[Principal]]:
    """Return a dependency like `require`'s that also refuses API keys (403).

    For what an API key must not do whatever its scope: issue, list or revoke keys. A key that
    could mint keys would outlive its own expiry and revocation (a short-lived read key once
    minted a lasting write key and revoked its owner's), so only a signed-in user, by session
    cookie or bearer token, manages keys.

    Parameters
    ----------
    action : {"read", "write", "admin"}
        The level needed besides, as for `require`.

    Returns
    -------
    callable
        A FastAPI dependency returning the `Principal`; it raises a 403 problem for API keys
        and for rights below ``action``.
    """
    needed = LEVELS[action]

    async def dependency(principal: CurrentUser) -> Principal:
        if principal.via == "api_key":
            raise ProblemError(
                403,
                "API keys cannot issue, list or revoke API keys, whatever their scope: sign in "
                "(session cookie, or a bearer token from /auth/token) to manage keys",
            )
        if LEVELS[principal.scope] < needed:
            raise ProblemError(403, f"{action} access required; your role grants {principal.scope}")
        return principal

    dependency.roadload_action = action  # type: ignore[attr-defined]
    dependency.roadload_signed_in = True  # type: ignore[attr-defined]
    return dependency


def still_valid(session: Session, principal: Principal, now: datetime | None = None) -> str | None:
    """Check again the credentials a long request (an event stream) authenticated with.

    Parameters
    ----------
    session : Session
        A session of its own (not the request's, closed when the stream began).
    principal : Principal
        Who opened the request.
    now : datetime.datetime, optional
        Aware UTC; default the current time.

    Returns
    -------
    str or None
        None while the request may go on; otherwise why not, as a 401 would say it: the user
        is gone or disabled, the key revoked or expired, the token expired, signed out or
        older than the user's session epoch.
    """
    moment = now if now is not None else datetime.now(UTC)
    user = session.get(User, principal.user.id, populate_existing=True)
    if user is None or user.disabled:
        return "user unknown or disabled"
    if principal.via == "api_key":
        key = session.get(ApiKey, principal.api_key_id, populate_existing=True)
        if key is None or key.revoked_at is not None:
            return "API key revoked"
        if key.expires_at is not None and key.expires_at <= moment:
            return "API key expired"
        return None
    claims = principal.token
    if claims is None:  # not reached: cookies and bearer tokens always carry claims
        return "invalid credentials"
    if claims.expires_at <= moment:
        return "session expired" if principal.via == "cookie" else "token expired"
    if token_revoked(session, claims):
        return "signed out"
    if claims.epoch != user.session_epoch:
        return SESSION_ENDED
    return None


Reader = Annotated[Principal, Depends(require("read"))]
Writer = Annotated[Principal, Depends(require("write"))]
Admin = Annotated[Principal, Depends(require("admin"))]
SignedInReader = Annotated[Principal, Depends(require_signed_in("read"))]
SignedInWriter = Annotated[Principal, Depends(require_signed_in("write"))]


async def idempotency(
    request: Request, principal: CurrentUser, session: SessionDep
) -> AsyncIterator[Idempotency]:
    """Dependency for POSTs with a buffered body: `roadload_service.api.idempotency.request_guard`.

    Yields
    ------
    Idempotency
        Whose `Idempotency.respond` the view returns.
    """
    async with request_guard(request, principal.user.id, session) as idem:
        yield idem


def deferred_idempotency(
    request: Request, principal: CurrentUser, session: SessionDep
) -> Iterator[Idempotency]:
    """Dependency for streamed bodies: `roadload_service.api.idempotency.deferred_guard`.

    Yields
    ------
    Idempotency
        The view calls `Idempotency.begin` with its own digest, then ``idem.respond(...)``.
    """
    with deferred_guard(request, principal.user.id, session) as idem:
        yield idem


IdempotencyDep = Annotated[Idempotency, Depends(idempotency)]
DeferredIdempotencyDep = Annotated[Idempotency, Depends(deferred_idempotency)]


def owned_or_admin(principal: Principal, owner_id: int | None) -> None:
    """Refuse (403) unless ``principal`` owns the object or has admin rights.

    ``owner_id`` None marks a shared object (the seeded vehicle), which only admins change.
    """
    if principal.is_admin:
        return
    if owner_id is None or owner_id != principal.user.id:
        raise ProblemError(403, "only the owner or an admin may change this object")
