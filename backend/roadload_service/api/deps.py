"""Request dependencies: the database session, settings, the signed-in principal, paging.

Views declare what they need with the ``Annotated`` aliases (``SessionDep``, ``CurrentUser``,
``PageDep``) and gate themselves with ``Depends(require("write"))``, so every route states its
access level in its signature and the role table test can hold each one to it.
"""

from __future__ import annotations

import secrets
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from typing import Annotated, Any, Literal, TypeVar

from fastapi import Depends, Query, Request
from fastapi.security import APIKeyHeader, OAuth2PasswordBearer
from sqlalchemy import select, update
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from roadload_service.api.errors import ProblemError
from roadload_service.auth.models import ApiKey, User
from roadload_service.auth.service import token_revoked
from roadload_service.auth.tokens import InvalidTokenError, TokenClaims, decode_token
from roadload_service.security import hash_api_key
from roadload_service.settings import Settings

Action = Literal["read", "write", "admin"]

SESSION_COOKIE = "roadload_session"
"""Name of the HttpOnly cookie carrying a browser-session token."""

CSRF_HEADER = "X-CSRF-Token"
"""Header a cookie-authenticated state-changing request must carry."""

API_KEY_HEADER = "X-API-Key"

# Levels compared by `require`: a role grants up to its level, a key's scope caps it further.
LEVELS: dict[str, int] = {"read": 0, "write": 1, "admin": 2}
ROLE_SCOPE: dict[str, Action] = {"viewer": "read", "engineer": "write", "admin": "admin"}
_SCOPES: tuple[Action, ...] = ("read", "write", "admin")
_SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
# last_used_at is written at most this often per key: a write on every read request would
# serialise all API traffic on SQLite's single writer lock.
LAST_USED_RESOLUTION = timedelta(seconds=60)


async def get_app_settings(request: Request) -> Settings:
    # Async, like every dependency here that does no I/O: FastAPI runs a sync one in the
    # thread pool, a hand-off that costs about a millisecond on a small VM (see get_session).
    """Return the settings the app was created with."""
    settings: Settings = request.app.state.settings
    return settings


async def get_session(request: Request) -> AsyncIterator[Session]:
    """Yield one session per request, rolled back if the request fails.

    Service code commits its own unit of work; whatever was not committed is rolled back when
    the session closes, so a failed request leaves no partial change. GET and HEAD requests get
    a read-only session (on SQLite its transactions do not take the write lock; see db.py).

    An async dependency on purpose: a sync one costs two hand-offs to the thread pool per
    request (enter and exit), about a millisecond each on a small VM, for work that does no
    I/O. Creating a session touches no database; closing one rolls back an open transaction,
    which on SQLite is a local call of microseconds but on a server database a round trip, so
    only that case goes to a thread.
    """
    safe = request.method in _SAFE_METHODS
    factory = request.app.state.read_sessionmaker if safe else request.app.state.sessionmaker
    session: Session = factory()
    try:
        yield session
    finally:  # closing rolls back whatever was not committed
        await _close(session)


async def _close(session: Session) -> None:
    bind = session.get_bind()
    if session.in_transaction() and bind.dialect.name != "sqlite":
        await run_in_threadpool(session.close)
    else:
        session.close()


SessionDep = Annotated[Session, Depends(get_session)]
SettingsDep = Annotated[Settings, Depends(get_app_settings)]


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
    principal = _authenticate(request, session, settings)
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


def _authenticate(request: Request, session: Session, settings: Settings) -> Principal:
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
        # A token its holder signed out with (POST /auth/logout) is refused until it expires.
        if token_revoked(session, claims):
            raise _unauthorized("token revoked (signed out): request a new one")
        user = _active_user(session, claims.user_id)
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
        if token_revoked(session, claims):
            raise _unauthorized("session ended (signed out): sign in again")
        user = _active_user(session, claims.user_id)
        if request.method not in _SAFE_METHODS:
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


Reader = Annotated[Principal, Depends(require("read"))]
Writer = Annotated[Principal, Depends(require("write"))]
Admin = Annotated[Principal, Depends(require("admin"))]


@dataclass(frozen=True)
class Page:
    """A page of a list: at most `limit` items from position `offset`."""

    limit: int
    offset: int


async def page_params(
    settings: SettingsDep,
    limit: Annotated[int, Query(ge=1, description="Items per page.")] = 50,
    offset: Annotated[int, Query(ge=0, description="Items to skip.")] = 0,
) -> Page:
    """Return the page asked for; a limit above ``settings.pagination_max_limit`` is a 422."""
    if limit > settings.pagination_max_limit:
        raise ProblemError(
            422,
            f"query.limit: must be at most {settings.pagination_max_limit}",
            title="Validation failed",
            errors=[
                {
                    "loc": "query.limit",
                    "msg": f"must be at most {settings.pagination_max_limit}",
                    "type": "less_than_equal",
                }
            ],
        )
    return Page(limit=limit, offset=offset)


PageDep = Annotated[Page, Depends(page_params)]

T = TypeVar("T")


def paginated(items: Sequence[T], total: int, page: Page) -> dict[str, Any]:
    """Return the list body ``{"items", "total", "limit", "offset"}``."""
    return {"items": list(items), "total": total, "limit": page.limit, "offset": page.offset}


def owned_or_admin(principal: Principal, owner_id: int | None) -> None:
    """Refuse (403) unless ``principal`` owns the object or has admin rights.

    ``owner_id`` None marks a shared object (the seeded vehicle), which only admins change.
    """
    if principal.is_admin:
        return
    if owner_id is None or owner_id != principal.user.id:
        raise ProblemError(403, "only the owner or an admin may change this object")
