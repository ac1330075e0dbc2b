"""Helpers of the fault tests (issue 8): server and robot processes, a private PostgreSQL, the
invariant check on the database.

Shared servers stay up: a test that stops a database starts its own PostgreSQL (``initdb`` and
``pg_ctl`` in a temporary folder, on a free port; as the ``postgres`` user when run as root);
the server-kill test uses a uniquely named database on the shared PostgreSQL and only drops it.
A missing binary or server skips with the reason, or fails under ``FLEETBID_REQUIRE_SERVICES``.
"""

from __future__ import annotations

import contextlib
import os
import pwd
import shutil
import signal
import subprocess
import tempfile
import uuid
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest

from conftest import REQUIRE, free_port, wait_until
from fleetbid.service.invariants import check
from fleetbid_testing import fleetbid_cmd

POSTGRES_ADMIN = os.environ.get(
    "FLEETBID_TEST_POSTGRES", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)
PG_BIN = Path(os.environ.get("FLEETBID_PG_BIN", "/usr/local/bin"))


def unavailable(reason: str) -> None:
    if REQUIRE:
        pytest.fail(f"FLEETBID_REQUIRE_SERVICES is set but {reason}")
    pytest.skip(reason)


def assert_invariants(db: str, acknowledged: Iterable[str] = ()) -> None:
    problems = check(db, acknowledged)
    assert not problems, "task invariants violated:\n" + "\n".join(problems[:20])


class ServeProcess:
    """``fleetbid serve`` as its own process on fixed ports (so a restart is found again)."""

    def __init__(
        self, db: str, workdir: Path, *extra: str, tick: float = 0.1, lookahead: int = 10
    ) -> None:
        self.db = db
        self.tick, self.lookahead = tick, lookahead
        self.port = free_port()
        self.ports = [free_port() for _ in range(3)]
        self.log = workdir / "serve.log"
        self.extra = extra
        self.proc: subprocess.Popen[bytes] | None = None
        self.url = f"http://127.0.0.1:{self.port}"
        self.command = f"tcp://127.0.0.1:{self.ports[0]}"

    def start(self) -> None:
        cmd = [*fleetbid_cmd(), "serve", "--db", self.db, "--port", str(self.port)]
        for flag, port in zip(
            ("--command-port", "--task-port", "--bidding-port"), self.ports, strict=True
        ):
            cmd += [flag, str(port)]
        cmd += ["--tick", str(self.tick), "--bid-window", str(min(0.2, self.tick / 2))]
        cmd += ["--lookahead", str(self.lookahead), *self.extra]
        self.proc = subprocess.Popen(cmd, stdout=self.log.open("ab"), stderr=subprocess.STDOUT)

        def up() -> bool:
            assert self.proc is not None
            if self.proc.poll() is not None:
                raise AssertionError(f"fleetbid serve exited: {self.log.read_text()[-2000:]}")
            try:
                return httpx.get(f"{self.url}/api/health", timeout=2).status_code == 200
            except httpx.HTTPError:
                return False

        wait_until(up, 60, "fleetbid serve to answer", every=0.2)

    def kill(self, sig: int = signal.SIGKILL) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)
            self.proc.wait(15)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


@contextmanager
def shared_postgres_db() -> Iterator[str]:
    """A uniquely named database on the shared PostgreSQL, dropped afterwards (never stopped)."""
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    name = f"fleetbid_fault_{uuid.uuid4().hex[:10]}"
    engine = create_engine(
        POSTGRES_ADMIN, isolation_level="AUTOCOMMIT", connect_args={"connect_timeout": 3}
    )
    try:
        with engine.connect() as conn:
            conn.execute(text(f"CREATE DATABASE {name}"))
    except Exception as exc:
        engine.dispose()
        unavailable(f"the PostgreSQL server is not reachable ({str(exc).splitlines()[0][:120]})")
    try:
        yield make_url(POSTGRES_ADMIN).set(database=name).render_as_string(hide_password=False)
    finally:
        with engine.connect() as conn:
            conn.execute(text(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
        engine.dispose()


class PrivatePostgres:
    """A PostgreSQL of this test alone, in a temporary folder on a free port: it may be stopped."""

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


class RobotProcs:
    """``fleetbid robot`` processes (``cell_s`` seconds per cell); killed at :meth:`close`."""

    def __init__(self, workdir: Path, cell_s: float) -> None:
        self.workdir = workdir
        self.cell_s = cell_s
        self.procs: list[subprocess.Popen[bytes]] = []

    def spawn(
        self, server: str, robot_id: str, position: tuple[int, int] = (0, 0)
    ) -> subprocess.Popen[bytes]:
        log = (self.workdir / f"{robot_id}.log").open("ab")
        cmd = [*fleetbid_cmd(), "robot", "--id", robot_id, "--server", server]
        cmd += ["--position", f"{position[0]},{position[1]}", "--speed", str(1.0 / self.cell_s)]
        cmd += ["--cell-size", "1.0", "--heartbeat", "0.2"]
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        log.close()
        self.procs.append(proc)
        return proc

    def close(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGCONT)
                proc.kill()
            proc.wait(5)
