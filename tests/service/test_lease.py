"""The single-instance lease: two servers on one database, one dispatches (``service/lease.py``).

A second server on the same database used to run rounds too: every one failed on a duplicate
``auction_round`` key, with a traceback a tick, and its robots starved. Now the holder of the
``dispatcher`` lease runs the rounds; another server stands by (no rounds, no tracebacks, it
serves the API) and takes over when the holder stops, dies or stalls past the lease; with
``--lease refuse`` it does not start (exit 2, one line naming the holder).
"""

from __future__ import annotations

import logging
import signal
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy.orm import Session

from fleetbid.service.db.session import make_engine, make_sessionmaker, upgrade
from fleetbid.service.errors import Conflict
from fleetbid.service.lease import Lease, LeaseLost, new_holder_name
from support.common import fleetbid_cmd, free_port, wait_until
from support.databases import fresh_database
from support.robots import RobotProcs
from support.servers import FREE_BROKER_PORTS, ServeProcess

# ----------------------------------------------------------------------------- the lease itself


@pytest.fixture
def sessions(db_url: str) -> Iterator[Any]:
    engine = make_engine(db_url)
    upgrade(engine)
    yield make_sessionmaker(engine)
    engine.dispose()


def test_lease__one_holder_renewal_release_expiry_and_fence(sessions: Any) -> None:
    a, b = Lease(sessions, ttl_s=30.0), Lease(sessions, ttl_s=30.0)
    assert a.acquire() and not b.acquire()
    held = a.current()
    assert held is not None and held.holder == a.holder
    assert a.acquire() and not b.acquire()  # renewed, still a's
    renewed = a.current()
    assert renewed is not None and renewed.acquired_at == held.acquired_at
    assert renewed.renewed_at >= held.renewed_at and renewed.expires_at > held.renewed_at
    a.release()
    assert a.current() is None and b.acquire() and not a.acquire()

    # b stalls past its lease: a takes over, and b's next round (the fence) is refused
    short = Lease(sessions, ttl_s=0.2, holder=b.holder)
    assert short.acquire()
    stalled = short.current()
    assert stalled is not None and stalled.holder == b.holder
    wait_until(lambda: a.acquire(), 5, "a to take the expired lease")
    took = a.current()
    assert took is not None and took.holder == a.holder
    assert took.acquired_at > stalled.acquired_at  # a take-over starts a new holding
    s: Session
    with sessions() as s, pytest.raises(LeaseLost):
        short.fence(s, 0.0)
    assert not short.held and not short.acquire()
    with sessions() as s:
        a.fence(s, 1e12)  # the holder's own fence renews it
        s.commit()
    now = a.current()
    assert now is not None and now.holder == a.holder and now.expires_at > 1e12


def test_lease__a_dead_holder_of_this_host_is_taken_over_at_once(sessions: Any) -> None:
    gone = subprocess.Popen(["true"])
    gone.wait(5)
    host = new_holder_name().partition(":")[0]
    remote = Lease(sessions, ttl_s=3600.0, holder=f"elsewhere:{gone.pid}:cafe")
    assert remote.acquire()
    here = Lease(sessions, ttl_s=30.0)
    assert not here.acquire()  # a process of another host: only its expiry frees the lease
    remote.release()
    dead = Lease(sessions, ttl_s=3600.0, holder=f"{host}:{gone.pid}:deadbeef")
    assert dead.acquire()
    assert here.acquire()  # that process of this host is gone: taken over at once
    current = here.current()
    assert current is not None and current.holder == here.holder


def test_lease__of_racing_servers_one_wins(sessions: Any) -> None:
    leases = [Lease(sessions, ttl_s=30.0) for _ in range(6)]
    won: list[bool] = []
    start = threading.Barrier(len(leases))

    def take(lease: Lease) -> None:
        start.wait()
        won.append(lease.acquire())

    threads = [threading.Thread(target=take, args=(x,)) for x in leases]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert sorted(won) == [False] * 5 + [True]


# ----------------------------------------------------------------------------- two live servers


def _no_tracebacks(caplog: pytest.LogCaptureFixture) -> None:
    bad = [r for r in caplog.records if r.exc_info or r.levelno >= logging.ERROR]
    assert not bad, [f"{r.name}: {r.getMessage()}" for r in bad]


