"""Databases of the tests: SQLite files, throw-away databases on the shared MariaDB and
PostgreSQL servers, and a private PostgreSQL that a test may stop.

Admin URLs: ``FLEETBID_TEST_MARIADB`` and ``FLEETBID_TEST_POSTGRES`` (defaults: the local
servers that ``scripts/ensure-services.sh`` starts); ``FLEETBID_PG_BIN`` holds ``initdb`` and
``pg_ctl``. A server that does not answer skips the test with the reason, unless
``FLEETBID_REQUIRE_SERVICES`` is set: then it fails.
"""

from __future__ import annotations

import contextlib
import os
import pwd
import shutil
import subprocess
import tempfile
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from support.common import free_port, unavailable

MARIADB_ADMIN = os.environ.get("FLEETBID_TEST_MARIADB", "mysql+pymysql://root@127.0.0.1:3306/test")
POSTGRES_ADMIN = os.environ.get(
    "FLEETBID_TEST_POSTGRES", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)
PG_BIN = Path(os.environ.get("FLEETBID_PG_BIN", "/usr/local/bin"))
KINDS = ("sqlite", "mariadb", "postgresql")


@contextmanager
def server_database(kind: str, prefix: str = "fleetbid_") -> Iterator[str]:
    """A uniquely named empty database on the shared ``kind`` server (``mariadb`` or
    ``postgresql``), dropped afterwards; the server itself is never stopped."""
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    admin = MARIADB_ADMIN if kind == "mariadb" else POSTGRES_ADMIN
    name = f"{prefix}{uuid.uuid4().hex[:12]}"
    engine = create_engine(admin, isolation_level="AUTOCOMMIT", connect_args={"connect_timeout": 3})
    try:
        with engine.connect() as conn:
            conn.execute(text(f"CREATE DATABASE {name}"))
    except Exception as exc:
        engine.dispose()
        unavailable(
            f"the {kind} server is not reachable ({str(exc).splitlines()[0][:120]})",
            "run scripts/ensure-services.sh",
        )
    try:
        yield make_url(admin).set(database=name).render_as_string(hide_password=False)
    finally:
        with engine.connect() as conn:
            drop = f"DROP DATABASE IF EXISTS {name}"
            conn.execute(text(drop + (" WITH (FORCE)" if kind == "postgresql" else "")))
        engine.dispose()


def sqlite_file(folder: Path, name: str = "fleet.db") -> str:
    return f"sqlite:///{folder / name}"


@contextmanager
def fresh_database(kind: str, folder: Path, prefix: str = "fleetbid_") -> Iterator[str]:
    """The URL of a fresh empty database of ``kind`` (one of ``KINDS``): a SQLite file in
    ``folder``, else a :func:`server_database` named with ``prefix``."""
    if kind == "sqlite":
        yield sqlite_file(folder)
    else:
        with server_database(kind, prefix) as url:
            yield url


@pytest.fixture(params=KINDS)
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """A fresh empty database on each of the three servers."""
    with fresh_database(request.param, tmp_path) as url:
        yield url


@pytest.fixture
def sqlite_url(tmp_path: Path) -> str:
    return sqlite_file(tmp_path)


class PrivatePostgres:
    """A PostgreSQL of this test alone, in a temporary folder on a free port: it may be stopped
    (``initdb`` and ``pg_ctl``; as the ``postgres`` user when run as root)."""

    def __init__(self) -> None:
        for tool in ("initdb", "pg_ctl"):
            if not (PG_BIN / tool).exists() and shutil.which(tool) is None:
                unavailable(f"PostgreSQL's {tool} is not installed (FLEETBID_PG_BIN={PG_BIN})")
        self.user: str | None = None
        if os.geteuid() == 0:  # initdb refuses root: run the server as the postgres user
            try:
                pwd.getpwnam("postgres")
            except KeyError:
                unavailable("running as root and there is no postgres user for initdb")
            self.user = "postgres"
        self.dir = Path(tempfile.mkdtemp(prefix="fleetbid-pg-"))
        if self.user:
            shutil.chown(self.dir, self.user)
        self.port = free_port()
        self.data = self.dir / "data"
        self._run("initdb", "-D", str(self.data), "-A", "trust", "-U", "postgres", "--no-sync")
        self.url = f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/postgres"

    def _tool(self, name: str) -> str:
        path = PG_BIN / name
        return str(path) if path.exists() else str(shutil.which(name))

    def _run(self, tool: str, *args: str) -> None:
        cmd = [self._tool(tool), *args]
        if self.user:
            cmd = ["runuser", "-u", self.user, "--", *cmd]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)
        if done.returncode != 0:
            raise AssertionError(f"{tool} failed: {done.stdout[-1000:]} {done.stderr[-1000:]}")

    def start(self) -> None:
        opts = f"-p {self.port} -k {self.dir} -c listen_addresses=127.0.0.1 -c fsync=off"
        self._run("pg_ctl", "-D", str(self.data), "-o", opts, "-l", str(self.dir / "log"), "-w",
                  "start")  # fmt: skip

    def stop(self) -> None:
        self._run("pg_ctl", "-D", str(self.data), "-m", "fast", "-w", "stop")

    def destroy(self) -> None:
        with contextlib.suppress(AssertionError):  # already stopped
            self.stop()
        shutil.rmtree(self.dir, ignore_errors=True)
