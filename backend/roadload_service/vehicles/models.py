"""The vehicles table."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import ForeignKey, Index, String, UniqueConstraint, text
from sqlalchemy.orm import Mapped, mapped_column

from roadload import Vehicle as CoreVehicle
from roadload_service.auth.models import username_of
from roadload_service.db import Base, IdPrimaryKey, utcnow


class Vehicle(IdPrimaryKey, Base):
    """A vehicle as in ``vehicle.json``; payload changes only the sprung mass.

    ``owner_id`` NULL marks a shared vehicle (the seeded default). Names are unique per owner,
    and among shared vehicles through a partial index, since a plain unique constraint treats
    NULL owners as all different.
    """

    __tablename__ = "vehicles"
    __table_args__ = (
        UniqueConstraint("owner_id", "name"),
        Index(
            "uq_vehicles_shared_name",
            "name",
            unique=True,
            sqlite_where=text("owner_id IS NULL"),
            postgresql_where=text("owner_id IS NULL"),
        ),
    )

    name: Mapped[str] = mapped_column(String(128))
    owner_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"))
    owner_name: Mapped[str | None] = username_of(owner_id)
    sprung_mass_0_kg: Mapped[float]
    sprung_mass_50_kg: Mapped[float]
    sprung_mass_100_kg: Mapped[float]
    unsprung_mass_kg: Mapped[float]
    suspension_stiffness_n_per_m: Mapped[float]
    suspension_damping_ns_per_m: Mapped[float]
    tyre_stiffness_n_per_m: Mapped[float]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow, onupdate=utcnow)

    def to_core(self) -> CoreVehicle:
        """Return the `roadload.Vehicle` these columns describe (validated by it)."""
        return CoreVehicle.from_dict(self.to_dict())

    def to_dict(self) -> dict[str, Any]:
        """Return the ``vehicle.json`` content."""
        return {
            "sprung_mass_kg": {
                "0%": self.sprung_mass_0_kg,
                "50%": self.sprung_mass_50_kg,
                "100%": self.sprung_mass_100_kg,
            },
            "unsprung_mass_kg": self.unsprung_mass_kg,
            "suspension_stiffness_n_per_m": self.suspension_stiffness_n_per_m,
            "suspension_damping_ns_per_m": self.suspension_damping_ns_per_m,
            "tyre_stiffness_n_per_m": self.tyre_stiffness_n_per_m,
        }

    @classmethod
    def from_core(cls, vehicle: CoreVehicle, *, name: str, owner_id: int | None) -> Vehicle:
        """Return a new row holding ``vehicle``'s parameters."""
        masses = vehicle.sprung_mass_kg
        return cls(
            name=name,
            owner_id=owner_id,
            sprung_mass_0_kg=masses["0%"],
            sprung_mass_50_kg=masses["50%"],
            sprung_mass_100_kg=masses["100%"],
            unsprung_mass_kg=vehicle.unsprung_mass_kg,
            suspension_stiffness_n_per_m=vehicle.suspension_stiffness_n_per_m,
            suspension_damping_ns_per_m=vehicle.suspension_damping_ns_per_m,
            tyre_stiffness_n_per_m=vehicle.tyre_stiffness_n_per_m,
        )
