"""Alembic environment: migrate the database named by the service settings."""

from __future__ import annotations

from alembic import context

from roadload_service.db import create_db_engine
from roadload_service.models import metadata
from roadload_service.settings import Settings, get_settings

config = context.config


def _settings() -> Settings:
    given = config.attributes.get("settings")
    return given if isinstance(given, Settings) else get_settings()


def run_migrations_offline() -> None:
    """Emit the SQL to stdout instead of executing it (``alembic upgrade --sql``)."""
    settings = _settings()
    context.configure(
        url=settings.database_url,
        target_metadata=metadata,
        literal_binds=True,
        render_as_batch=settings.database_url.startswith("sqlite"),
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    """Run the migrations on a live connection."""
    engine = create_db_engine(_settings())
    try:
        with engine.connect() as connection:
            context.configure(
                connection=connection,
                target_metadata=metadata,
                # SQLite alters tables by copying them; batch mode does that for later revisions.
                render_as_batch=connection.dialect.name == "sqlite",
                compare_type=True,
            )
            with context.begin_transaction():
                context.run_migrations()
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
