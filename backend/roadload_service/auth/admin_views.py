"""User administration (admins) and API keys (everyone their own, admins anyone's).

Keys are managed by signed-in users only (session cookie or bearer token), never with an API
key: issuing and revoking need write rights, listing and reading any role.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response

from roadload_service.api.deps import PageDep, SessionDep, paginated
from roadload_service.api.errors import ProblemError
from roadload_service.auth import service
from roadload_service.auth.deps import (
    Admin,
    IdempotencyDep,
    Principal,
    SignedInReader,
    SignedInWriter,
)
from roadload_service.auth.models import KeyScope
from roadload_service.auth.schemas import (
    ApiKeyCreate,
    ApiKeyCreated,
    ApiKeyList,
    ApiKeyOut,
    UserCreate,
    UserList,
    UserOut,
    UserPatch,
)

router = APIRouter(tags=["admin"])

_SCOPE_LEVEL = {"read": 0, "write": 1, "admin": 2}


def _not_found(exc: service.NotFoundError) -> ProblemError:
    return ProblemError(404, str(exc))


@router.get("/users", response_model=UserList, summary="List users (admin).")
def list_users(principal: Admin, session: SessionDep, page: PageDep) -> dict[str, object]:
    """Return a page of users ordered by id."""
    rows, total = service.list_users(session, limit=page.limit, offset=page.offset)
    return paginated([UserOut.model_validate(r) for r in rows], total, page)


@router.post("/users", status_code=201, response_model=UserOut, summary="Create a user (admin).")
def create_user(
    body: UserCreate, principal: Admin, session: SessionDep, idem: IdempotencyDep, request: Request
) -> Response:
    """Create a user; 409 if the username is taken."""
    try:
        user = service.create_user(
            session,
            username=body.username,
            password=body.password,
            role=body.role,
            actor_id=principal.user.id,
        )
    except service.ConflictError as exc:
        raise ProblemError(409, str(exc)) from exc
    location = str(request.url_for("get_user", user_id=user.id).path)
    return idem.respond(201, UserOut.model_validate(user), location)


@router.get("/users/{user_id}", response_model=UserOut, summary="One user (admin).")
def get_user(user_id: int, principal: Admin, session: SessionDep) -> UserOut:
    """Return user ``user_id``."""
    try:
        return UserOut.model_validate(service.get_user(session, user_id))
    except service.NotFoundError as exc:
        raise _not_found(exc) from exc


@router.patch(
    "/users/{user_id}",
    response_model=UserOut,
    summary="Change a user's role, disable or enable them, or set a password (admin).",
    description=(
        "A role change, disabling or a new password also ends all of the user's sessions and "
        "bearer tokens (they get 401 and sign in again); their API keys are refused while the "
        "user is disabled and are capped by the user's role on every request."
    ),
)
def update_user(user_id: int, body: UserPatch, principal: Admin, session: SessionDep) -> UserOut:
    """Apply the given changes; an admin cannot demote or disable themselves (403)."""
    try:
        user = service.update_user(
            session,
            user_id,
            actor_id=principal.user.id,
            role=body.role,
            disabled=body.disabled,
            password=body.password,
        )
    except service.NotFoundError as exc:
        raise _not_found(exc) from exc
    except service.ForbiddenError as exc:
        raise ProblemError(403, str(exc)) from exc
    return UserOut.model_validate(user)


def _key_visible(principal: Principal, owner_id: int) -> bool:
    return principal.is_admin or owner_id == principal.user.id


@router.get(
    "/api-keys",
    response_model=ApiKeyList,
    summary="List API keys: your own; admins see everyone's (or one owner's).",
    description="Signed-in users only (session or bearer token); an API key gets 403.",
)
def list_api_keys(
    principal: SignedInReader,
    session: SessionDep,
    page: PageDep,
    owner_id: Annotated[int | None, Query(description="Admins: only this owner's keys.")] = None,
) -> dict[str, object]:
    """Return a page of keys without their secrets."""
    if not principal.is_admin:
        if owner_id is not None and owner_id != principal.user.id:
            raise ProblemError(403, "only admins may list other users' keys")
        owner_id = principal.user.id
    rows, total = service.list_api_keys(
        session, owner_id=owner_id, limit=page.limit, offset=page.offset
    )
    return paginated([ApiKeyOut.model_validate(r) for r in rows], total, page)


@router.post(
    "/api-keys",
    status_code=201,
    response_model=ApiKeyCreated,
    summary="Issue an API key; the plaintext `key` is returned only in this response.",
    description=(
        "Signed-in users with write rights only (session or bearer token, engineers and "
        "admins); an API key of any scope gets 403, so a key can never mint or outlive keys. "
        "The scope is capped by the owner's role (only admins hold admin keys) and by the "
        "rights of the request. `Idempotency-Key` is not supported here: a replay would have "
        "to store the secret."
    ),
)
def create_api_key(
    body: ApiKeyCreate, principal: SignedInWriter, session: SessionDep, request: Request
) -> Response:
    """Issue a key for yourself, or (admins) for ``owner_id``."""
    owner = principal.user
    if body.owner_id is not None and body.owner_id != principal.user.id:
        if not principal.is_admin:
            raise ProblemError(403, "only admins may issue keys for other users")
        try:
            owner = service.get_user(session, body.owner_id)
        except service.NotFoundError as exc:
            raise ProblemError(422, f"body.owner_id: {exc}") from exc
    if _SCOPE_LEVEL[body.scope.value] > _SCOPE_LEVEL[principal.scope]:
        raise ProblemError(
            403, f"your request has {principal.scope} rights; cannot issue a {body.scope} key"
        )
    try:
        issued = service.create_api_key(
            session,
            owner,
            name=body.name,
            scope=KeyScope(body.scope),
            expires_at=body.expires_at,
            actor_id=principal.user.id,
        )
    except service.ForbiddenError as exc:
        raise ProblemError(403, str(exc)) from exc
    except ValueError as exc:
        raise ProblemError(422, f"body.expires_at: {exc}") from exc
    out = ApiKeyCreated(**ApiKeyOut.model_validate(issued.key).model_dump(), key=issued.plaintext)
    location = str(request.url_for("get_api_key", key_id=issued.key.id).path)
    response = Response(out.model_dump_json(), status_code=201, media_type="application/json")
    response.headers["Location"] = location
    # The secret must not sit in a shared cache or the browser's history.
    response.headers["Cache-Control"] = "no-store"
    return response


@router.get("/api-keys/{key_id}", response_model=ApiKeyOut, summary="One API key (no secret).")
def get_api_key(key_id: int, principal: SignedInReader, session: SessionDep) -> ApiKeyOut:
    """Return key ``key_id`` if it is yours (admins: anyone's); 404 otherwise."""
    try:
        key = service.get_api_key(session, key_id)
    except service.NotFoundError as exc:
        raise _not_found(exc) from exc
    if not _key_visible(principal, key.owner_id):
        # 404 rather than 403: other users' key ids are none of a non-admin's business.
        raise ProblemError(404, f"no API key {key_id}")
    return ApiKeyOut.model_validate(key)


@router.delete(
    "/api-keys/{key_id}",
    response_model=ApiKeyOut,
    summary="Revoke an API key (yours; admins: anyone's). Requests with it then get 401.",
    description="Signed-in users with write rights only; an API key gets 403.",
)
def revoke_api_key(key_id: int, principal: SignedInWriter, session: SessionDep) -> ApiKeyOut:
    """Revoke key ``key_id``; revoking twice is harmless."""
    try:
        key = service.get_api_key(session, key_id)
    except service.NotFoundError as exc:
        raise _not_found(exc) from exc
    if not _key_visible(principal, key.owner_id):
        raise ProblemError(404, f"no API key {key_id}")
    return ApiKeyOut.model_validate(
        service.revoke_api_key(session, key, actor_id=principal.user.id)
    )
