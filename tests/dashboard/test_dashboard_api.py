"""The REST side of the dashboard against a real ``fleetbid demo``: the page itself and its
assets, the live event stream, the KPI history, the training runs, the round matrices and the
run-time switch of the dispatcher (422 naming the field on bad input)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import httpx

from support.common import wait_until
from support.dashboard import Demo


def test_pages__served_by_fleetbid_itself(demo: Demo) -> None:
    for path, kind in (("/", "text/html"), ("/training", "text/html")):
        r = demo.http.get(path)
        assert r.status_code == 200 and r.headers["content-type"].startswith(kind)
        # nothing from the network: every script and stylesheet is one of ours
        for ref in ('src="http', 'href="http', "//cdn"):
            assert ref not in r.text
    for asset in ("app.js", "charts.js", "common.js", "training.js", "style.css"):
        assert demo.http.get(f"/dashboard/{asset}").status_code == 200
    assert demo.http.get("/dashboard/nope.js").status_code == 404


def test_events__stream_state_snapshots(demo: Demo) -> None:
    snaps = []
    with httpx.stream("GET", f"{demo.url}/api/events", timeout=10) as r:
        assert r.headers["content-type"].startswith("text/event-stream")
        event = None
        for line in r.iter_lines():
            if line.startswith("event: "):
                event = line[7:]
            elif line.startswith("data: ") and event == "state":
                snaps.append(json.loads(line[6:]))
                if len(snaps) == 2:
                    break
    a, b = snaps
    assert b["at"] > a["at"]
    assert {"robots", "tasks", "auctioneer", "rounds", "matrices", "metrics", "kpi"} <= set(a)
    assert len(a["robots"]) >= 6
    assert a["auctioneer"]["dispatchers"] == ["auction", "fifo", "greedy", "hungarian", "random"]


def test_round_matrix__bids_before_and_after_the_lookahead_rule(demo: Demo) -> None:
    m = wait_until(
        lambda: next(
            (
                demo.get(f"/rounds/{r['id']}/matrix")
                for r in demo.get("/rounds?limit=20")
                if r["bids"] > 0 and demo.http.get(f"/api/rounds/{r['id']}/matrix").is_success
            ),
            None,
        ),
        30,
        "a round with bids",
    )
    a, k = len(m["robots"]), len(m["tasks"])
    assert len(m["bids"]) == len(m["kept"]) == a and all(len(row) == k for row in m["bids"])
    for row, kept in zip(m["bids"], m["kept"], strict=True):
        # the look-ahead rule: at most one kept bid per robot, its highest, others zeroed
        assert sum(1 for x in kept if x > 0) <= 1
        if any(kept):
            assert max(kept) == max(row)
    for j, w in enumerate(m["winners"]):
        if w is not None:
            assert m["kept"][m["robots"].index(w)][j] > 0
    assert demo.http.get("/api/rounds/999999999/matrix").status_code == 404


def test_auctioneer__switching_the_dispatcher_and_bad_input(demo: Demo) -> None:
    bad: list[tuple[dict[str, Any], str]] = [
        ({"dispatcher": "nope"}, "dispatcher"),
        ({"bidding": "everyone"}, "bidding"),
        ({"policy": "no-such-run"}, "policy"),
        ({"policy": "../etc"}, "policy"),
        ({"policy": "partial"}, "policy"),  # a run without policy files
        ({"lookahead": 0}, "lookahead"),
    ]
    for body, field in bad:
        r = demo.patch(body)
        assert r.status_code == 422, (body, r.text)
        assert r.json()["detail"][0]["loc"][-1] == field, (body, r.text)
    r = demo.patch({"dispatcher": "fifo", "bidding": "server"})
    assert r.status_code == 200
    assert (r.json()["dispatcher"], r.json()["bidding"]) == ("fifo", "server")
    r = demo.patch({"dispatcher": "hungarian", "bidding": "mixed"})
    assert (r.json()["dispatcher"], r.json()["bidding"]) == ("hungarian", "mixed")


def test_runs__listed_and_read_by_column_name(demo: Demo) -> None:
    runs = {r["name"]: r for r in demo.get("/runs")}
    assert set(runs) == {"dqn-small", "partial"}
    assert runs["partial"]["columns"] == ["episode", "reward"]
    assert runs["partial"]["episodes"] == 10 and not runs["partial"]["has_policy"]
    assert runs["dqn-small"]["config"]["episodes"] == 120
    curves = demo.get("/runs/partial")["metrics"]
    assert curves["reward"][:5] == [-100.0, -99.0, -98.0, None, -96.0]
    assert demo.http.get("/api/runs/nope").status_code == 404
    # never outside --runs: ".." percent-encoded reaches the route (httpx folds a plain
    # "/api/runs/.." into "/api", the API index, before sending it)
    assert demo.http.get("/api/runs/%2E%2E").status_code == 404


def test_runs__a_real_fleetbid_train_run_shows_its_curves(tmp_path: Path) -> None:
    """Issue 21: ``fleetbid train`` writes ``seed_S/metrics.csv``; the training view must read it
    (a run of several seeds shows its lowest seed: seed_2 of 10,2, not seed_10 by name)."""
    from fleetbid.cli import main
    from fleetbid.contracts.runs import METRIC_COLUMNS, read_columns
    from support.servers import Live

    runs = tmp_path / "runs"
    tiny = ["--agents", "3", "--tasks", "8", "--lookahead", "2", "--episodes", "4"]
    tiny += ["--set", "learning_starts=32", "--set", "batch_size=16", "--set", "val_episodes=0"]
    tiny += ["--device", "cpu"]
    assert main(["train", *tiny, "--out", str(runs / "one")]) == 0
    assert main(["train", *tiny, "--seeds", "10,2", "--out", str(runs / "two")]) == 0
    assert not (runs / "two" / "metrics.csv").exists()  # only seed_S/metrics.csv
    live = Live(f"sqlite:///{tmp_path / 'fleet.db'}", runs=runs)
    try:
        listed = {r["name"]: r for r in live.client.get("/api/runs").json()}
        assert set(listed) == {"one", "two"}
        for r in listed.values():
            assert r["episodes"] == 4 and r["has_policy"]
            assert set(r["columns"]) >= {"episode", "reward", "delay_mean", "epsilon", "loss"}
            assert set(r["columns"]) <= set(METRIC_COLUMNS)
            assert r["last"]["reward"] is not None
        assert listed["two"]["config"]["seeds"] == [10, 2]
        for name, seed in (("one", 0), ("two", 2)):
            got = live.client.get(f"/api/runs/{name}").json()  # what training.js draws
            assert got["summary"]["episodes"] == 4
            assert got["metrics"]["episode"] == [0.0, 1.0, 2.0, 3.0]
            want = read_columns(runs / name / f"seed_{seed}" / "metrics.csv")
            for col in ("reward", "delay_mean", "epsilon"):
                assert got["metrics"][col] == [float(str(x)) for x in want[col]], col
    finally:
        live.stop()


def test_metrics_history__samples_of_the_last_hour(demo: Demo) -> None:
    h = wait_until(lambda: len(h := demo.get("/metrics/history")) >= 2 and h, 15, "two samples")
    assert [s["at"] for s in h] == sorted(s["at"] for s in h)
    assert {
        "completed_per_hour",
        "leadtime_mean",
        "delay_mean",
        "late_rate",
        "norm_distance",
    } <= set(h[-1])
    assert demo.http.get("/api/metrics/history?minutes=0").status_code == 422
