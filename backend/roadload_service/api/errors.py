"""Errors as RFC 9457 ``application/problem+json`` bodies.

Every 4xx/5xx the service sends goes through these handlers, so clients parse one shape:
``{"type", "title", "status", "detail", ...extra}``. Bodies never carry tracebacks: an unexpected
exception is logged here and answered with a generic 500.

Every 422 also carries ``errors: [{"field", "message", ...}]``: ``field`` is the canonical name
of the input at fault (a body field or a campaign setting, ``"simulations_per_situation"``;
``null`` when no one input is), so a client places each message beside its own field.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DataError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeoutError
from starlette.exceptions import HTTPException as StarletteHTTPException

PROBLEM_JSON = "application/problem+json"
"""Media type of every error body."""

logger = logging.getLogger("roadload_service.api")


class ProblemError(Exception):
    """An error the API reports as a problem+json response.

    Parameters
    ----------
    status : int
        HTTP status code (4xx or 5xx).
    detail : str
        Human-readable explanation specific to this occurrence.
    title : str, optional
        Short summary of the problem type; defaults to the status phrase.
    headers : dict of str to str, optional
        Extra response headers (e.g. ``WWW-Authenticate``).
    **extra
        Further members of the body (e.g. ``errors=[...]``); ``type`` overrides
        ``"about:blank"``.
    """

    def __init__(
        self,
        status: int,
        detail: str,
        *,
        title: str | None = None,
        headers: dict[str, str] | None = None,
        **extra: Any,
    ) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.title = title or _phrase(status)
        self.headers = headers or {}
        self.extra = extra


def _phrase(status: int) -> str:
    try:
        return HTTPStatus(status).phrase
    except ValueError:
        return "Error"


def problem_response(
    status: int,
    detail: str,
    *,
    title: str | None = None,
    headers: dict[str, str] | None = None,
    **extra: Any,
) -> JSONResponse:
    """Return a problem+json response.

    Parameters
    ----------
    status, detail, title, headers, **extra
        As for `ProblemError`.

    Returns
    -------
    fastapi.responses.JSONResponse
        With media type ``application/problem+json``.
    """
    body: dict[str, Any] = {
        "type": extra.pop("type", "about:blank"),
        "title": title or _phrase(status),
        "status": status,
        "detail": detail,
    }
    if status == 422 and "errors" not in extra:
        # A 422 raised with one message names its field (or none) the same way a failed
        # validation does, so clients read one shape.
        body["errors"] = [{"field": extra.pop("field", None), "message": detail}]
    body.update(extra)
    return JSONResponse(
        jsonable_encoder(body), status_code=status, headers=headers, media_type=PROBLEM_JSON
    )


_REQUEST_PARTS = frozenset({"body", "query", "path", "header", "cookie", "form", "metadata"})
"""First parts of a ``loc`` that say where in the request, not which field.

