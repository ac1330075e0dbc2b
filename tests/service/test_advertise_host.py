"""What robots are told to connect to (``--advertise-host``; fleet service hardening).

The ``registered`` reply names the Task and Bidding brokers' endpoints. They were built from the
bind address, so ``--host 0.0.0.0`` told robots ``tcp://127.0.0.1:…`` and robots on other
machines never heard a round. Now the endpoints use ``--advertise-host`` when given; with a
wildcard ``--host`` and none, the machine's own address (logged). Loopback only: the live test
binds 127.0.0.1 and advertises the name ``localhost``.
"""

from __future__ import annotations

import subprocess
from collections.abc import Callable
from pathlib import Path

import zmq

from fleetbid.contracts import protocol
from fleetbid.service.brokers import advertised_host
from support.common import fleetbid_cmd
from support.robots import spawn_robot
from support.servers import Live, live_factory

__all__ = ["live_factory", "spawn_robot"]


def test_advertise_host__registered_reply_names_it_and_a_robot_uses_it(
    tmp_path: Path,
    live_factory: Callable[..., Live],
    spawn_robot: Callable[..., subprocess.Popen[bytes]],
) -> None:
    live = live_factory(f"sqlite:///{tmp_path / 'fleet.db'}", advertise_host="localhost")
    brokers = live.fleet.brokers
    assert brokers.endpoints["task"].startswith("tcp://localhost:")
    assert brokers.bound["task"].startswith("tcp://127.0.0.1:")
    ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context()
    try:
        dealer = ctx.socket(zmq.DEALER)
        dealer.setsockopt(zmq.IDENTITY, b"probe")
        dealer.setsockopt(zmq.LINGER, 0)
        dealer.connect(live.command)
        dealer.send(protocol.encode(protocol.Register(robot="probe", position=(0, 0))))
        assert dealer.poll(10000), "no registered reply"
        reply = protocol.parse_server_message(dealer.recv())
        assert isinstance(reply, protocol.Registered)
        port = brokers.bound["bidding"].rsplit(":", 1)[1]
        assert reply.bidding_endpoint == f"tcp://localhost:{port}"
        assert reply.task_endpoint == brokers.endpoints["task"]
    finally:
        ctx.destroy(linger=0)
    live.client.delete("/api/robots/probe")
    # a real agent hears the rounds on the advertised endpoints and bids there (on board)
    heard: list[str] = []
    take = brokers.on_bid
    brokers.on_bid = lambda bid: (heard.append(bid.robot), take(bid))[1]
    spawn_robot(live.command, "amr-1")
    live.wait_online("amr-1")
    task = live.post_task([1, 1], [2, 3])["id"]
    done = live.wait_status(task, "completed", 30)
    assert done["robot"] == "amr-1"
    assert "amr-1" in heard  # its bid came in on the advertised Bidding endpoint


def test_advertise_host__wildcard_bind_picks_this_machine_and_says_so() -> None:
    host, guessed = advertised_host("0.0.0.0", None)
    assert guessed and host not in ("0.0.0.0", "", "*", "::")
    assert advertised_host("0.0.0.0", "fleet.example") == ("fleet.example", False)
    assert advertised_host("127.0.0.1", None) == ("127.0.0.1", False)


def test_advertise_host__cli_option_and_bad_values_exit_2(tmp_path: Path) -> None:
    db = f"sqlite:///{tmp_path / 'fleet.db'}"
    shown = subprocess.run(
        [*fleetbid_cmd(), "serve", "--help"], capture_output=True, text=True, timeout=60
    )
    assert "--advertise-host" in shown.stdout
    for bad in ("0.0.0.0", "tcp://x", "a\nb"):
        done = subprocess.run(
            [*fleetbid_cmd(), "serve", "--db", db, "--advertise-host", bad],
            capture_output=True,
            text=True,
            timeout=60,
        )
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2, done.stderr
        assert len(lines) == 1 and lines[0].startswith("fleetbid: error: --advertise-host: ")