@pytest.mark.parametrize("kind", ["sqlite", "postgresql"])
def test_lease__two_servers_only_the_holder_dispatches_the_other_takes_over(
    kind: str, tmp_path: Path, live_factory: Any, spawn_robot: Any, caplog: Any
) -> None:
    caplog.set_level(logging.INFO)
    # A 3 s lease: at 1 s a loaded CI machine once let the holder's renewal run late, the other
    # server took over (as it should on expiry) and the holder's robot went unheard.
    ttl = 3.0
    with fresh_database(kind, tmp_path) as db:
        first = live_factory(db, lease_ttl_s=ttl)
        second = live_factory(db, lease_ttl_s=ttl)
        assert first.fleet.lease.held and not second.fleet.lease.held
        spawn_robot(first.command, "amr-1", 0, (0, 0))
        first.wait_online("amr-1", 40)
        posted = [second.post_task([1, i], [4, i])["id"] for i in range(3)]  # writes: either
        for t in posted:
            first.wait_status(t, "completed", 30)
        rounds = second.client.get("/api/rounds").json()  # reads: either
        assert rounds and all(first.client.get(f"/api/rounds/{r['id']}/matrix").status_code
                              == 200 for r in rounds[:3])  # fmt: skip
        assert not second.fleet.auctioneer.matrices  # it ran none
        r = second.client.post("/api/auctioneer/round")
        assert r.status_code == 409 and first.fleet.lease.holder in r.text
        for server, held in ((first, True), (second, False)):  # health names who dispatches
            lease = server.client.get("/api/health").json()["lease"]
            assert lease["held"] is held and lease["holder"] == first.fleet.lease.holder, lease
        assert any("standing by" in m for m in caplog.messages)

        # The first stops (releases the lease): the second takes over at once.
        first.stop()
        wait_until(lambda: second.fleet.lease.held, 5, "the second server to take over")
        spawn_robot(second.command, "amr-2", 0, (5, 5))
        second.wait_online("amr-2", 40)
        late = second.post_task([6, 6], [6, 9])["id"]
        assert second.wait_status(late, "completed", 30)["robot"] == "amr-2"
        assert second.fleet.auctioneer.matrices
        ids = [r["id"] for r in second.client.get("/api/rounds", params={"limit": 500}).json()]
        assert len(ids) == len(set(ids)) and max(ids) > max(r["id"] for r in rounds)

        # A third stands by; the second stalls (its loop stops, the lease is not released):
        # the third takes over when the lease expires, and the stalled one's round is refused.
        third = live_factory(db, lease_ttl_s=ttl)
        assert not third.fleet.lease.held
        second.fleet.auctioneer.stop()
        wait_until(lambda: third.fleet.lease.held, 10, "the third server to take the lease")
        third.fleet.run.paused = True  # a task that waits, so that a round has work
        waiting = second.post_task([7, 7], [7, 9])["id"]
        with pytest.raises(Conflict, match="stands by"):
            second.fleet.auctioneer.run_round(wait=False)
        assert second.task(waiting)["status"] == "queued"
        third.fleet.run.paused = False
        # the new holder runs the rounds (amr-2, an on-board bidder connected to the second
        # server, does not hear the third's announcements: robots follow the holder by
        # reconnecting, see docs)
        wait_until(lambda: third.fleet.auctioneer.matrices, 10, "a round of the third server")
        assert not [m for m in second.fleet.auctioneer.matrices if m.tasks == (waiting,)]
    _no_tracebacks(caplog)


# ----------------------------------------------------------------------------- as processes


