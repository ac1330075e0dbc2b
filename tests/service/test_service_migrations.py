"""Migrations upgrade and downgrade on SQLite, MariaDB and PostgreSQL, and match the models."""

from __future__ import annotations

from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import Engine, insert, select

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
    "audit",
    "basket",
    "bid",
    "event",
    "layout",
    "part",
    "service_lease",
    "service_state",
    "task",
]
HEAD = "0005"
NEW_IN_0003 = ("audit", "service_lease")
NEW_IN_0004 = ("layout",)


def insert_old_robot(engine: Engine) -> None:
    """A robot row of a database at revision 0003 or later, ``old-1``."""
    from sqlalchemy import text

    with engine.begin() as conn:
        conn.execute(
            text(
                "INSERT INTO amr (id, name, ability, x, y, battery, distance, status, bidder,"
                " paused, registered_at, last_seen, transport) VALUES ('old-1', 'old-1', 1,"
                " 0, 0, 1, 0, 'idle', 'server', false, 1.0, 1.0, 'zmq')"
            )
        )


def test_migrations__upgrade_matches_models_and_downgrade_empties(db_url: str) -> None:
    engine = make_engine(db_url)
    try:
        upgrade(engine)
        assert current_revision(engine) == HEAD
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
        upgrade(engine, "0002")
        assert current_revision(engine) == "0002" and "api_token" in table_names(engine)
        downgrade(engine, "0001")
        assert table_names(engine) == [
            t for t in TABLES if t not in ("api_token", *NEW_IN_0003, *NEW_IN_0004)
        ]
        with engine.connect() as conn:
            assert conn.execute(select(ServiceState.value)).scalar() == "1.5"
    finally:
        engine.dispose()


def test_migrations__0003_keeps_robots_and_tokens_and_marks_them_zmq(db_url: str) -> None:
    """Robots registered before 0003 get the ZeroMQ transport, tokens no expiry; a downgrade
    drops only what 0003 added."""
    from sqlalchemy import text

    engine = make_engine(db_url)
    try:
        upgrade(engine, "0002")
        with engine.begin() as conn:
            conn.execute(
                text(
                    "INSERT INTO amr (id, name, ability, x, y, battery, distance, status, bidder,"
                    " paused, registered_at, last_seen) VALUES ('old-1', 'old-1', 1, 0, 0, 1, 0,"
                    " 'idle', 'server', false, 1.0, 1.0)"
                )
            )
            conn.execute(
                text(
                    "INSERT INTO api_token (name, role, hash, hint, created_at) VALUES"
                    " ('ops', 'operator', 'h1', 'fb_x', 1.0)"
                )
            )
        upgrade(engine)
        assert current_revision(engine) == HEAD
        with engine.connect() as conn:
            assert conn.execute(text("SELECT transport FROM amr")).scalar() == "zmq"
            assert conn.execute(text("SELECT expires_at FROM api_token")).first() == (None,)
        downgrade(engine, "0002")
        assert table_names(engine) == [t for t in TABLES if t not in (*NEW_IN_0003, *NEW_IN_0004)]
        with engine.connect() as conn:
            assert conn.execute(text("SELECT id FROM amr")).scalar() == "old-1"
            assert conn.execute(text("SELECT name FROM api_token")).scalar() == "ops"
    finally:
        engine.dispose()


def test_migrations__0004_keeps_robots_adds_their_place_and_stores_large_layouts(
    db_url: str,
) -> None:
    """0004: robots of before stand nowhere on a layout (NULL node); a layout of several hundred
    kilobytes is stored whole (LONGTEXT on MariaDB); a downgrade drops only what 0004 added."""
    from sqlalchemy import inspect, text

    engine = make_engine(db_url)
    try:
        upgrade(engine, "0003")
        insert_old_robot(engine)
        upgrade(engine)
        assert current_revision(engine) == HEAD
        data = '{"nodes": [' + ",".join(f'{{"id": "n{i}"}}' for i in range(30000)) + "]}"
        assert len(data) > 300_000
        with engine.begin() as conn:
            assert conn.execute(text("SELECT node, next_node, progress FROM amr")).first() == (
                None,
                None,
                None,
            )
            conn.execute(
                text(
                    "INSERT INTO layout (version, map_id, source, data, loaded_at)"
                    " VALUES (1, 'hall', 'hall.json', :data, 2.0)"
                ),
                {"data": data},
            )
        with engine.connect() as conn:
            assert conn.execute(text("SELECT data FROM layout")).scalar() == data
        downgrade(engine, "0003")
        assert "layout" not in table_names(engine)
        assert "node" not in {c["name"] for c in inspect(engine).get_columns("amr")}
        assert "start_node" not in {c["name"] for c in inspect(engine).get_columns("task")}
        with engine.connect() as conn:
            assert conn.execute(text("SELECT id FROM amr")).scalar() == "old-1"
    finally:
        engine.dispose()


def test_migrations__0005_keeps_robots_at_the_fleets_speed_and_downgrades(db_url: str) -> None:
    """0005: a robot of before has no speed of its own (NULL: the fleet's speed); a downgrade
    drops the column and keeps the robot."""
    from sqlalchemy import inspect, text

    engine = make_engine(db_url)
    try:
        upgrade(engine, "0004")
        insert_old_robot(engine)
        upgrade(engine)
        assert current_revision(engine) == HEAD
        with engine.begin() as conn:
            assert conn.execute(text("SELECT speed FROM amr")).scalar() is None
            conn.execute(text("UPDATE amr SET speed = 1.25"))
        with engine.connect() as conn:
            assert conn.execute(text("SELECT speed FROM amr")).scalar() == 1.25
        downgrade(engine, "0004")
        assert "speed" not in {c["name"] for c in inspect(engine).get_columns("amr")}
        with engine.connect() as conn:
            assert conn.execute(text("SELECT id FROM amr")).scalar() == "old-1"
    finally:
        engine.dispose()
