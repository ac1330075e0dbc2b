"""The demo with VDA 5050 vehicles, the allow-list, pause and resume."""

from __future__ import annotations

import signal
import subprocess
from collections.abc import Callable
from pathlib import Path

import httpx

from support.common import fleetbid_cmd, free_port, wait_until
from support.mqtt import publish
from support.servers import FREE_BROKER_PORTS
from support.vda5050 import Live, Spy


def test_demo__vda5050_vehicles_beside_robot_agents(
    tmp_path: Path, broker: str, interface: str
) -> None:
    port = free_port()
    cmd = [
        *fleetbid_cmd(), "demo", "--robots", "1", "--vda5050", "2", "--mqtt", broker,
        "--vda5050-interface", interface, "--tasks-per-minute", "240", "--speed", "20",
        "--port", str(port), *FREE_BROKER_PORTS,
        "--tick", "0.05", "--bid-window", "0.05", "--db", f"sqlite:///{tmp_path / 'demo.db'}",
    ]  # fmt: skip
    log = tmp_path / "demo.log"
    api = f"http://127.0.0.1:{port}/api"
    with log.open("wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
        try:

            def vda_completed() -> bool:
                try:
                    done = httpx.get(f"{api}/tasks?status=completed&limit=500").json()
                except httpx.HTTPError:
                    return False
                return any(str(t["robot"]).startswith("fleetbid-vda-") for t in done)

            wait_until(vda_completed, 60, "a VDA 5050 vehicle to complete a task", every=0.3)
            robots = {r["id"]: r["bidder"] for r in httpx.get(f"{api}/robots").json()}
            assert robots == {
                "amr-1": "robot",
                "fleetbid-vda-1": "server",
                "fleetbid-vda-2": "server",
            }
            proc.send_signal(signal.SIGINT)
            assert proc.wait(30) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            for serial in ("vda-1", "vda-2"):  # the retained OFFLINE the demo's vehicles left
                publish(broker, f"{interface}/v2/fleetbid/{serial}/connection", b"", retain=True)
    text = log.read_text()
    assert "VDA 5050: 2 simulated vehicles" in text and "fleetbid demo: stopped" in text


def test_allow_list__only_configured_vehicles_join(
    live_factory: Callable[..., Live], spawn_vehicle: Callable[..., subprocess.Popen[bytes]]
) -> None:
    live = live_factory(vda5050_vehicles="fleetbid/welcome")
    spawn_vehicle("welcome", (0, 0))
    spawn_vehicle("stranger", (5, 5))
    live.wait_online("fleetbid-welcome")
    wait_until(
        lambda: live.vda()["rejected_by_reason"].get("unknown_vehicle", 0) >= 2,
        10,
        "the stranger's messages rejected",
    )
    assert live.robot("fleetbid-stranger") is None


def test_pause_resume__start_and_stop_pause_instant_actions(
    live_factory: Callable[..., Live],
    spawn_vehicle: Callable[..., subprocess.Popen[bytes]],
    spy: Spy,
) -> None:
    live = live_factory()
    spawn_vehicle("nap", (0, 0), speed=2.0)
    live.wait_online("fleetbid-nap")
    task = live.post_task([0, 5], [5, 5])
    live.wait_status(task["id"], "assigned", 5)
    assert live.client.post("/api/robots/fleetbid-nap/pause").status_code == 200
    wait_until(lambda: any(s.get("paused") for s in spy.of("state")), 5, "a paused state")
    assert live.client.post("/api/robots/fleetbid-nap/resume").status_code == 200
    live.wait_status(task["id"], "completed", 20)
    kinds = [a["actionType"] for ia in spy.of("instantActions") for a in ia["actions"]]
    assert "startPause" in kinds and "stopPause" in kinds
    assert spy.validate_all() > 0