``metadata`` is the JSON part of a measurement upload: its members are the fields.
"""


def error_field(loc: Sequence[Any]) -> str | None:
    """Return the canonical field name of a validation ``loc``, or None for the whole body.

    ``("body", "band_per_m", 1)`` → ``"band_per_m"``; ``("query", "limit")`` → ``"limit"``;
    ``("body",)`` → None. Only the top-level name is kept: it is what a form labels.
    """
    parts = [str(part) for part in loc]
    if parts and parts[0] in _REQUEST_PARTS:
        parts = parts[1:]
    return parts[0] if parts else None


def validation_errors(errors: Sequence[Any]) -> list[dict[str, Any]]:
    """Return Pydantic/FastAPI errors as ``[{"field", "message", "loc", "msg", "type"}]``.

    ``field`` is the canonical name (`error_field`), ``message`` the message; ``loc``
    (``"body.name"``) and ``msg`` are kept for clients that read them. Only the location,
    message and type are kept: Pydantic's ``input`` and ``ctx`` may echo submitted secrets
    (a password) back to the client.
    """
    out = []
    for err in errors:
        parts = tuple(err.get("loc", ()))
        loc = ".".join(str(part) for part in parts)
        msg = str(err.get("msg", ""))
        out.append(
            {
                "field": error_field(parts),
                "message": msg,
                "loc": loc,
                "msg": msg,
                "type": str(err.get("type", "")),
            }
        )
    return out


def _with_fields(errors: list[dict[str, Any]]) -> list[dict[str, Any]]:
    # Errors built by hand ({"loc": "body.name", "msg": ...}) get the `field` and `message`
    # members `validation_errors` gives, so every 422 lists its errors in one shape.
    return [
        {
            "field": error_field(str(e.get("loc", "")).split(".")) if e.get("loc") else None,
            "message": str(e.get("msg", "")),
            **e,
        }
        for e in errors
    ]


def validation_problem(errors: list[dict[str, Any]]) -> JSONResponse:
    """Return the 422 problem listing ``errors`` (as produced by `validation_errors`)."""
    errors = _with_fields(errors)
    detail = "; ".join(f"{e['loc']}: {e['msg']}" if e["loc"] else e["msg"] for e in errors)
    return problem_response(
        422, detail or "invalid request", title="Validation failed", errors=errors
    )


def validation_problem_error(errors: list[dict[str, Any]]) -> ProblemError:
    """Return the 422 `ProblemError` listing ``errors``, with the body `validation_problem` has.

    For validation a view does itself (a body it parses, a form's fields): the client gets
    the same ``detail`` and ``errors`` as from a failed FastAPI validation.
    """
    errors = _with_fields(errors)
    detail = "; ".join(f"{e['loc']}: {e['msg']}" if e["loc"] else e["msg"] for e in errors)
    return ProblemError(422, detail or "invalid request", title="Validation failed", errors=errors)


async def _problem_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ProblemError)
    return problem_response(
        exc.status, exc.detail, title=exc.title, headers=exc.headers, **exc.extra
    )


async def _http_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    cause = exc.__cause__
    if isinstance(cause, ProblemError):
        # FastAPI turns any error while reading a body into "400: error parsing the body"; a
        # problem raised by our body cap (BodyLimitMiddleware) keeps its own status and text.
        return await _problem_error(request, cause)
    detail = exc.detail if isinstance(exc.detail, str) else _phrase(exc.status_code)
    if exc.status_code == 404 and detail == "Not Found":
        detail = f"no route {request.url.path}"
    return problem_response(exc.status_code, detail, headers=dict(exc.headers or {}))


async def _request_validation_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    return validation_problem(validation_errors(exc.errors()))


async def _database_unavailable(request: Request, exc: Exception) -> JSONResponse:
    # A lost connection or an exhausted SQLite busy timeout is the server's state, not a bug:
    # 503 tells clients to retry. The driver's message may name hosts, so it is only logged.
    logger.warning("database error on %s %s: %s", request.method, request.url.path, exc)
    return problem_response(
        503, "the database is unavailable; retry later", headers={"Retry-After": "2"}
    )


async def _pool_exhausted(request: Request, exc: Exception) -> JSONResponse:
    # Every connection of the pool is busy for longer than its timeout: the server is
    # saturated, not broken, and says so quickly (settings.database_pool_timeout_s).
    logger.warning("no free database connection on %s %s", request.method, request.url.path)
    return problem_response(
        503,
        "the server is busy: no database connection became free in time; retry shortly",
        headers={"Retry-After": "1"},
    )


async def _overflow(request: Request, exc: Exception) -> JSONResponse:
    # SQLite stores integers in 64 bits and its driver refuses a larger Python int (an id such
    # as 2**70 in a path or a body) before any query runs: the number cannot name a stored
    # row, so it is the request's fault. Any other overflow is a bug of ours.
    if "SQLite INTEGER" in str(exc):
        return problem_response(
            422, "a whole number in the request is outside the stored range -2**63 … 2**63-1"
        )
    return await _unexpected_error(request, exc)


async def _data_error(request: Request, exc: Exception) -> JSONResponse:
    # The database refused a value of the request that passed validation: PostgreSQL's
    # integer columns hold −2**31 … 2**31−1 (an id such as 2**31 in a path, query or body) and
    # its text cannot hold NUL. The transaction is rolled back: nothing is stored. NUL is
    # refused before storage on every backend (roadload_service.api.text), naming the field;
    # this answer is the backstop for a way in that check does not cover.
    assert isinstance(exc, DataError)
    reason = str(exc.orig)
    logger.warning(
        "database refused a value on %s %s: %s", request.method, request.url.path, reason
    )
    if getattr(exc.orig, "sqlstate", None) == "22003" or "out of range" in reason:
        return problem_response(
            422,
            "a whole number in the request (an id, a count) is outside the stored range "
            f"-{2**31} … {2**31 - 1}",
        )
    if "NUL" in reason:
        return problem_response(
            422, "text in the request contains a NUL character (U+0000), which is not stored"
        )
    return await _unexpected_error(request, exc)


async def _unexpected_error(request: Request, exc: Exception) -> JSONResponse:
    logger.exception("unhandled error on %s %s", request.method, request.url.path)
    return problem_response(500, "internal server error")


def install_problem_handlers(app: FastAPI) -> None:
    """Register the handlers rendering every error of ``app`` as problem+json."""
    app.add_exception_handler(ProblemError, _problem_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(RequestValidationError, _request_validation_error)
    app.add_exception_handler(OperationalError, _database_unavailable)
    # No free connection in the pool within its timeout: the server is saturated, not broken.
    app.add_exception_handler(PoolTimeoutError, _pool_exhausted)
    app.add_exception_handler(OverflowError, _overflow)
    app.add_exception_handler(DataError, _data_error)
    app.add_exception_handler(Exception, _unexpected_error)
