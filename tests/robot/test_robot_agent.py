"""The robot agent's parts without a server: the simulated backend, the Driver, the Receiver and
the Bid Generator's policy loader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fleetbid.contracts import protocol
from fleetbid.contracts.errors import ConfigError
from fleetbid.core.bidders import load_bidder
from fleetbid.core.dispatchers import auction_bids
from fleetbid.robot.backend import SimBackend
from fleetbid.robot.driver import Driver
from fleetbid.robot.receiver import Receiver
from support.robots import write_policy


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_sim_backend__moves_x_then_y_at_its_speed() -> None:
    clock = Clock()
    robot = SimBackend((1, 1), speed=0.26, cell_size=0.52, clock=clock)  # 2 s per cell
    robot.navigate((3, 4))
    clock.t = 2.0
    assert robot.position() == pytest.approx((2.0, 1.0))
    clock.t = 5.0
    assert robot.position() == pytest.approx((3.0, 1.5))  # x done after 4 s, then y
    clock.t = 100.0
    assert robot.position() == (3.0, 4.0)
    assert robot.battery() == pytest.approx(1 - 10.0 / 7200.0)


def test_sim_backend__stop_holds_position() -> None:
    clock = Clock()
    robot = SimBackend((0, 0), speed=1.0, cell_size=1.0, clock=clock)
    robot.navigate((5, 0))
    clock.t = 2.5
    robot.stop()
    clock.t = 10.0
    assert robot.position() == (2.5, 0.0)


def task(
    tid: str, start: tuple[int, int], end: tuple[int, int], status: str = "assigned"
) -> protocol.TaskInfo:
    return protocol.TaskInfo(id=tid, start=start, end=end, deadline=100, create=0, status=status)  # type: ignore[arg-type]


def run(driver: Driver, clock: Clock, until: float) -> list[tuple[float, str, str]]:
    out = []
    while clock.t < until:
        clock.t = round(clock.t + 0.25, 6)
        out += [(clock.t, tid, ev) for tid, ev in driver.step()]
    return out


def test_driver__serves_held_tasks_in_order_and_reports_pickup_then_completion() -> None:
    clock = Clock()
    driver = Driver(SimBackend((0, 0), speed=1.0, cell_size=1.0, clock=clock))
    driver.assign(task("a", (0, 0), (2, 0)))  # already on the start cell: pickup at once
    driver.assign(task("b", (2, 1), (0, 1)))
    driver.assign(task("a", (0, 0), (2, 0)))  # a repeated assign is ignored
    assert driver.effective_position() == (0, 1)
    events = run(driver, clock, 10)
    assert events == [
        (0.25, "a", "picked_up"),  # moves from the step that takes the task, 1 cell/s
        (2.25, "a", "completed"),
        (3.25, "b", "picked_up"),
        (5.25, "b", "completed"),
    ]
    assert not driver.busy


def test_driver__cancel_stops_the_current_task_and_sync_replaces_the_list() -> None:
    clock = Clock()
    backend = SimBackend((0, 0), speed=1.0, cell_size=1.0, clock=clock)
    driver = Driver(backend)
    driver.assign(task("a", (4, 0), (4, 4)))
    driver.assign(task("b", (0, 1), (0, 2)))
    run(driver, clock, 1.0)
    driver.cancel("a")
    assert driver.held_ids == ["b"]
    driver.sync([task("c", (1, 0), (1, 2), status="picked_up")])
    assert driver.held_ids == ["c"]
    events = run(driver, clock, 10)
    assert [e[1:] for e in events] == [("c", "completed")]
    driver.pause()
    driver.assign(task("d", (5, 5), (6, 6)))
    assert run(driver, clock, 20) == []
    driver.resume()
    assert [e[1:] for e in run(driver, clock, 40)] == [("d", "picked_up"), ("d", "completed")]


def announce(k: int = 3, queue: int = 0) -> protocol.Announce:
    tasks = [task(f"t{i}", (2 * i, 0), (2 * i, 9), status="queued") for i in range(k)]
    return protocol.Announce(
        round=7, t=0, lookahead=k, queue=queue, grid=(10, 10), horizon=100, tasks=tasks
    )


def test_receiver__sends_one_bid_its_best_and_counts_being_outbid() -> None:
    rx = Receiver("r", 2, auction_bids)
    bid = rx.on_announce(announce(), position=(4, 0), held=0)
    assert bid is not None
    assert [(b.task, b.level) for b in bid.bids] == [("t2", 10)]  # on the start cell of t2
    rx.on_result(protocol.Result(round=7, awards={"t2": "other"}))
    assert (rx.won, rx.outbid) == (0, 1)
    assert rx.on_announce(announce(), position=(4, 0), held=1) is None  # holds N + 1


def test_bid_generator__policy_runs_with_numpy_and_bids_its_greedy_action(tmp_path: Path) -> None:
    write_policy(tmp_path / "p")
    bidder = load_bidder("auction", tmp_path / "p")
    rx = Receiver("r", 2, bidder)
    view = rx.view(announce(), (0, 0), 0)
    levels = bidder(view, np.random.default_rng(0))
    from fleetbid.core import observe

    q = bidder.q_values(observe(view))  # type: ignore[attr-defined]
    assert levels.tolist() == np.argmax(q, axis=-1).tolist()
    assert levels.shape == (1, 3)
    assert rx.on_announce(announce(), (0, 0), 0) is not None


@pytest.mark.parametrize(
    ("setup", "message"),
    [
        (lambda p: None, "is not a folder"),
        (lambda p: p.mkdir(), "policy.json is missing"),
        (lambda p: write_policy(p, format="torch"), "not a fleetbid policy"),
        (lambda p: write_policy(p, version=9), "version 9"),
        (lambda p: write_policy(p, features=["x"]), "features differ"),
    ],
)
def test_bid_generator__bad_policy_folder_is_a_config_error(
    tmp_path: Path, setup: object, message: str
) -> None:
    folder = tmp_path / "policy"
    setup(folder)  # type: ignore[operator]
    with pytest.raises(ConfigError, match=message):
        load_bidder(None, folder)


def test_bid_generator__default_is_the_auction_rule_and_unknown_names_fail() -> None:
    assert load_bidder(None, None) is auction_bids
    with pytest.raises(ConfigError, match="unknown bidder 'dqn'"):
        load_bidder("dqn", None)
