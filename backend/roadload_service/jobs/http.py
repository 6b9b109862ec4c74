"""What the HTTP views of every job kind share: errors → problems, the 202 answer, the routes.

A job kind's views (campaigns, estimations; next: studies, schedules) differ in their bodies
and their read sides, not in how a submission is answered, how the kind's service errors
read over HTTP, or how one job of the kind is read, cancelled and deleted. This module knows
only the HTTP layer, who is asking (`roadload_service.auth.deps`, `.auth.contexts`), the job
protocol's own errors and the audit log (every cancel and delete is written to it as
``<noun>.cancel`` / ``<noun>.delete``): it imports no domain package, and each kind passes its
error classes and service calls in.
"""

# No ``from __future__ import annotations``: `add_job_routes` builds its endpoints in a
# closure, and FastAPI reads their parameter annotations as objects (strings would be looked
# up in this module's globals, where the kind's path parameter is not).
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass
from functools import partial
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Path, Response
from pydantic import BaseModel
from sqlalchemy.orm import Session

from roadload_service.api.deps import SessionDep, SettingsDep
from roadload_service.api.errors import ProblemError
from roadload_service.audit.service import record
from roadload_service.auth.contexts import Submission
from roadload_service.auth.deps import Reader, Writer, owned_or_admin
from roadload_service.jobs.service import JobStateError
from roadload_service.settings import Settings


@contextmanager
def service_errors(
    not_found: type[Exception],
    invalid: type[Exception],
    invalid_title: str,
    *,
    not_found_status: int = 404,
) -> Iterator[None]:
    """Map a job kind's service errors to problems: missing 404, invalid 422, wrong state 409.

    Parameters
    ----------
    not_found, invalid : exception classes
        The kind's "no such row" and "invalid input" errors.
    invalid_title : str
        The title of the 422 problem (e.g. "Invalid campaign input").
    not_found_status : int, optional
        422 where the missing row is named in the request's body, not its URL.

    Raises
    ------
    ProblemError
        In place of the service's error; `JobStateError` (every kind's state errors derive
        from it) is a 409.
    """
    try:
        yield
    except not_found as exc:
        raise ProblemError(not_found_status, str(exc)) from None
    except invalid as exc:
        # An input error naming its fields (`JobInputError.errors`) lists them as errors[].
        pairs = getattr(exc, "errors", None)
        if not isinstance(pairs, tuple) or not pairs:  # not a JobInputError's (field, text)s
            pairs = ((getattr(exc, "field", None), str(exc)),)
        errors = [{"field": name, "message": text} for name, text in pairs]
        raise ProblemError(422, str(exc), title=invalid_title, errors=errors) from None
    except JobStateError as exc:
        raise ProblemError(409, str(exc)) from None


ErrorsFactory = Callable[..., AbstractContextManager[None]]
"""A kind's `service_errors`, classes bound: ``errors()`` or ``errors(not_found_status=422)``."""


def kind_errors(
    not_found: type[Exception], invalid: type[Exception], invalid_title: str
) -> ErrorsFactory:
    """Bind `service_errors` to one kind's error classes and 422 title."""
    return partial(service_errors, not_found, invalid, invalid_title)


@dataclass(frozen=True)
class OwnedJob:
    """A job its owner (or an admin) acts on, with the request's session and settings."""

    job_id: int
    session: Session
    settings: Settings
    actor_id: int


