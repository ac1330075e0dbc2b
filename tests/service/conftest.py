"""Fixtures of the service tests: real databases, a live server on real sockets, robot processes.

- ``db_url`` is parametrised over SQLite, MariaDB and PostgreSQL. Each test gets its own,
  uniquely named database, dropped afterwards. A database server that does not answer skips
  the test with the reason, unless ``FLEETBID_REQUIRE_SERVICES`` is set: then it fails.
  Admin URLs: ``FLEETBID_TEST_MARIADB`` and ``FLEETBID_TEST_POSTGRES`` (defaults: the local
  servers that ``scripts/ensure-services.sh`` starts).
- ``live`` starts a ``Fleet`` and uvicorn in this process (a thread) on free ports, with
  short ticks and timeouts; ``spawn_robot`` starts ``fleetbid robot`` processes.
"""

from __future__ import annotations

import os
import subprocess
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

from fleetbid_testing import (  # noqa: F401 (re-exported)
    REQUIRE,
    LiveServer,
    fleetbid_cmd,
    free_port,
    wait_until,
)

MARIADB_ADMIN = os.environ.get("FLEETBID_TEST_MARIADB", "mysql+pymysql://root@127.0.0.1:3306/test")
POSTGRES_ADMIN = os.environ.get(
    "FLEETBID_TEST_POSTGRES", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)

# Fast clocks for tests: 0.05 s per cell and per step, 1 s heartbeat timeout.
CELL_S = 0.05
FAST = {
    "tick_s": 0.05,
    "bid_window_s": 0.05,
    "heartbeat_timeout_s": 1.0,
    "step_s": CELL_S,
}


def _unavailable(kind: str, exc: Exception) -> None:
    reason = f"{kind} server not reachable ({str(exc).splitlines()[0][:120]})"
    if REQUIRE:
        pytest.fail(
            f"FLEETBID_REQUIRE_SERVICES is set but the {reason}; run scripts/ensure-services.sh"
        )
    pytest.skip(reason)


def _server_db(kind: str) -> Iterator[str]:
    admin = MARIADB_ADMIN if kind == "mariadb" else POSTGRES_ADMIN
    name = f"fleetbid_{uuid.uuid4().hex[:12]}"
    args = {"connect_timeout": 3}
    engine = create_engine(admin, isolation_level="AUTOCOMMIT", connect_args=args)
    try:
        with engine.connect() as conn:
            conn.execute(text(f"CREATE DATABASE {name}"))
    except Exception as exc:
        engine.dispose()
        _unavailable(kind, exc)
    try:
        yield make_url(admin).set(database=name).render_as_string(hide_password=False)
    finally:
        with engine.connect() as conn:
            drop = f"DROP DATABASE IF EXISTS {name}"
            conn.execute(text(drop + (" WITH (FORCE)" if kind == "postgresql" else "")))
        engine.dispose()


@pytest.fixture(params=["sqlite", "mariadb", "postgresql"])
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """A fresh empty database on each of the three servers."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'fleet.db'}"
    else:
        yield from _server_db(request.param)


@pytest.fixture
def sqlite_url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'fleet.db'}"


class Live(LiveServer):
    """A server in this process on real sockets: ``client`` speaks HTTP to it."""

    def __init__(self, db: str, **overrides: Any) -> None:
        ports = {"port": 0, "command_port": 0, "task_port": 0, "bidding_port": 0}  # free ones
        super().__init__(db=db, **{**ports, **FAST, **overrides})


@pytest.fixture
def live_factory() -> Iterator[Callable[..., Live]]:
    started: list[Live] = []

    def make(db: str, **overrides: Any) -> Live:
        server = Live(db, **overrides)
        started.append(server)
        return server

    yield make
    for server in started:
        if server.thread.is_alive():
            server.stop()


@pytest.fixture
def spawn_robot(tmp_path: Path) -> Iterator[Callable[..., subprocess.Popen[bytes]]]:
    """Start ``fleetbid robot`` processes (0.05 s per cell); all are killed at teardown."""
    procs: list[subprocess.Popen[bytes]] = []

    def spawn(
        server: str,
        robot_id: str,
        ability: int = 0,
        position: tuple[int, int] = (0, 0),
        *extra: str,
    ) -> subprocess.Popen[bytes]:
        log = open(tmp_path / f"{robot_id}.log", "wb")  # noqa: SIM115 (closed with the process)
        proc = subprocess.Popen(
            [
                *fleetbid_cmd(),
                "robot",
                "--id",
                robot_id,
                "--server",
                server,
                "--ability",
                str(ability),
                "--position",
                f"{position[0]},{position[1]}",
                "--speed",
                str(1.0 / CELL_S),
                "--cell-size",
                "1.0",
                "--heartbeat",
                "0.2",
                *extra,
            ],
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        procs.append(proc)
        return proc

    yield spawn
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    for proc in procs:
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def create_random_task(
    client: httpx.Client, rng: Any, grid: tuple[int, int] = (10, 10), **fields: Any
) -> dict[str, Any]:
    """POST a task between two distinct random cells; returns the created task."""
    w, h = grid
    while True:
        start = [int(rng.integers(w)), int(rng.integers(h))]
        end = [int(rng.integers(w)), int(rng.integers(h))]
        if start != end:
            break
    r = client.post("/api/tasks", json={"start": start, "end": end, **fields})
    assert r.status_code == 201, r.text
    return dict(r.json())
