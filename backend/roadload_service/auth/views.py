"""Sign-in endpoints: bearer tokens, browser sessions (cookie + CSRF), the current user."""

from __future__ import annotations

import json
from datetime import timedelta
from functools import partial
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request, Response
from fastapi.security import OAuth2PasswordRequestForm
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool

from roadload_service.api.deps import SESSION_COOKIE, SessionDep, SettingsDep
from roadload_service.api.errors import ProblemError, validation_errors
from roadload_service.api.limits import check_login_rate, client_address
from roadload_service.api.text import require_nul_free
from roadload_service.auth import service
from roadload_service.auth.deps import CurrentUser, Reader
from roadload_service.auth.schemas import MeOut, SessionOut, SignIn, TokenOut, UserOut
from roadload_service.auth.tokens import create_token, decode_token, new_csrf_token

router = APIRouter(prefix="/auth", tags=["auth"])

_BAD_CREDENTIALS = "incorrect username or password, or the user is disabled"


@router.post(
    "/token",
    response_model=TokenOut,
    summary="Exchange username and password for a bearer token (OAuth2 password flow).",
)
def issue_token(
    form: Annotated[OAuth2PasswordRequestForm, Depends()],
    session: SessionDep,
    settings: SettingsDep,
    request: Request,
) -> TokenOut:
    """Return a signed bearer token (HS256, ``sub`` = user id, expiring ``exp``, id ``jti``)."""
    # As for the JSON sign-in (SignIn): a NUL in the name is a 422 on every backend, before
    # the rate check, instead of a 401 on SQLite and a refused query on PostgreSQL.
    require_nul_free({"username": form.username}, "body")
    check_login_rate(session, request, form.username)
    user = service.authenticate(
        session, form.username, form.password, via="token", address=client_address(request)
    )
    if user is None:
        raise ProblemError(401, _BAD_CREDENTIALS, headers={"WWW-Authenticate": "Bearer"})
    return TokenOut(
        access_token=create_token(settings, user.id, epoch=user.session_epoch),
        expires_in=settings.access_token_minutes * 60,
    )


async def _sign_in_body(request: Request) -> SignIn:
    content_type = request.headers.get("content-type", "")
    raw: Any
    if content_type.startswith("application/json"):
        try:
            raw = json.loads(await request.body() or b"null")
        except ValueError as exc:
            raise ProblemError(422, f"body: invalid JSON ({exc})") from exc
    elif content_type.startswith(("application/x-www-form-urlencoded", "multipart/form-data")):
        form = await request.form()
        raw = {k: v for k, v in form.items() if isinstance(v, str)}
    else:
        raise ProblemError(
            415, "send username and password as JSON or as a form", title="Unsupported Media Type"
        )
    try:
        return SignIn.model_validate(raw)
    except ValidationError as exc:
        errors = validation_errors([{**e, "loc": ("body", *e["loc"])} for e in exc.errors()])
        detail = "; ".join(f"{e['loc']}: {e['msg']}" for e in errors)
        raise ProblemError(422, detail, title="Validation failed", errors=errors) from exc


@router.post(
    "/session",
    response_model=SessionOut,
    summary="Browser sign-in: sets the session cookie and returns the CSRF token.",
    description=(
        "Body: `username` and `password`, as JSON or as a form. Sets an HttpOnly, "
        "SameSite=Strict cookie `roadload_session` accepted by every endpoint. State-changing "
        "requests authenticated by that cookie must send the returned `csrf_token` in the "
        "`X-CSRF-Token` header."
    ),
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": SignIn.model_json_schema()},
                "application/x-www-form-urlencoded": {"schema": SignIn.model_json_schema()},
            },
        }
    },
)
async def start_session(
    request: Request, response: Response, session: SessionDep, settings: SettingsDep
) -> SessionOut:
    """Verify the credentials, set the session cookie and return the CSRF token."""
    # The body first: the user name's bucket needs it. A malformed body (422, 415) checks no
    # password and so takes no token.
    body = await _sign_in_body(request)
    # A database transaction: off the event loop, like the hashing below.
    await run_in_threadpool(check_login_rate, session, request, body.username)
    # Password hashing is deliberately slow: keep it off the event loop.
    user = await run_in_threadpool(
        partial(service.authenticate, via="session", address=client_address(request)),
        session,
        body.username,
        body.password,
    )
    if user is None:
        raise ProblemError(401, _BAD_CREDENTIALS)
    csrf = new_csrf_token()
    lifetime = timedelta(minutes=settings.access_token_minutes)
    token = create_token(
        settings, user.id, kind="session", csrf=csrf, lifetime=lifetime, epoch=user.session_epoch
    )
    claims = decode_token(settings, token)
    response.set_cookie(
        SESSION_COOKIE,
        token,
        max_age=int(lifetime.total_seconds()),
        httponly=True,
        samesite="strict",
        secure=settings.cookie_secure,
        path="/",
    )
    return SessionOut(
        csrf_token=csrf, expires_at=claims.expires_at, user=UserOut.model_validate(user)
    )


@router.get(
    "/session",
    response_model=SessionOut,
    summary="The current browser session and its CSRF token (for a new tab of a signed-in user).",
    description=(
        "Authenticated by the session cookie only. The CSRF token is kept by the page, not in "
        "the cookie; a new tab of the same browser reads it here instead of signing in again. "
        "Only a page of the dashboard's own origin can read the answer (no cross-origin "
        "credentials), which is what keeps the token secret from other sites. 400 when the "
        "request authenticated otherwise (bearer token, API key)."
    ),
)
def current_session(principal: Reader) -> SessionOut:
    """Return the CSRF token and expiry of the request's session cookie."""
    claims = principal.token
    if principal.via != "cookie" or claims is None or claims.csrf is None:
        raise ProblemError(
            400, f"not a browser session: this request authenticated by {principal.via}"
        )
    return SessionOut(
        csrf_token=claims.csrf,
        expires_at=claims.expires_at,
        user=UserOut.model_validate(principal.user),
    )


@router.post(
    "/logout",
    status_code=204,
    summary="Sign out: revoke the session or bearer token server-side and clear the cookie.",
    description=(
        "Revokes the credential the request authenticated with until it expires: the session "
        "cookie (send `X-CSRF-Token`) or the bearer token from `/auth/token`. A copy of it is "
        "refused with 401 from then on; the user's other sessions and tokens go on. API keys "
        "are revoked by `DELETE /api-keys/{id}`, not here: signing out with a key, shared by "
        "a system's callers, only clears the cookie. Every sign-out is written to the audit "
        "log (`user.logout`)."
    ),
)
def logout(principal: Reader, session: SessionDep, settings: SettingsDep) -> Response:
    """Revoke the request's session or bearer token, if any, and clear the session cookie."""
    service.sign_out(session, principal.user.id, principal.token, via=principal.via)
    response = Response(status_code=204)
    response.delete_cookie(
        SESSION_COOKIE, path="/", httponly=True, samesite="strict", secure=settings.cookie_secure
    )
    return response


@router.get("/me", response_model=MeOut, summary="The signed-in user and their effective scope.")
def me(principal: CurrentUser) -> MeOut:
    """Return the current user, the effective scope and how the request authenticated."""
    base = UserOut.model_validate(principal.user).model_dump()
    return MeOut(**base, scope=principal.scope, via=principal.via)
