"""Fleet servers of the tests.

- ``FAST``: fast clocks for tests (0.05 s per cell and per step, 1 s heartbeat timeout);
  ``FREE_PORTS``: every listening port 0, so the server picks free ones;
  ``FREE_BROKER_PORTS``: the same for the three brokers as ``fleetbid serve``/``demo`` options;
- ``Live``: a server in this process on real sockets (``Background``: uvicorn in a thread,
  ZeroMQ on loopback), started with ``FREE_PORTS``, ``FAST`` and the caller's
  ``fleetbid.service.settings.Settings`` fields; ``client`` speaks HTTP to it. Subclasses change
  ``defaults`` (see :mod:`support.reliability`, :mod:`support.vda5050`);
- ``live_factory``: a fixture making ``Live`` servers, stopped at teardown;
- ``ServeProcess``: ``fleetbid serve`` as its own process on fixed free ports (a restart finds
  it again), of this environment or of another one (``command``);
- ``create_random_task``: POST a task between two distinct random cells.
"""

from __future__ import annotations

import signal
import subprocess
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, ClassVar

import httpx
import pytest

from support.common import fleetbid_cmd, free_port, popen_logged, stop_process, wait_until

CELL_S = 0.05
FAST: dict[str, Any] = {
    "tick_s": 0.05,
    "bid_window_s": 0.05,
    # 15 missed heartbeats of the test robots (0.2 s): a loaded 2-core machine running two test
    # workers once stalled a server in a test process for over a second, and every robot went
    # offline mid-task; tests of the timeout itself set their own (1.0 s)
    "heartbeat_timeout_s": 3.0,
    "step_s": CELL_S,
    # the test robots and vehicles drive 1 m a step (--speed 1 / CELL_S): the fleet's speed
    # too, so that a robot's own speed (its factsheet's speedMax, its --speed) is the fleet's
    "speed": 1.0 / CELL_S,
}
#: the header a client of the API sends so that body-less state changes (pause, cancel, …)
#: pass the server's cross-site guard (``fleetbid.service.http_guard``)
CLIENT_HEADER: dict[str, str] = {"X-Fleetbid-Client": "fleetbid-tests"}
FREE_PORTS: dict[str, Any] = {"port": 0, "command_port": 0, "task_port": 0, "bidding_port": 0}
#: ``--command-port 0 --task-port 0 --bidding-port 0`` (from ``FREE_PORTS``; the HTTP port, which
#: a test needs to know, is its own)
FREE_BROKER_PORTS: list[str] = [
    part
    for field, port in FREE_PORTS.items()
    if field != "port"
    for part in (f"--{field.replace('_', '-')}", str(port))
]


class Live:
    """A server in this process on real sockets; ``client`` speaks HTTP to it."""

    defaults: ClassVar[dict[str, Any]] = {**FREE_PORTS, **FAST}

    def __init__(self, db: str, **overrides: Any) -> None:
        from fleetbid.service.server import Background
        from fleetbid.service.settings import Settings

        self.settings = Settings(db=db, **{**self.defaults, **overrides})
        self.background = Background(self.settings)
        self.fleet = self.background.fleet
        self.thread = self.background.thread
        self.url = self.background.url
        self.client = httpx.Client(base_url=self.url, timeout=20, headers=CLIENT_HEADER)

    @property
    def command(self) -> str:
        return str(self.fleet.brokers.endpoints["command"])

    @property
    def bidding(self) -> str:
        return str(self.fleet.brokers.endpoints["bidding"])

    def robot(self, robot_id: str) -> dict[str, Any] | None:
        r = self.client.get(f"/api/robots/{robot_id}")
        return dict(r.json()) if r.status_code == 200 else None

    def task(self, task_id: str) -> dict[str, Any]:
        return dict(self.client.get(f"/api/tasks/{task_id}").json())

    def post_task(self, start: Any, end: Any, **fields: Any) -> dict[str, Any]:
        r = self.client.post("/api/tasks", json={"start": start, "end": end, **fields})
        assert r.status_code == 201, r.text
        return dict(r.json())

    def wait_status(self, task_id: str, status: str, timeout: float = 15) -> dict[str, Any]:
        return dict(
            wait_until(
                lambda: (t := self.task(task_id))["status"] == status and t,
                timeout,
                f"task {task_id} {status} (is {self.task(task_id)['status']})",
            )
        )

    def wait_online(self, robot_id: str, timeout: float = 15) -> dict[str, Any]:
        return dict(
            wait_until(
                lambda: (r := self.robot(robot_id)) and r["status"] in ("idle", "busy") and r,
                timeout,
                f"robot {robot_id} online",
            )
        )

    def stop(self) -> None:
        self.client.close()
        self.background.stop()


@pytest.fixture
def live_factory() -> Iterator[Callable[..., Live]]:
    """``make(db, **settings)``: a started :class:`Live`; all are stopped at teardown."""
    started: list[Live] = []

    def make(db: str, **overrides: Any) -> Live:
        server = Live(db, **overrides)
        started.append(server)
        return server

    yield make
    for server in started:
        if server.thread.is_alive():
            server.stop()


class ServeProcess:
    """``fleetbid serve`` as its own process on fixed ports (so a restart is found again);
    ``command``: the ``fleetbid`` argv to run (default: this environment's)."""

    def __init__(
        self,
        db: str,
        workdir: Path,
        *extra: str,
        tick: float = 0.1,
        lookahead: int = 10,
        command: Sequence[str] | None = None,
    ) -> None:
        self.db = db
        self.tick, self.lookahead = tick, lookahead
        self.port = free_port()
        self.ports = [free_port() for _ in range(3)]
        self.log = workdir / "serve.log"
        self.extra = extra
        self.fleetbid = list(command) if command is not None else fleetbid_cmd()
        self.proc: subprocess.Popen[bytes] | None = None
        self.url = f"http://127.0.0.1:{self.port}"
        self.command = f"tcp://127.0.0.1:{self.ports[0]}"

    def start(self) -> None:
        cmd = [*self.fleetbid, "serve", "--db", self.db, "--port", str(self.port)]
        for flag, port in zip(
            ("--command-port", "--task-port", "--bidding-port"), self.ports, strict=True
        ):
            cmd += [flag, str(port)]
        cmd += ["--tick", str(self.tick), "--bid-window", str(min(0.2, self.tick / 2))]
        cmd += ["--lookahead", str(self.lookahead), *self.extra]
        self.proc = popen_logged(cmd, self.log, append=True)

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
        if self.proc is not None:
            stop_process(self.proc, signal.SIGINT, 15)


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