@pytest.mark.parametrize("kind", ["sqlite", "postgresql"])
def test_lease__serve_processes_standby_refuse_and_takeover_after_sigkill(
    kind: str, tmp_path: Path
) -> None:
    robots = RobotProcs(tmp_path)
    with fresh_database(kind, tmp_path) as db:
        (tmp_path / "a").mkdir()
        (tmp_path / "b").mkdir()
        first = ServeProcess(db, tmp_path / "a", "--lease-ttl-s", "30")
        second = ServeProcess(db, tmp_path / "b", "--lease-ttl-s", "30")
        try:
            first.start()
            second.start()  # stands by: it starts and answers
            assert first.proc is not None
            wait_until(lambda: "standing by" in second.log.read_text(), 10, "standing by")

            # --lease refuse: exit 2 with one line naming the holder (the first's process)
            port = free_port()
            cmd = [*fleetbid_cmd(), "serve", "--db", db, "--port", str(port), "--lease", "refuse",
                   *FREE_BROKER_PORTS]  # fmt: skip
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)
            assert done.returncode == 2, done.stderr
            assert "Traceback" not in done.stderr  # (its INFO log lines go to stderr too)
            lines = [x for x in done.stderr.splitlines() if x.startswith("fleetbid: error:")]
            assert len(lines) == 1 and lines[0].startswith("fleetbid: error: --lease: "), lines
            assert f":{first.proc.pid}:" in lines[0] and "--lease standby" in lines[0]

            robots.spawn(first.command, "amr-1", (0, 0))
            with httpx.Client(base_url=second.url, timeout=10) as c:
                wait_until(lambda: c.get("/api/robots").json(), 20, "amr-1 registered")
                r = c.post("/api/tasks", json={"id": "a1", "start": [1, 1], "end": [1, 4]})
                assert r.status_code == 201, r.text
                wait_until(lambda: c.get("/api/tasks/a1").json()["status"] == "completed", 30,
                           "a1 completed through the first server")  # fmt: skip

                # SIGKILL: no release; the second sees the holder's process gone and takes
                # over long before the 30 s lease would expire
                first.kill(signal.SIGKILL)
                robots.spawn(second.command, "amr-2", (5, 5))
                wait_until(lambda: c.get("/api/robots/amr-2").status_code == 200, 20, "amr-2")
                r = c.post("/api/tasks", json={"id": "b1", "start": [6, 6], "end": [6, 9]})
                assert r.status_code == 201, r.text
                wait_until(lambda: c.get("/api/tasks/b1").json()["status"] == "completed", 20,
                           "b1 completed by the second server")  # fmt: skip
                assert c.get("/api/rounds/1/matrix").status_code == 404  # not its round
        finally:
            robots.close()
            second.stop()
            first.stop()
        for server in (first, second):
            text = server.log.read_text()
            assert "Traceback" not in text and " ERROR " not in text, text[-3000:]
        assert "took over the dispatcher lease" in second.log.read_text()


def test_lease__only_the_holder_runs_its_vda5050_master(tmp_path: Path, live_factory: Any) -> None:
    """Two servers with ``--mqtt`` on one database: only the dispatcher talks to vehicles (a
    standing-by master would register, report and release the same vehicles beside it); the
    other's master starts when it takes the lease over."""
    import uuid

    from support.mqtt import MQTT
    from support.reliability import mqtt_available

    mqtt_available()
    db = f"sqlite:///{tmp_path / 'fleet.db'}"
    mqtt = {"mqtt": MQTT, "vda5050_interface": f"lease{uuid.uuid4().hex[:8]}", "lease_ttl_s": 30.0}
    first = live_factory(db, **mqtt)
    second = live_factory(db, **mqtt)
    assert first.fleet.lease.held and not second.fleet.lease.held
    assert first.fleet.vda5050 is not None and second.fleet.vda5050 is not None
    wait_until(lambda: first.fleet.vda5050.connected, 10, "the holder's master to connect")
    assert second.fleet.vda5050.link.client is None  # never started
    assert not second.fleet.vda5050.connected
    first.stop()
    wait_until(lambda: second.fleet.lease.held, 5, "the second server to take over")
    wait_until(lambda: second.fleet.vda5050.connected, 10, "its master to connect on take-over")


def test_lease__a_server_whose_start_fails_gives_the_lease_back(tmp_path: Path) -> None:
    """A start that fails after taking the lease (here: a taken broker port) releases it, so the
    next server dispatches at once instead of standing by until the lease expires."""
    import socket

    from fleetbid.contracts.errors import ConfigError
    from support.servers import Live

    db = f"sqlite:///{tmp_path / 'fleet.db'}"
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        with pytest.raises(ConfigError, match="--command-port"):
            Live(db, command_port=taken.getsockname()[1], lease_ttl_s=60.0)
    second = Live(db, lease_ttl_s=60.0)
    try:
        assert second.fleet.lease.held
    finally:
        second.stop()
