"""Migrations upgrade and downgrade on SQLite, MariaDB and PostgreSQL, and match the models."""

from __future__ import annotations

from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext

from fleetbid.service.db.models import Base
from fleetbid.service.db.session import (
    current_revision,
    downgrade,
    make_engine,
    table_names,
    upgrade,
)

TABLES = [
    "alembic_version",
    "amr",
    "assignment",
    "auction_round",
    "basket",
    "bid",
    "event",
    "part",
    "service_state",
    "task",
]


def test_migrations__upgrade_matches_models_and_downgrade_empties(db_url: str) -> None:
    engine = make_engine(db_url)
    try:
        upgrade(engine)
        assert current_revision(engine) == "0001"
        assert table_names(engine) == TABLES
        with engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
        assert diff == []
        upgrade(engine)  # idempotent
        downgrade(engine, "base")
        assert current_revision(engine) is None
        assert table_names(engine) == ["alembic_version"]
        upgrade(engine)
        assert table_names(engine) == TABLES
    finally:
        engine.dispose()
