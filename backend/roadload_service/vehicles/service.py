"""Vehicles: creation, change and removal, validated by `roadload.Vehicle`, audited."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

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


def list_vehicles(
    session: Session, *, owner_id: int | None, limit: int, offset: int
) -> tuple[list[Vehicle], int]:
    """Return a page of vehicles (all, or one owner's), ordered by id, and their number."""
    query = select(Vehicle)
    if owner_id is not None:
        query = query.where(Vehicle.owner_id == owner_id)
    total = session.scalar(select(func.count()).select_from(query.subquery())) or 0
    rows = session.scalars(query.order_by(Vehicle.id).limit(limit).offset(offset))
    return list(rows), total


def get_vehicle(session: Session, vehicle_id: int) -> Vehicle:
    """Return vehicle ``vehicle_id``; raise `NotFoundError` if missing."""
    vehicle = session.get(Vehicle, vehicle_id)
    if vehicle is None:
        raise NotFoundError(f"no vehicle {vehicle_id}")
    return vehicle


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
    record(session, owner_id, "vehicle.create", "vehicle", vehicle.id, name=name)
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
        record(session, actor_id, "vehicle.update", "vehicle", vehicle.id, changes=changed)
    session.commit()
    return vehicle


def delete_vehicle(session: Session, vehicle: Vehicle, *, actor_id: int) -> None:
    """Remove the vehicle (campaigns keep their own snapshot of it) and commit."""
    record(session, actor_id, "vehicle.delete", "vehicle", vehicle.id, name=vehicle.name)
    session.delete(vehicle)
    session.commit()
