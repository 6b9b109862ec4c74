"""Vehicles: engineers create and change their own; admins change any.

Everyone reads the shared vehicles and their own; another user's private vehicle is "not
found" (404), as campaign and estimation creation report it; admins read any by id, and
list another owner's with ``owner_id``.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response

from roadload_service.api.deps import PageDep, SessionDep, paginated
from roadload_service.api.errors import ProblemError
from roadload_service.auth.deps import IdempotencyDep, Principal, Reader, Writer, owned_or_admin
from roadload_service.vehicles import service
from roadload_service.vehicles.models import Vehicle
from roadload_service.vehicles.schemas import VehicleCreate, VehicleList, VehicleOut, VehiclePatch

router = APIRouter(prefix="/vehicles", tags=["vehicles"])


def vehicle_out(vehicle: Vehicle) -> VehicleOut:
    """Return the API form of a vehicle row."""
    return VehicleOut(
        id=vehicle.id,
        name=vehicle.name,
        owner_id=vehicle.owner_id,
        owner_name=vehicle.owner_name,
        shared=vehicle.owner_id is None,
        created_at=vehicle.created_at,
        updated_at=vehicle.updated_at,
        **vehicle.to_dict(),
    )


def _get(session: SessionDep, principal: Principal, vehicle_id: int) -> Vehicle:
    try:
        return service.get_vehicle(
            session, vehicle_id, viewer_id=principal.user.id, admin=principal.is_admin
        )
    except service.NotFoundError as exc:
        raise ProblemError(404, str(exc)) from exc


@router.get(
    "",
    response_model=VehicleList,
    summary="List the vehicles you can use: the shared ones and your own.",
    description=(
        "Another user's private vehicles are not listed (campaign and estimation creation "
        "refuse them too); an admin lists them with `owner_id`."
    ),
)
def list_vehicles(
    principal: Reader,
    session: SessionDep,
    page: PageDep,
    owner_id: Annotated[int | None, Query(description="Only this owner's vehicles.")] = None,
) -> dict[str, Any]:
    """Return a page of vehicles ordered by id."""
    rows, total = service.list_vehicles(
        session,
        owner_id=owner_id,
        limit=page.limit,
        offset=page.offset,
        viewer_id=principal.user.id,
        admin=principal.is_admin,
    )
    return paginated([vehicle_out(v) for v in rows], total, page)


@router.post(
    "",
    status_code=201,
    response_model=VehicleOut,
    summary="Create a vehicle you own (engineer).",
    description="Parameters as `vehicle.json`; roadload's validation message comes back as 422.",
)
def create_vehicle(
    body: VehicleCreate,
    principal: Writer,
    session: SessionDep,
    idem: IdempotencyDep,
    request: Request,
) -> Response:
    """Validate and store the vehicle; 409 if you have one of that name."""
    params = body.model_dump(exclude={"name"})
    try:
        vehicle = service.create_vehicle(
            session, name=body.name, params=params, owner_id=principal.user.id
        )
    except service.InvalidVehicleError as exc:
        raise ProblemError(422, str(exc), title="Invalid vehicle") from exc
    except service.NameTakenError as exc:
        raise ProblemError(409, str(exc)) from exc
    location = str(request.url_for("get_vehicle", vehicle_id=vehicle.id).path)
    return idem.respond(201, vehicle_out(vehicle), location)


@router.get(
    "/{vehicle_id}",
    response_model=VehicleOut,
    summary="One vehicle (404 for another user's private one, except to an admin).",
)
def get_vehicle(vehicle_id: int, principal: Reader, session: SessionDep) -> VehicleOut:
    """Return vehicle ``vehicle_id``."""
    return vehicle_out(_get(session, principal, vehicle_id))


@router.patch(
    "/{vehicle_id}",
    response_model=VehicleOut,
    summary="Change a vehicle (its owner, or an admin; the shared default: admins only).",
)
def update_vehicle(
    vehicle_id: int, body: VehiclePatch, principal: Writer, session: SessionDep
) -> VehicleOut:
    """Merge the given parameters, validate the result with roadload, and store it."""
    vehicle = _get(session, principal, vehicle_id)
    owned_or_admin(principal, vehicle.owner_id)
    params = body.model_dump(exclude={"name"}, exclude_unset=True)
    if any(value is None for value in params.values()):
        raise ProblemError(422, "parameters cannot be set to null")
    try:
        vehicle = service.update_vehicle(
            session, vehicle, name=body.name, params=params, actor_id=principal.user.id
        )
    except service.InvalidVehicleError as exc:
        raise ProblemError(422, str(exc), title="Invalid vehicle") from exc
    except service.NameTakenError as exc:
        raise ProblemError(409, str(exc)) from exc
    return vehicle_out(vehicle)


@router.delete(
    "/{vehicle_id}",
    status_code=204,
    summary="Delete a vehicle (its owner, or an admin). Campaigns keep their own copy.",
)
def delete_vehicle(vehicle_id: int, principal: Writer, session: SessionDep) -> Response:
    """Remove the vehicle."""
    vehicle = _get(session, principal, vehicle_id)
    owned_or_admin(principal, vehicle.owner_id)
    service.delete_vehicle(session, vehicle, actor_id=principal.user.id)
    return Response(status_code=204)
