"""Robot-side bidding (Receivers on ZeroMQ) and server-side bidding give the same awards as
``core.lookahead_auction`` for the same bids."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from fleetbid.contracts import protocol
from fleetbid.core import lookahead_auction
from fleetbid.core.types import AuctionView, IntArray
from fleetbid.robot.controller import Controller, RobotConfig
from support.common import wait_until
from support.servers import Live

TABLE1 = [[0, 0, 0, 0, 0], [1, 6, 1, 3, 2], [7, 0, 0, 1, 3], [4, 8, 0, 2, 0]]
#: generous, so that a loaded machine does not miss bids; rounds close when all have bid
WINDOW_S = 10.0
MATRICES = [
    TABLE1,
    np.random.default_rng(1).integers(0, 11, size=(5, 4)).tolist(),
    np.random.default_rng(2).integers(0, 4, size=(6, 6)).tolist(),  # many ties
]


def by_start_x(matrix: np.ndarray) -> Any:
    """A bidder that gives task k (start cell (k, 0)) the levels of column k of ``matrix``."""

    def bid(view: AuctionView, rng: np.random.Generator) -> IntArray:
        return matrix[:, view.task_start[:, 0]].astype(np.int64)

    return bid


def post_tasks(live: Live, k: int) -> list[str]:
    ids = []
    for i in range(k):
        r = live.client.post("/api/tasks", json={"id": f"t{i}", "start": [i, 0], "end": [i, 9]})
        assert r.status_code == 201, r.text
        ids.append(r.json()["id"])
    return ids


def expected(matrix: list[list[int]], ids: list[str]) -> dict[str, str]:
    winners = lookahead_auction(np.asarray(matrix))
    return {ids[k]: f"r{j}" for k, j in enumerate(winners.tolist()) if j >= 0}


@pytest.mark.parametrize("matrix", MATRICES, ids=["table1", "random", "ties"])
def test_bidding__server_side_awards_equal_lookahead_auction(
    sqlite_url: str, live_factory: Any, matrix: list[list[int]]
) -> None:
    m = np.asarray(matrix)
    # robots registered over REST send no heartbeats: no timeout while the test sets up
    live = live_factory(sqlite_url, lookahead=m.shape[1], heartbeat_timeout_s=3600)
    live.fleet.run.paused = True
    for j in range(m.shape[0]):
        live.client.post("/api/robots", json={"id": f"r{j}", "ability": 2})
    live.fleet.server_bidder = by_start_x(m)
    ids = post_tasks(live, m.shape[1])
    t0 = time.monotonic()
    rnd = live.client.post("/api/auctioneer/round").json()
    # every robot answered (a bid or an empty "no bid"), so the window closed early
    assert time.monotonic() - t0 < WINDOW_S / 2
    assert {a["task"]: a["robot"] for a in rnd["awards"]} == expected(matrix, ids)


@pytest.fixture
def controllers() -> Iterator[list[tuple[Controller, threading.Thread]]]:
    running: list[tuple[Controller, threading.Thread]] = []
    yield running
    for c, _ in running:
        c.stop()
    for _, t in running:
        t.join(5)


@pytest.mark.parametrize("matrix", MATRICES, ids=["table1", "random", "ties"])
def test_bidding__robot_side_awards_equal_lookahead_auction(
    sqlite_url: str, live_factory: Any, controllers: list[Any], matrix: list[list[int]]
) -> None:
    m = np.asarray(matrix)
    live = live_factory(sqlite_url, lookahead=m.shape[1], bid_window_s=WINDOW_S)
    live.fleet.run.paused = True
    for j in range(m.shape[0]):  # one at a time: registration order is the agent index
        c = Controller(RobotConfig(id=f"r{j}", server=live.command, ability=2, heartbeat_s=0.2))
        c.receiver.bidder = by_start_x(m[j : j + 1])
        t = threading.Thread(target=c.run, daemon=True)
        t.start()
        controllers.append((c, t))
        wait_until(lambda c=c: c.registered, 10, f"r{j} to register")

    # ZeroMQ's slow joiner: publish until every robot hears the Task broker.
    def all_hear() -> bool:
        live.fleet.brokers.publish(protocol.Result(round=0, awards={}))
        return all(c.broadcasts > 0 for c, _ in controllers)

    wait_until(all_hear, 10, "every robot to hear the Task broker", every=0.1)
    ids = post_tasks(live, m.shape[1])
    t0 = time.monotonic()
    rnd = live.client.post("/api/auctioneer/round").json()
    # every robot answered (a bid or an empty "no bid"), so the window closed early
    assert time.monotonic() - t0 < WINDOW_S / 2
    assert {a["task"]: a["robot"] for a in rnd["awards"]} == expected(matrix, ids)
    # Each Receiver sent one bid: its best (the look-ahead rule on board).
    bidders = [j for j in range(m.shape[0]) if m[j].max() > 0]
    assert rnd["bids"] == len(bidders)
    c0 = controllers[bidders[0]][0]
    wait_until(
        lambda: c0.receiver.last is not None and c0.receiver.last.won is not None, 5, "result"
    )


def test_bidding__mixed_fleet_on_board_and_server_bids_meet_in_one_award(
    sqlite_url: str, live_factory: Any, controllers: list[Any]
) -> None:
    m = np.asarray(TABLE1)[[3, 2, 1, 0]]  # r0, r1 bid on board; r2, r3 through the server
    live = live_factory(
        sqlite_url, lookahead=m.shape[1], bid_window_s=WINDOW_S, heartbeat_timeout_s=3600
    )
    live.fleet.run.paused = True
    for j in range(2):
        c = Controller(RobotConfig(id=f"r{j}", server=live.command, ability=2, heartbeat_s=0.2))
        c.receiver.bidder = by_start_x(m[j : j + 1])
        t = threading.Thread(target=c.run, daemon=True)
        t.start()
        controllers.append((c, t))
        wait_until(lambda c=c: c.registered, 10, f"r{j} to register")
    for j in (2, 3):
        live.client.post("/api/robots", json={"id": f"r{j}", "ability": 2})
    live.fleet.server_bidder = lambda view, rng: m[2:][:, view.task_start[:, 0]]

    def all_hear() -> bool:
        live.fleet.brokers.publish(protocol.Result(round=0, awards={}))
        return all(c.broadcasts > 0 for c, _ in controllers)

    wait_until(all_hear, 10, "every robot to hear the Task broker", every=0.1)
    ids = post_tasks(live, m.shape[1])
    rnd = live.client.post("/api/auctioneer/round").json()
    assert {a["task"]: a["robot"] for a in rnd["awards"]} == expected(m.tolist(), ids)


def test_bidding__server_side_bids_from_an_exported_policy(
    sqlite_url: str, live_factory: Any, tmp_path: Any
) -> None:
    pytest.importorskip("fleetbid.core.policy")
    from support.robots import write_policy

    write_policy(tmp_path / "policy")
    live = live_factory(
        sqlite_url, lookahead=3, policy=tmp_path / "policy", heartbeat_timeout_s=3600
    )
    live.fleet.run.paused = True
    assert live.client.get("/api/auctioneer").json()["dispatcher"].startswith("policy:")
    for j in range(3):
        live.client.post("/api/robots", json={"id": f"r{j}", "ability": 2, "position": [j, j]})
    ids = post_tasks(live, 3)
    view_bids = live.client.post("/api/auctioneer/round").json()
    # The same policy on the same view, through lookahead_auction, gives the same awards.
    from fleetbid.core.bidders import load_bidder

    state_view = AuctionView(
        grid=(10, 10),
        t=view_bids["t"],
        queue_capacity=0,
        agent_pos=np.asarray([[j, j] for j in range(3)]),
        agent_ability=np.full(3, 2),
        agent_held=np.zeros(3, dtype=np.int64),
        agent_eligible=np.ones(3, dtype=bool),
        slot_valid=np.ones(3, dtype=bool),
        task_start=np.asarray([[i, 0] for i in range(3)]),
        task_end=np.asarray([[i, 9] for i in range(3)]),
        task_ability=np.zeros(3, dtype=np.int64),
        task_deadline=np.asarray(
            [
                round(t["steps"]["deadline"])
                for t in [live.client.get(f"/api/tasks/{i}").json() for i in ids]
            ]
        ),
        task_create=np.asarray(
            [
                int(t["steps"]["create"])
                for t in [live.client.get(f"/api/tasks/{i}").json() for i in ids]
            ]
        ),
        max_steps=live.settings.horizon,
    )
    bids = load_bidder(None, tmp_path / "policy")(state_view, np.random.default_rng(0))
    assert {a["task"]: a["robot"] for a in view_bids["awards"]} == expected(bids.tolist(), ids)
