"""Migrations upgrade and downgrade on SQLite, MariaDB and PostgreSQL, and match the models."""

from __future__ import annotations

from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import insert, select

from fleetbid.service.db.models import Base, ServiceState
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
    "api_token",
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
        assert current_revision(engine) == "0002"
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


def test_migrations__0002_adds_and_drops_only_the_token_table(db_url: str) -> None:
    engine = make_engine(db_url)
    try:
        upgrade(engine, "0001")
        assert "api_token" not in table_names(engine)
        with engine.begin() as conn:
            conn.execute(insert(ServiceState).values(key="epoch", value="1.5"))
        upgrade(engine)
        assert current_revision(engine) == "0002" and "api_token" in table_names(engine)
        downgrade(engine, "0001")
        assert table_names(engine) == [t for t in TABLES if t != "api_token"]
        with engine.connect() as conn:
            assert conn.execute(select(ServiceState.value)).scalar() == "1.5"
    finally:
        engine.dispose()
