"""VDA 5050 master control benchmark: order round trip and state throughput on one broker.

Processes: ``fleetbid serve --mqtt`` (SQLite, server-side ``hungarian`` bids), one
``fleetbid vda5050-sim --count 50`` process with 50 simulated vehicles, and this process (the
HTTP client and an MQTT spy), all on the local Mosquitto (``scripts/ensure-mqtt.sh``).

1. Order round trip: tasks are posted at a steady rate well below the fleet's capacity; for
   each, the spy times ``task created`` (the POST's 201) → ``order published`` (the order
   seen on the broker) → ``vehicle accepted`` (the first state echoing its orderId). The
   auctioneer's tick (``--tick``, 0.1 s here) bounds created → published; published →
   accepted is the protocol's own path (broker, vehicle, broker, master).
2. State throughput: 50 extra vehicles (a blaster in this process) join and then publish
   idle states as fast as the broker takes them; the rate is the master's own count of
   states parsed, validated and applied per second.

Run: ``.venv/bin/python bench/bench_vda5050.py [--quick] [--mqtt mqtt://127.0.0.1:1883]``
Results: ``bench/results/vda5050.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import free_port, write_result
from fleetbid.contracts.mqtt import make_client, parse_mqtt_url
from fleetbid.contracts.vda5050 import models as m
from fleetbid.contracts.vda5050.mapping import task_of_order


def fleetbid() -> list[str]:
    exe = shutil.which("fleetbid", path=str(Path(sys.executable).parent))
    return [exe] if exe else [sys.executable, "-c", "from fleetbid.cli import entry; entry()"]


def wait(pred: Any, timeout: float, what: str) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.05)
    raise SystemExit(f"bench: timed out waiting for {what}")


class Spy:
    def __init__(self, url: str, interface: str) -> None:
        self.published: dict[str, float] = {}  # task → time the order was seen
        self.order_of: dict[str, str] = {}
        self.accepted: dict[str, float] = {}  # order → first state echoing it
        self.lock = threading.Lock()
        host, port, _ = parse_mqtt_url(url)
        self.c = make_client(f"bench-spy-{uuid.uuid4().hex[:6]}", None, None, False)
        self.c.on_connect = lambda c, *_: (
            c.subscribe(f"{interface}/v2/+/+/order", 1),
            c.subscribe(f"{interface}/v2/+/+/state", 0),
        )
        self.c.on_message = self._msg
        self.c.connect(host, port)
        self.c.loop_start()

    def _msg(self, _c: Any, _u: Any, msg: Any) -> None:
        now = time.perf_counter()
        kind = msg.topic.rsplit("/", 1)[-1]
        if kind == "order":
            order_id = json.loads(msg.payload)["orderId"]
            task = task_of_order(order_id)
            with self.lock:
                if task is not None and task not in self.published:
                    self.published[task] = now
                    self.order_of[task] = order_id
        else:
            raw = bytes(msg.payload)
            i = raw.find(b'"orderId":"')
            if i < 0:
                return
            order_id = raw[i + 11 : raw.find(b'"', i + 11)].decode()
            with self.lock:
                if order_id and order_id not in self.accepted:
                    self.accepted[order_id] = now

    def stop(self) -> None:
        self.c.loop_stop()
        self.c.disconnect()


def stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms)
    return {
        "n": len(ms),
        "median_ms": float(np.median(a)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
    }


def round_trip(
    api: httpx.Client, spy: Spy, n_tasks: int, per_s: float, seed: int
) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    created: dict[str, float] = {}
    t0 = time.perf_counter()
    for i in range(n_tasks):
        target = t0 + i / per_s
        time.sleep(max(0.0, target - time.perf_counter()))
        while True:
            s, e = rng.integers(10, size=2).tolist(), rng.integers(10, size=2).tolist()
            if s != e:
                break
        r = api.post("/api/tasks", json={"start": s, "end": e})
        r.raise_for_status()
        created[r.json()["id"]] = time.perf_counter()
    wait(
        lambda: all(t in spy.order_of and spy.order_of[t] in spy.accepted for t in created),
        60,
        "every order accepted",
    )
    to_pub = [(spy.published[t] - c) * 1000 for t, c in created.items()]
    to_acc = [(spy.accepted[spy.order_of[t]] - c) * 1000 for t, c in created.items()]
    pub_acc = [(spy.accepted[spy.order_of[t]] - spy.published[t]) * 1000 for t in created]
    return {
        "tasks": n_tasks,
        "tasks_per_s": per_s,
        "created_to_published": stats(to_pub),
        "created_to_accepted": stats(to_acc),
        "published_to_accepted": stats(pub_acc),
    }


def state_throughput(api: httpx.Client, url: str, interface: str, n: int) -> dict[str, Any]:
    host, port, _ = parse_mqtt_url(url)
    c = make_client(f"bench-blast-{uuid.uuid4().hex[:6]}", None, None, False)
    c.connect(host, port)
    c.loop_start()
    serials = [f"blast-{i}" for i in range(50)]
    for s in serials:
        conn = m.Connection(
            headerId=0,
            timestamp=m.timestamp(),
            manufacturer="bench",
            serialNumber=s,
            connectionState="ONLINE",
        )
        c.publish(f"{interface}/v2/bench/{s}/connection", m.dump(conn), qos=1, retain=False)
    payloads = []
    for k in range(n):
        s = serials[k % 50]
        st = m.State(
            headerId=k // 50,
            timestamp=m.timestamp(),
            manufacturer="bench",
            serialNumber=s,
            orderId="",
            orderUpdateId=0,
            lastNodeId=f"cell-{k % 10}-{(k // 10) % 10}",
            lastNodeSequenceId=0,
            driving=False,
            operatingMode="AUTOMATIC",
            nodeStates=[],
            edgeStates=[],
            actionStates=[],
            batteryState=m.BatteryState(batteryCharge=80.0, charging=False),
            errors=[],
            safetyState=m.SafetyState(eStop="NONE", fieldViolation=False),
        )
        payloads.append((f"{interface}/v2/bench/{s}/state", m.dump(st)))
    time.sleep(1.0)
    before = api.get("/api/vda5050").json()["states"]
    t0 = time.perf_counter()
    for topic, p in payloads:
        c.publish(topic, p, qos=0)
    sent_s = time.perf_counter() - t0
    # Until the count stops growing: under overload the broker drops QoS 0 messages it cannot
    # queue for the master (mosquitto's max_queued_messages), which the result reports.
    done, last_change = 0, time.perf_counter()
    while time.perf_counter() - last_change < 1.0 and done < n:
        now_done = api.get("/api/vda5050").json()["states"] - before
        if now_done != done:
            done, last_change = now_done, time.perf_counter()
        time.sleep(0.02)
    took = last_change - t0
    for s in serials:
        c.publish(f"{interface}/v2/bench/{s}/connection", b"", qos=1, retain=True)
    c.loop_stop()
    c.disconnect()
    return {
        "states_sent": n,
        "states_processed": done,
        "dropped_by_broker": max(0, n - done),
        "publish_s": sent_s,
        "seconds": took,
        "per_second": done / took,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--mqtt", default="mqtt://127.0.0.1:1883")
    p.add_argument("--vehicles", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    n_tasks, per_s, n_states = (60, 5.0, 5000) if args.quick else (300, 5.0, 20000)
    interface = f"bench{uuid.uuid4().hex[:6]}"
    tmp = Path(tempfile.mkdtemp(prefix="fleetbid-bench-vda-"))
    port = free_port()
    server = subprocess.Popen(
        [
            *fleetbid(),
            "serve",
            "--db",
            f"sqlite:///{tmp / 'fleet.db'}",
            "--port",
            str(port),
            "--command-port",
            "0",
            "--task-port",
            "0",
            "--bidding-port",
            "0",
            "--tick",
            "0.1",
            "--step-seconds",
            "0.05",
            "--mqtt",
            args.mqtt,
            "--vda5050-interface",
            interface,
        ],
        stdout=open(tmp / "server.log", "wb"),  # noqa: SIM115
        stderr=subprocess.STDOUT,
    )
    sims = subprocess.Popen(
        [
            *fleetbid(),
            "vda5050-sim",
            "--serial",
            "bench",
            "--count",
            str(args.vehicles),
            "--mqtt",
            args.mqtt,
            "--interface",
            interface,
            "--speed",
            "20",
            "--action-seconds",
            "0.1",
            "--state-interval",
            "1.0",
            "--visualization-interval",
            "1.0",
        ],
        stdout=open(tmp / "sims.log", "wb"),  # noqa: SIM115
        stderr=subprocess.STDOUT,
    )
    api = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30)
    spy = Spy(args.mqtt, interface)
    try:
        wait(lambda: _up(api), 30, "the server")
        wait(
            lambda: (
                sum(v["dispatchable"] for v in api.get("/api/vda5050").json()["vehicles"])
                >= args.vehicles
            ),
            60,
            f"{args.vehicles} vehicles dispatchable",
        )
        print(f"{args.vehicles} vehicles online; round trip over {n_tasks} tasks at {per_s}/s")
        rt = round_trip(api, spy, n_tasks, per_s, args.seed)
        for key in ("created_to_published", "published_to_accepted", "created_to_accepted"):
            s = rt[key]
            print(f"  {key:<24} median {s['median_ms']:7.1f} ms   p99 {s['p99_ms']:7.1f} ms")
        st = state_throughput(api, args.mqtt, interface, n_states)
        print(f"state messages processed: {st['per_second']:.0f}/s ({st['states_processed']})")
        health = api.get("/api/vda5050").json()
        path = write_result(
            "vda5050",
            {
                "vehicles": args.vehicles,
                "tick_s": 0.1,
                "load_average_after": list(os.getloadavg()),
                "round_trip": rt,
                "state_throughput": st,
                "rejected": health["rejected"],
            },
        )
        print(f"results: {path}")
    finally:
        spy.stop()
        sims.terminate()
        server.terminate()
        for proc in (sims, server):
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
        clear_retained(args.mqtt, interface, args.vehicles)


def clear_retained(url: str, interface: str, vehicles: int) -> None:
    """Remove the retained OFFLINE messages the simulated vehicles leave on the broker."""
    host, port, _ = parse_mqtt_url(url)
    c = make_client(f"bench-clean-{uuid.uuid4().hex[:6]}", None, None, False)
    c.connect(host, port)
    c.loop_start()
    for i in range(vehicles):
        topic = f"{interface}/v2/fleetbid/bench-{i + 1}/connection"
        c.publish(topic, b"", qos=1, retain=True).wait_for_publish(2)
    c.loop_stop()
    c.disconnect()


def _up(api: httpx.Client) -> bool:
    try:
        return api.get("/api/vda5050").status_code == 200
    except httpx.HTTPError:
        return False


if __name__ == "__main__":
    main()
