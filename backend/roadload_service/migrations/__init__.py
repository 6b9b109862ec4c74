"""Alembic migrations of the service database, packaged so an installed roadload can migrate.

`upgrade` and `downgrade` are what ``roadload db upgrade`` calls; Alembic is configured in code
(no alembic.ini), from the service `Settings`.
"""

from __future__ import annotations

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory

from roadload_service.db import create_db_engine
from roadload_service.settings import Settings

SCRIPT_LOCATION = "roadload_service:migrations"


def alembic_config(settings: Settings) -> Config:
    """Return an Alembic configuration for ``settings``'s database.

    The settings object travels in ``config.attributes`` to ``env.py``, which builds the engine
    with `roadload_service.db.create_db_engine` (so SQLite gets its pragmas there too).
    """
    config = Config()
    config.set_main_option("script_location", SCRIPT_LOCATION)
    config.attributes["settings"] = settings
    return config


def upgrade(settings: Settings, revision: str = "head") -> None:
    """Migrate the database of ``settings`` up to ``revision`` (default: the latest)."""
    command.upgrade(alembic_config(settings), revision)


def downgrade(settings: Settings, revision: str) -> None:
    """Migrate the database of ``settings`` down to ``revision`` (``"base"``: empty)."""
    command.downgrade(alembic_config(settings), revision)


def current_revision(settings: Settings) -> str | None:
    """Return the revision the database is at, or None if it was never migrated."""
    engine = create_db_engine(settings)
    try:
        with engine.connect() as conn:
            return MigrationContext.configure(conn).get_current_revision()
    finally:
        engine.dispose()


def head_revision() -> str | None:
    """Return the latest revision this package ships."""
    script = ScriptDirectory.from_config(alembic_config(Settings()))
    return script.get_current_head()
