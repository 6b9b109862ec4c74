"""Vehicles: creation, change and removal, validated by `roadload.Vehicle`, audited."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from roadload import DEFAULT_VEHICLE
from roadload import Vehicle as CoreVehicle
from roadload_service.audit.service import record
from roadload_service.vehicles.models import Vehicle


class NotFoundError(LookupError):
    """The vehicle does not exist."""


class NameTakenError(RuntimeError):
    """The owner already has a vehicle of that name."""


class InvalidVehicleError(ValueError):
    """Parameters `roadload.Vehicle` refuses (the message is roadload's)."""


def _core(params: Mapping[str, Any]) -> CoreVehicle:
    try:
        return CoreVehicle.from_dict(params)
    except (ValueError, TypeError, KeyError) as exc:
        raise InvalidVehicleError(str(exc)) from exc


def visible_to(vehicle: Vehicle, user_id: int, *, admin: bool = False) -> bool:
    """Whether ``user_id`` may see ``vehicle``: a shared one, their own, or any for an admin.

    The rule of campaign and estimation creation (another user's private vehicle does not
    exist for them), so a list never offers a vehicle a submission would refuse.
    """
    return admin or vehicle.owner_id is None or vehicle.owner_id == user_id


def list_vehicles(
    session: Session,
    *,
    owner_id: int | None,
    limit: int,
    offset: int,
    viewer_id: int | None = None,
    admin: bool = False,
) -> tuple[list[Vehicle], int]:
    """Return a page of vehicles ordered by id, and their number.

    Parameters
    ----------
    owner_id : int or None
        Only this owner's vehicles.
    viewer_id : int or None
        Who asks: without ``owner_id`` the page holds the shared vehicles and theirs, the
        vehicles they can submit with; another owner's private ones are listed to an admin
        only, and only when asked for by ``owner_id``. None: every vehicle (internal use).
    admin : bool
        Whether the viewer is an admin.
    """
    query = select(Vehicle)
    if owner_id is not None:
        query = query.where(Vehicle.owner_id == owner_id)
    if viewer_id is not None and not (admin and owner_id is not None):
        query = query.where((Vehicle.owner_id.is_(None)) | (Vehicle.owner_id == viewer_id))
    total = session.scalar(select(func.count()).select_from(query.subquery())) or 0
    rows = session.scalars(query.order_by(Vehicle.id).limit(limit).offset(offset))
    return list(rows), total


def get_vehicle(
    session: Session, vehicle_id: int, *, viewer_id: int | None = None, admin: bool = False
) -> Vehicle:
    """Return vehicle ``vehicle_id``; raise `NotFoundError` if missing or hidden.

    Hidden: not `visible_to` ``viewer_id`` (None: no check), as campaign creation reports it.
    """
    vehicle = session.get(Vehicle, vehicle_id)
    if vehicle is None or (
        viewer_id is not None and not visible_to(vehicle, viewer_id, admin=admin)
    ):
        raise NotFoundError(f"no vehicle {vehicle_id}")
    return vehicle


def core_vehicle(
    session: Session,
    vehicle_id: int | None,
    owner_id: int,
    *,
    missing: Callable[[str], Exception] = NotFoundError,
    invalid: Callable[[str], Exception] = InvalidVehicleError,
) -> CoreVehicle:
    """Return the `roadload.Vehicle` a job of ``owner_id`` runs with (campaigns, estimations).

    None gives roadload's default vehicle; another user's private vehicle is reported as
    missing, not as forbidden: its existence is not the caller's business.

    Raises
    ------
    Exception
        ``missing(message)`` when no such vehicle is visible to ``owner_id`` (default
        `NotFoundError`), ``invalid(message)`` when `roadload.Vehicle` refuses its stored
        parameters (default `InvalidVehicleError`): each job kind raises its own errors.
    """
    if vehicle_id is None:
        return DEFAULT_VEHICLE
    try:
        row = get_vehicle(session, vehicle_id, viewer_id=owner_id)
    except NotFoundError as exc:
        raise missing(str(exc)) from None
    try:
        return row.to_core()
    except ValueError as exc:
        raise invalid(f"vehicle {vehicle_id}: {exc}") from None


def _flush_named(session: Session, vehicle: Vehicle) -> None:
    try:
        with session.begin_nested():
            session.add(vehicle)
    except IntegrityError as exc:
        raise NameTakenError(f"a vehicle named {vehicle.name!r} exists for this owner") from exc


def create_vehicle(
    session: Session, *, name: str, params: Mapping[str, Any], owner_id: int
) -> Vehicle:
    """Validate ``params`` (``vehicle.json`` keys) and store a vehicle owned by ``owner_id``.

    Raises
    ------
    InvalidVehicleError
        If roadload refuses the parameters.
    NameTakenError
        If the owner has a vehicle of that name.
    """
    vehicle = Vehicle.from_core(_core(params), name=name, owner_id=owner_id)
    _flush_named(session, vehicle)
    record(session, owner_id, "vehicle.create", vehicle.id, name=name)
    session.commit()
    return vehicle


def update_vehicle(
    session: Session,
    vehicle: Vehicle,
    *,
    name: str | None,
    params: Mapping[str, Any],
    actor_id: int,
) -> Vehicle:
    """Merge ``params`` into the vehicle's parameters, validate the result, and commit.

    Raises
    ------
    InvalidVehicleError, NameTakenError
        As for `create_vehicle`; nothing is changed then.
    """
    merged = {**vehicle.to_dict(), **params}
    core = _core(merged)
    fresh = Vehicle.from_core(core, name=name or vehicle.name, owner_id=vehicle.owner_id)
    changed = {}
    for column in Vehicle.__table__.columns.keys():
        if column in {"id", "owner_id", "created_at", "updated_at"}:
            continue
        new = getattr(fresh, column)
        if getattr(vehicle, column) != new:
            changed[column] = new
            setattr(vehicle, column, new)
    if changed:
        try:
            with session.begin_nested():
                session.flush()
        except IntegrityError as exc:
            session.rollback()
            raise NameTakenError(f"a vehicle named {name!r} exists for this owner") from exc
        record(session, actor_id, "vehicle.update", vehicle.id, changes=changed)
    session.commit()
    return vehicle


def delete_vehicle(session: Session, vehicle: Vehicle, *, actor_id: int) -> None:
    """Remove the vehicle (campaigns keep their own snapshot of it) and commit."""
    record(session, actor_id, "vehicle.delete", vehicle.id, name=vehicle.name)
    session.delete(vehicle)
    session.commit()
