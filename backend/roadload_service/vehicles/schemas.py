"""Request and response bodies of the vehicle endpoints.

Parameters use the keys and units of ``vehicle.json``: ``sprung_mass_kg`` by payload
(``"0%"``, ``"50%"``, ``"100%"``), ``unsprung_mass_kg``, ``suspension_stiffness_n_per_m``,
``suspension_damping_ns_per_m``, ``tyre_stiffness_n_per_m``. `roadload.Vehicle.from_dict`
validates them, so the API accepts exactly what the CLI does.
"""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, ConfigDict, Field

from roadload_service.api.text import NulFreeModel

_NAME = Field(min_length=1, max_length=128)


class VehicleCreate(NulFreeModel):
    """A new vehicle: a `name` and the ``vehicle.json`` parameters."""

    # The parameters are validated by roadload itself (its messages reach the client).
    model_config = ConfigDict(extra="allow")

    name: str = _NAME
    sprung_mass_kg: dict[str, float] = Field(description='By payload "0%", "50%", "100%", kg.')
    unsprung_mass_kg: float
    suspension_stiffness_n_per_m: float
    suspension_damping_ns_per_m: float
    tyre_stiffness_n_per_m: float


class VehiclePatch(NulFreeModel):
    """Changes to a vehicle; omitted parameters stay. `sprung_mass_kg` is replaced whole."""

    model_config = ConfigDict(extra="allow")

    name: str | None = Field(default=None, min_length=1, max_length=128)
    sprung_mass_kg: dict[str, float] | None = None
    unsprung_mass_kg: float | None = None
    suspension_stiffness_n_per_m: float | None = None
    suspension_damping_ns_per_m: float | None = None
    tyre_stiffness_n_per_m: float | None = None


class VehicleOut(BaseModel):
    """A vehicle: its ``vehicle.json`` parameters and who owns it (None: shared)."""

    id: int
    name: str
    owner_id: int | None
    owner_name: str | None = Field(description="The owner's user name; null when shared.")
    shared: bool
    sprung_mass_kg: dict[str, float]
    unsprung_mass_kg: float
    suspension_stiffness_n_per_m: float
    suspension_damping_ns_per_m: float
    tyre_stiffness_n_per_m: float
    created_at: datetime
    updated_at: datetime


class VehicleList(BaseModel):
    """A page of vehicles."""

    items: list[VehicleOut]
    total: int
    limit: int
    offset: int
