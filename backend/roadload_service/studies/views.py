"""Sensitivity studies under ``/api/v1/studies``: start, list, read, cancel, results, plots.

Thin views: parse, call `roadload_service.studies.service` and map its errors to problems:
not found → 404 (422 for ids named in a body), invalid input → 422, wrong state → 409. A
study's every variant meets the campaign limits (`roadload_service.campaigns.limits`), checked
before the submission takes a token of the user's bucket.
"""

from __future__ import annotations

import os
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Response
from fastapi.responses import FileResponse
from sqlalchemy.orm import Session

from roadload_service.api.deps import OwnerFilter, SessionDep, SettingsDep
from roadload_service.api.errors import ProblemError
from roadload_service.api.text import NulFreeStr
from roadload_service.auth.contexts import ReaderListing, WriterSubmission
from roadload_service.auth.deps import Reader
from roadload_service.campaigns import result_files
from roadload_service.campaigns.limits import (
    check_bootstrap_size,
    check_campaign_size,
    check_profile_size,
    check_submission,
)
from roadload_service.campaigns.schemas import Figure
from roadload_service.jobs.http import JobRoutes, accepted, add_job_routes, kind_errors
from roadload_service.jobs.models import JobStatus
from roadload_service.settings import Settings
from roadload_service.studies import plots, service
from roadload_service.studies.schemas import StudyCreate, StudyList, StudyOut

router = APIRouter(prefix="/studies", tags=["studies"])

Criterion = Annotated[
    NulFreeStr | None, Query(max_length=64, description="Default: the study's first criterion.")
]

_service_errors = kind_errors(
    service.StudyNotFoundError, service.StudyInputError, "Invalid study input"
)


def _out(session: Session, study_id: int) -> StudyOut:
    with _service_errors():
        return StudyOut.model_validate(service.status_of(session, study_id))


def _check_variant_limits(settings: Settings, prepared: service.PreparedStudy) -> None:
    """Apply the campaign size limits to every variant; the problem names the variant."""
    for variant, values in zip(prepared.plan.variants, prepared.variant_settings, strict=True):
        try:
            check_campaign_size(settings, values)
            check_profile_size(settings, values)
            # Resolved settings name their population size: no default needed.
            check_bootstrap_size(settings, values, None)
        except ProblemError as exc:
            what = "the baseline" if variant.factor is None else f"variant {variant.label}"
            raise ProblemError(
                exc.status,
                f"{what}: {exc.detail}",
                title=exc.title,
                headers=exc.headers,
                **exc.extra,
            ) from None


@router.post(
    "",
    status_code=202,
    response_model=StudyOut,
    summary="Start a sensitivity study (engineer): a baseline and one-at-a-time factors.",
)
def create_study(body: StudyCreate, sub: WriterSubmission) -> Response:
    """Validate, plan, store and enqueue a study; 202 with its status and ``Location``.

    Every variant is a campaign with the baseline's seed; each meets the campaign limits of
    the service, and a study has at most ``ROADLOAD_MAX_STUDY_VARIANTS`` variants.
    """
    session, settings = sub.session, sub.settings
    # Rows named in the body that do not exist are a bad body (422), not a missing URL.
    with _service_errors(not_found_status=422):
        prepared = service.prepare_study(
            session,
            settings,
            owner_id=sub.user_id,
            settings_overrides=body.settings_overrides(),
            **body.study_fields(),
        )
    _check_variant_limits(settings, prepared)
    # Rate and active jobs (and the baseline's sizes, checked above already).
    check_submission(sub.request, session, settings, sub.user_id, prepared.variant_settings[0])
    with _service_errors(not_found_status=422):
        study = service.create_study(
            session, settings, prepared, owner_id=sub.user_id, name=body.name
        )
    return accepted(sub, _out(session, study.id), "get_study", study_id=study.id)


@router.get("", response_model=StudyList, summary="List studies, newest first.")
def list_studies(
    listing: ReaderListing,
    status: Annotated[JobStatus | None, Query()] = None,
    region: Annotated[NulFreeStr | None, Query(max_length=64, description="Region name.")] = None,
    owner: OwnerFilter = None,
) -> dict[str, Any]:
    """Return a page of studies matching the filters."""
    with _service_errors():
        return listing.answer(
            service.list_studies,
            StudyOut.model_validate,
            status=status.value if status is not None else None,
            region=region,
            owner_id=owner,
        )