@dataclass(frozen=True)
class JobRoutes:
    """How one job of a kind is read, cancelled and deleted over HTTP: `add_job_routes`' input.

    Attributes
    ----------
    noun : str
        The kind's name, e.g. "campaign": the routes are ``get_<noun>``, ``cancel_<noun>`` and
        ``delete_<noun>``, the path parameter ``<noun>_id``.
    path : str
        One job's path on the kind's router, ending with ``{<noun>_id}``.
    out_model : type[pydantic.BaseModel]
        The status body of one job (``GET`` and the cancel answer).
    out : callable
        ``out(session, job_id)``: that body; raises the kind's not-found error.
    owner_of : callable
        ``owner_of(session, job_id)``: the job's owner id; raises the kind's not-found error.
    cancel : callable
        ``cancel(session, settings, job_id)``: ask the job to stop; raises its state error.
    errors : callable
        The kind's bound `service_errors` (`kind_errors`).
    get_summary : str
        OpenAPI summary of ``GET``: what a job's status body holds (the other routes'
        summaries and the descriptions but ``delete_doc`` say the same of every kind).
    delete : callable, optional
        ``delete(session, settings, job_id)``: remove a finished job and what it made (a state
        error while it is active). None: the kind's jobs are not deleted over HTTP.
    delete_doc : str, optional
        The description of ``DELETE``: what goes with the job.
    """

    noun: str
    path: str
    out_model: type[BaseModel]
    out: Callable[[Session, int], BaseModel]
    owner_of: Callable[[Session, int], int | None]
    cancel: Callable[[Session, Settings, int], object]
    errors: ErrorsFactory
    get_summary: str
    delete: Callable[[Session, Settings, int], object] | None = None
    delete_doc: str = ""


def add_job_routes(router: APIRouter, kind: JobRoutes) -> None:
    """Declare ``GET <path>``, ``DELETE <path>`` and ``POST <path>/cancel`` of a job kind.

    Deleting and cancelling are for the job's owner or an admin (403 otherwise); 404 for a
    missing job, 409 for an active one (delete) or a finished one (cancel). ``GET`` and cancel
    answer the job's status body, delete 204. ``DELETE`` only where the kind has ``delete``.
    """
    noun, id_param = kind.noun, f"{kind.noun}_id"
    a_noun = f"{'an' if noun[0] in 'aeiou' else 'a'} {noun}"
    # The id is read from the kind's own path parameter (alias), so the OpenAPI document and
    # ``url_for("get_<noun>", <noun>_id=...)`` name it as the kind's views always have.
    job_id_type = Annotated[int, Path(alias=id_param)]

    def get_job(job_id: job_id_type, principal: Reader, session: SessionDep) -> Any:
        return kind.out(session, job_id)

    def owned_job(
        job_id: job_id_type, principal: Writer, session: SessionDep, settings: SettingsDep
    ) -> OwnedJob:
        # Inside the kind's errors: a missing job is its 404 before the owner is checked.
        with kind.errors():
            owned_or_admin(principal, kind.owner_of(session, job_id))
        return OwnedJob(job_id, session, settings, principal.user.id)

    owned_job_dep = Annotated[OwnedJob, Depends(owned_job)]

    def cancel_job(job: owned_job_dep) -> Any:
        # Added before the change, so it commits with it; a refused cancel rolls it back.
        record(job.session, job.actor_id, f"{noun}.cancel", job.job_id)
        with kind.errors():
            kind.cancel(job.session, job.settings, job.job_id)
        return kind.out(job.session, job.job_id)

    router.add_api_route(
        kind.path,
        get_job,
        methods=["GET"],
        name=f"get_{noun}",
        response_model=kind.out_model,
        summary=kind.get_summary,
        description=f"Return {noun} ``{id_param}``.",
    )
    if kind.delete is not None:
        remove = kind.delete

        def delete_job(job: owned_job_dep) -> Response:
            record(job.session, job.actor_id, f"{noun}.delete", job.job_id)
            with kind.errors():
                remove(job.session, job.settings, job.job_id)
            return Response(status_code=204)

        router.add_api_route(
            kind.path,
            delete_job,
            methods=["DELETE"],
            name=f"delete_{noun}",
            status_code=204,
            summary=f"Delete a finished {noun} and its files (owner or admin; 409 while active).",
            description=kind.delete_doc,
        )
    router.add_api_route(
        f"{kind.path}/cancel",
        cancel_job,
        methods=["POST"],
        name=f"cancel_{noun}",
        response_model=kind.out_model,
        summary=f"Ask a queued or running {noun} to stop (owner or admin; 409 when finished).",
        description=f"Set the cooperative cancel flag; {a_noun} no worker started is cancelled "
        "at once.",
    )


def accepted(sub: Submission, out: BaseModel, route: str, **params: int) -> Response:
    """Answer a job submission: 202 with the job's status and ``Location`` of route ``route``."""
    return sub.respond(202, out, route, **params)
