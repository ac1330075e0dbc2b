"""ZeroMQ CURVE on the robot links (fleet service hardening): encrypted links, the robots
authenticate the server, and optionally the server admits only known robots' keys.

Real components: keys from ``fleetbid keys generate``, a live server (uvicorn in a thread,
ZeroMQ on 127.0.0.1) with ``curve_secret_key`` (and ``curve_clients``), ``fleetbid robot``
processes with ``--server-key`` / ``--client-key``, raw ZeroMQ sockets as plain clients.
"""

from __future__ import annotations

import stat
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zmq
import zmq.auth

from fleetbid.contracts import curve, protocol
from support.common import fleetbid_cmd
from support.robots import spawn_robot
from support.servers import Live, live_factory

__all__ = ["live_factory", "spawn_robot"]

pytestmark = pytest.mark.skipif(not curve.available(), reason="libzmq without CURVE")


def keys(folder: Path, *clients: str, server: bool = True) -> None:
    cmd = [*fleetbid_cmd(), "keys", "generate", "--out", str(folder)]
    cmd += [part for name in clients for part in ("--client", name)]
    if not server:
        cmd.append("--no-server")
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr


def robots(live: Live) -> set[str]:
    return {r["id"] for r in live.client.get("/api/robots").json()}


def test_curve__keys_generate_writes_zmq_auth_files(tmp_path: Path) -> None:
    keys(tmp_path, "amr-1", "amr-2")
    for name in ("server", "clients/amr-1", "clients/amr-2"):
        public, secret = tmp_path / f"{name}.key", tmp_path / f"{name}.key_secret"
        assert stat.S_IMODE(secret.stat().st_mode) == 0o600
        assert not stat.S_IMODE(public.stat().st_mode) & 0o022
        pub, sec = zmq.auth.load_certificate(secret)
        assert pub == zmq.auth.load_certificate(public)[0] and sec is not None
        assert zmq.curve_public(sec) == pub
    done = subprocess.run(
        [*fleetbid_cmd(), "keys", "generate", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2 and done.stderr.startswith("fleetbid: error: --out: ")
    bad = subprocess.run(
        [*fleetbid_cmd(), "robot", "--id", "a", "--server-key", str(tmp_path / "missing")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and bad.stderr.startswith("fleetbid: error: --server-key: ")


def test_curve__right_key_completes_wrong_key_and_plain_clients_never_join(
    tmp_path: Path,
    live_factory: Callable[..., Live],
    spawn_robot: Callable[..., subprocess.Popen[bytes]],
) -> None:
    keys(tmp_path / "k", "amr-1")
    keys(tmp_path / "other")  # another server's keys
    k = tmp_path / "k"
    live = live_factory(
        f"sqlite:///{tmp_path / 'fleet.db'}", curve_secret_key=k / "server.key_secret"
    )
    assert live.fleet.brokers.health()["curve"] is True
    spawn_robot(live.command, "amr-1", 0, (0, 0), "--server-key", str(k / "server.key"))
    spawn_robot(
        live.command, "amr-2", 0, (5, 5), "--server-key", str(tmp_path / "other" / "server.key")
    )
    live.wait_online("amr-1", 30)
    task = live.post_task([1, 1], [2, 3])["id"]
    assert live.wait_status(task, "completed", 30)["robot"] == "amr-1"
    # a plain (non-CURVE) client: its handshake never completes, nothing it sends is delivered
    ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context()
    try:
        dealer = ctx.socket(zmq.DEALER)
        dealer.setsockopt(zmq.IDENTITY, b"plain")
        dealer.setsockopt(zmq.LINGER, 0)
        dealer.connect(live.command)
        dealer.send(protocol.encode(protocol.Register(robot="plain", position=(0, 0))))
        push = ctx.socket(zmq.PUSH)
        push.setsockopt(zmq.LINGER, 0)
        push.setsockopt(zmq.IMMEDIATE, 1)  # writable only once a connection is complete
        push.connect(live.bidding)
        assert not push.poll(1000, zmq.POLLOUT), "a plain client connected to the Bidding broker"
        assert not dealer.poll(2000), "a plain client got an answer"
        assert "'plain'" not in live.fleet.brokers.rejections.top_senders(1000)
    finally:
        ctx.destroy(linger=0)
    time.sleep(1.0)
    assert robots(live) == {"amr-1"}  # amr-2 (wrong server key) and the plain client never joined


def test_curve__allow_list_refuses_an_unknown_client_key(
    tmp_path: Path,
    live_factory: Callable[..., Live],
    spawn_robot: Callable[..., subprocess.Popen[bytes]],
) -> None:
    k = tmp_path / "k"
    keys(k, "amr-1")
    keys(tmp_path / "stranger", "amr-2", server=False)  # a key pair the server does not list
    allowed = tmp_path / "allowed"
    allowed.mkdir()
    (allowed / "amr-1.key").write_bytes((k / "clients" / "amr-1.key").read_bytes())
    live = live_factory(
        f"sqlite:///{tmp_path / 'fleet.db'}",
        curve_secret_key=k / "server.key_secret",
        curve_clients=allowed,
    )
    server_key = str(k / "server.key")
    spawn_robot(
        live.command,
        "amr-1",
        0,
        (0, 0),
        "--server-key",
        server_key,
        "--client-key",
        str(k / "clients" / "amr-1.key_secret"),
    )
    stranger = str(tmp_path / "stranger" / "clients" / "amr-2.key_secret")
    spawn_robot(
        live.command, "amr-2", 0, (5, 5), "--server-key", server_key, "--client-key", stranger
    )
    spawn_robot(live.command, "amr-3", 0, (9, 9), "--server-key", server_key)  # a fresh key
    live.wait_online("amr-1", 30)
    task = live.post_task([1, 1], [2, 3])["id"]
    assert live.wait_status(task, "completed", 30)["robot"] == "amr-1"
    assert robots(live) == {"amr-1"}
    # added to the folder while the server runs: let in within a few seconds, no restart
    (allowed / "amr-2.key").write_bytes(
        (tmp_path / "stranger" / "clients" / "amr-2.key").read_bytes()
    )
    live.wait_online("amr-2", 60)  # a refused agent opens a new connection every 20 s
    assert "amr-3" not in robots(live)


def test_curve__traffic_is_not_plaintext(tmp_path: Path) -> None:
    """A CURVE link between two sockets in this process: the frames on the wire (a TCP proxy
    in between) never hold the message's text."""
    import socket
    import threading

    keys(tmp_path, "c")
    spub, ssec = curve.load_secret(tmp_path / "server.key_secret")
    ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context()
    wire: list[bytes] = []
    try:
        server = ctx.socket(zmq.PULL)
        server.setsockopt(zmq.LINGER, 0)
        curve.make_server(server, spub, ssec)
        port = server.bind_to_random_port("tcp://127.0.0.1")
        listener = socket.socket()
        listener.bind(("127.0.0.1", 0))
        listener.listen(1)
        proxy_port = listener.getsockname()[1]

        def pump(src: socket.socket, dst: socket.socket) -> None:
            while data := src.recv(65536):
                wire.append(data)
                dst.sendall(data)

        def accept() -> None:
            conn, _ = listener.accept()
            up = socket.create_connection(("127.0.0.1", port))
            threading.Thread(target=pump, args=(conn, up), daemon=True).start()
            threading.Thread(target=pump, args=(up, conn), daemon=True).start()

        threading.Thread(target=accept, daemon=True).start()
        client = ctx.socket(zmq.PUSH)
        client.setsockopt(zmq.LINGER, 0)
        curve.make_client(client, spub)
        client.connect(f"tcp://127.0.0.1:{proxy_port}")
        secret_text = b'{"v": 1, "type": "bid", "token": "fbt_this-must-not-show"}'
        client.send(secret_text)
        assert server.poll(10000) and server.recv() == secret_text
        assert b"fbt_this-must-not-show" not in b"".join(wire)
        assert wire
        listener.close()
    finally:
        ctx.destroy(linger=0)