add_job_routes(
    router,
    JobRoutes(
        noun="study",
        path="/{study_id}",
        out_model=StudyOut,
        out=_out,
        owner_of=lambda session, study_id: service.get_study(session, study_id).owner_id,
        cancel=service.cancel_study,
        errors=_service_errors,
        get_summary="A study: inputs, plan, status, progress over all variants and ETA.",
        delete=service.delete_study,
        delete_doc="Delete the study, its job, its chunks and every variant's result.",
    ),
)


@router.get(
    "/{study_id}/results",
    summary="The study's study.json, as `roadload study run` writes it (409 until done).",
    responses={200: {"content": {"application/json": {}}}},
)
def get_results(
    study_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> Response:
    """Return the stored document unchanged."""
    with _service_errors():
        content = service.study_bytes(session, settings, service.get_study(session, study_id))
    return Response(content, media_type="application/json")


@router.get(
    "/{study_id}/variants/{index}/results",
    summary="One variant's result.json (0: the baseline), a campaign's result (409 until done).",
    responses={200: {"content": {"application/json": {}}}},
)
def get_variant_results(
    study_id: int,
    index: int,
    principal: Reader,
    session: SessionDep,
    settings: SettingsDep,
) -> Response:
    """Return the variant's result.json as stored (its float64 values as written)."""
    with _service_errors():
        study = service.get_study(session, study_id)
        path = service.variant_path(session, settings, study, index)
    return Response(path.read_bytes(), media_type="application/json")


VariantSidecar = Literal["result.json.customers.bin", "result.json.spectra.bin"]


@router.get(
    "/{study_id}/variants/{index}/{sidecar}",
    summary="A variant result's binary sidecar: its per-customer arrays (above 100 000 "
    "customers) or its range spectra; 404 when the result has no such file.",
    response_class=FileResponse,
    responses={200: {"content": {"application/octet-stream": {}}}},
)
def get_variant_sidecar(
    study_id: int,
    index: int,
    sidecar: VariantSidecar,
    principal: Reader,
    session: SessionDep,
    settings: SettingsDep,
) -> FileResponse:
    """Stream the sidecar as stored, to be saved beside the variant's result.json.

    result.json names its sidecars (``customer_arrays``, ``spectra``) with their sizes and
    SHA-256; `roadload.CampaignResult.load` reads the files together, and ``roadload
    schedule`` needs the spectra.
    """
    with _service_errors():
        study = service.get_study(session, study_id)
        path = service.variant_path(session, settings, study, index).with_name(sidecar)
        if not path.is_file():
            raise service.StudyNotFoundError(
                f"study {study_id}: the result of variant {index} has no {sidecar}"
                + (" (its customers are inline in result.json)" if "customers" in sidecar else "")
            )
    return FileResponse(
        path,
        media_type="application/octet-stream",
        filename=f"study{study_id}_variant{index}_{sidecar}",
    )


def _criterion(doc: dict[str, Any], criterion: str | None) -> str:
    criteria = [str(c) for c in doc["criteria"]]
    if criterion is None:
        return criteria[0]
    if criterion not in criteria:
        raise service.StudyInputError(
            f"criterion: the study has no criterion {criterion!r} (it has {', '.join(criteria)})"
        )
    return criterion


@router.get(
    "/{study_id}/plots/tornado",
    response_model=Figure,
    summary="Tornado: each factor level's design-quantile ratio to the baseline (log bars).",
)
def plot_tornado(
    study_id: int,
    principal: Reader,
    session: SessionDep,
    settings: SettingsDep,
    criterion: Criterion = None,
) -> dict[str, Any]:
    """Return the Plotly figure of the study's ratios, sorted by effect."""
    with _service_errors():
        doc = service.study_document(session, settings, service.get_study(session, study_id))
        name = _criterion(doc, criterion)
    return plots.tornado_figure(doc, name)


@router.get(
    "/{study_id}/plots/quantile",
    response_model=Figure,
    summary="Population quantile curves of the baseline and every variant, overlaid.",
)
def plot_quantile(
    study_id: int,
    principal: Reader,
    session: SessionDep,
    settings: SettingsDep,
    criterion: Criterion = None,
) -> dict[str, Any]:
    """Return the Plotly figure of every variant's virtual customers."""
    with _service_errors():
        study = service.get_study(session, study_id)
        name = _criterion(service.study_document(session, settings, study), criterion)
        curves = []
        for variant in study.plan["variants"]:
            path = service.variant_path(session, settings, study, int(variant["index"]))
            stat = os.stat(path)
            doc = result_files.document(path, (str(path), stat.st_mtime_ns, stat.st_size))
            curves.append((str(variant["label"]), doc))
    return plots.quantile_curves_figure(curves, name)
