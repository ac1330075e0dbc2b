"""The dashboard in a real browser (Debian Chromium via Playwright) against a real
``fleetbid demo``: live map, queue, auction view, KPIs, the operator's controls, the training
view; screenshots of the main views at desktop and phone size go to ``docs/img/``."""

from __future__ import annotations

import random
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from support.common import wait_until
from support.dashboard import PHONE, ROBOTS, SHOTS, Demo, Page

LIVE = "body[data-updates]"


@pytest.fixture(autouse=True)
def _dispatching(demo: Demo) -> Iterator[None]:
    """Each test starts and ends with the demo dispatching as it was started (on-board bids,
    K = 5, not paused), whatever an earlier test did."""
    normal = {"paused": False, "lookahead": 5, "dispatcher": "hungarian", "bidding": "mixed"}
    assert demo.patch(normal).status_code == 200
    yield
    assert demo.patch(normal).status_code == 200


def _open(p: Page, path: str = "/") -> Any:
    page = p.page
    page.goto(path)
    if path == "/":
        page.wait_for_function("() => +(document.body.dataset.updates || 0) >= 2", timeout=15000)
    return page


def _positions(page: Any) -> dict[str, tuple[str, str]]:
    return dict(
        page.eval_on_selector_all(
            "g.robot",
            "gs => gs.map(g => [g.dataset.robot, [g.dataset.x, g.dataset.y]])",
        )
    )


def _click_cell(page: Any, x: int, y: int) -> None:
    page.locator(f'rect[data-cell="{x},{y}"]').click(force=True)


def _wait_paused(demo: Demo, paused: bool) -> None:
    wait_until(lambda: demo.get("/auctioneer")["paused"] is paused, 10, f"paused={paused}")


def test_dashboard__loads_without_errors_and_robots_move(page: Page, demo: Demo) -> None:
    pg = _open(page)
    assert pg.locator("#conn").inner_text() == "live"
    wait_until(lambda: pg.locator("g.robot").count() == ROBOTS, 10, "a marker per robot")
    first = _positions(pg)
    assert len(first) == ROBOTS
    wait_until(lambda: _positions(pg) != first, 30, "robot markers to move")
    # every robot also appears in the robots table, with its queue column
    assert pg.locator("#robots tbody tr").count() == ROBOTS
    pg.wait_for_selector("#rounds .round table", timeout=20000)
    pg.wait_for_selector('#kpis dd[data-kpi="completed"]')
    pg.wait_for_function(
        "() => document.querySelectorAll('svg.chart path.series').length >= 5", timeout=20000
    )
    wait_until(lambda: demo.get("/metrics")["completed"] >= 2, 40, "completions")
    pg.wait_for_timeout(1500)
    page.shot("dashboard-desktop", full=True)
    assert page.errors == []


def test_dashboard__task_created_on_the_map_is_queued_awarded_and_completed(
    page: Page, demo: Demo
) -> None:
    pg = _open(page)
    # pause first, so the task is seen in the queue before a round takes it
    pg.get_by_role("button", name="Pause dispatching").click()
    _wait_paused(demo, True)
    _click_cell(pg, 1, 8)
    _click_cell(pg, 8, 2)
    assert pg.locator("#sx").input_value() == "1" and pg.locator("#sy").input_value() == "8"
    assert pg.locator("#ex").input_value() == "8" and pg.locator("#ey").input_value() == "2"
    pg.locator("#ability").select_option("0")
    pg.locator("#deadline").fill("200")
    pg.get_by_role("button", name="Create task").click()
    pg.wait_for_function("() => document.getElementById('create-msg').dataset.task")
    tid = pg.locator("#create-msg").get_attribute("data-task")
    assert tid
    task = demo.get(f"/tasks/{tid}")
    assert (task["start"], task["end"], task["ability"], task["status"]) == (
        [1, 8],
        [8, 2],
        0,
        "queued",
    )
    pg.wait_for_selector(f'#queue tr[data-task="{tid}"]', timeout=5000)
    pg.wait_for_selector(f'g.task[data-task="{tid}"].st-queued', state="attached")
    page.shot("dashboard-queue-paused")
    pg.get_by_role("button", name="Resume dispatching").click()
    _wait_paused(demo, False)
    # awarded by a round: the auction view shows that round's bids on the task
    pg.wait_for_selector(f'#rounds thead code[title="{tid}"]', state="attached", timeout=20000)
    done = wait_until(
        lambda: (t := demo.get(f"/tasks/{tid}"))["status"] == "completed" and t, 60, "completion"
    )
    rnd = next(a["round"] for a in done["assignments"] if a["round"] is not None)
    m = demo.get(f"/rounds/{rnd}/matrix")
    k = m["tasks"].index(tid)
    winner = m["robots"].index(done["assignments"][-1]["robot"])
    assert m["winners"][k] == m["robots"][winner]
    assert m["kept"][winner][k] > 0
    pg.wait_for_selector(f'g.task[data-task="{tid}"].st-completed', state="attached")
    assert page.errors == []


def test_dashboard__cancel_and_pause(page: Page, demo: Demo) -> None:
    pg = _open(page)
    pg.get_by_role("button", name="Pause dispatching").click()
    _wait_paused(demo, True)
    # the button shows the server's state once the page's request has come back
    pg.wait_for_selector('#pause[aria-pressed="true"]', state="attached", timeout=10_000)
    assert pg.locator("#pause").get_attribute("aria-pressed") == "true"
    pg.wait_for_timeout(1200)  # a round that had begun before the pause ends
    rounds = demo.get("/auctioneer")["rounds"]
    tid = demo.http.post("/api/tasks", json={"start": [0, 0], "end": [9, 9]}).json()["id"]
    pg.get_by_role("button", name=f"cancel task {tid}").click()
    wait_until(lambda: demo.get(f"/tasks/{tid}")["status"] == "cancelled", 10, "cancelled")
    pg.wait_for_selector(f'#queue tr[data-task="{tid}"]', state="detached", timeout=5000)
    # while paused, no round runs
    pg.wait_for_timeout(1500)
    assert demo.get("/auctioneer")["rounds"] == rounds
    pg.get_by_role("button", name="Resume dispatching").click()
    _wait_paused(demo, False)
    assert page.errors == []


def test_dashboard__assign_to_a_chosen_robot(page: Page, demo: Demo) -> None:
    pg = _open(page)
    pg.get_by_role("button", name="Pause dispatching").click()
    _wait_paused(demo, True)
    tid = demo.http.post("/api/tasks", json={"start": [2, 2], "end": [3, 7]}).json()["id"]
    pg.get_by_label(f"select task {tid}").check()
    pg.locator("#assign-robot").select_option("amr-3")
    pg.get_by_role("button", name="Assign", exact=True).click()
    wait_until(lambda: demo.get(f"/tasks/{tid}")["robot"] == "amr-3", 10, "assignment")
    pg.get_by_role("button", name="Resume dispatching").click()
    _wait_paused(demo, False)
    assert page.errors == []


def test_dashboard__switching_the_dispatcher_changes_the_next_rounds(
    page: Page, demo: Demo
) -> None:
    pg = _open(page)
    before = demo.get("/auctioneer")["rounds"]
    pg.locator("#dispatcher").select_option("greedy")
    wait_until(lambda: demo.get("/auctioneer")["bidding"] == "server", 10, "server bidding")
    assert demo.get("/auctioneer")["dispatcher"] == "greedy"
    # the next rounds: greedy, server-side bids for every robot, shown in the auction view
    pg.wait_for_selector("#rounds caption:has-text('greedy · server bids')", timeout=20000)
    rounds = wait_until(
        lambda: [r for r in demo.get("/rounds?limit=20") if r["id"] > before], 20, "new rounds"
    )
    assert rounds[0]["dispatcher"] == "greedy", [(r["id"], r["dispatcher"]) for r in rounds]
    newest = demo.get(f"/rounds/{rounds[0]['id']}/matrix")
    assert set(newest["source"]) == {"server"} and newest["dispatcher"] == "greedy"
    # the report's rule bids on every task it can take: with several tasks in the window the
    # look-ahead rule zeroes all but each robot's highest bid, and the view strikes them out
    pg.locator("#dispatcher").select_option("auction")
    wait_until(lambda: demo.get("/auctioneer")["dispatcher"] == "auction", 10, "auction")
    assert demo.patch({"paused": True}).status_code == 200
    pg.wait_for_timeout(800)
    for start, end in (([0, 1], [5, 5]), ([9, 8], [2, 2]), ([4, 0], [4, 9]), ([7, 3], [1, 6])):
        demo.http.post("/api/tasks", json={"start": start, "end": end})
    assert demo.patch({"paused": False}).status_code == 200
    pg.wait_for_selector("#rounds td.zeroed", state="attached", timeout=20000)
    pg.locator("#auction-panel").scroll_into_view_if_needed()
    pg.locator("#auction-panel").screenshot(path=str(SHOTS / "dashboard-auction.png"))
    # K at run time
    pg.locator("#lookahead").fill("3")
    pg.get_by_role("button", name="Apply K").click()
    wait_until(lambda: demo.get("/auctioneer")["lookahead"] == 3, 10, "K = 3")
    pg.locator("#dispatcher").select_option("onboard")
    wait_until(lambda: demo.get("/auctioneer")["bidding"] == "mixed", 10, "on-board bidding")
    assert demo.patch({"lookahead": 5}).status_code == 200
    assert page.errors == []


def test_training_view__lists_runs_and_plots_smoothed_curves(page: Page, demo: Demo) -> None:
    pg = _open(page, "/training")
    pg.wait_for_selector('#runs tr[data-run="dqn-small"]')
    assert pg.locator('#runs tr[data-run="partial"]').count() == 1
    pg.get_by_role("button", name="show curves of run dqn-small").click()
    for col in ("reward", "delay_mean", "leadtime_mean", "norm_distance"):
        pg.wait_for_selector(f'svg.chart[data-col="{col}"] path.series.smooth')
    d0 = pg.locator('svg[data-col="reward"] path.smooth').get_attribute("d")
    pg.locator("#alpha").fill("1")
    pg.wait_for_function(
        "d0 => document.querySelector('svg[data-col=\"reward\"] path.smooth')"
        ".getAttribute('d') !== d0",
        arg=d0,
    )
    pg.locator("#alpha").fill("0.1")
    page.shot("training-desktop")
    # the partial run: only the columns it has (a blank cell is a gap, not an error)
    pg.get_by_role("button", name="show curves of run partial").click()
    pg.wait_for_function("() => document.querySelectorAll('svg.chart').length === 1")
    pg.wait_for_selector('svg.chart[data-col="reward"] path.series.smooth')
    assert page.errors == []


def test_training_view__loads_a_policy_into_the_live_fleet(
    page: Page, demo: Demo, runs_dir: Path
) -> None:
    if (runs_dir / "dqn-small" / "HAS_POLICY").read_text() != "True":
        pytest.skip("this build cannot load the hand-made policy (fleetbid.core.policy)")
    pg = _open(page, "/training")
    pg.get_by_role("button", name="load the policy of run dqn-small into the fleet").click()
    pg.wait_for_selector("#run-msg:has-text('Policy of dqn-small loaded')")
    a = demo.get("/auctioneer")
    assert a["dispatcher"].startswith("policy:") and a["dispatcher"].endswith("dqn-small")
    assert a["bidding"] == "server"
    # the next rounds are bid by the policy, and the fleet view offers it as the dispatcher
    before = a["rounds"]
    wait_until(
        lambda: any(
            r["id"] > before and r["dispatcher"] == a["dispatcher"]
            for r in demo.get("/rounds?limit=5")
        ),
        20,
        "a round bid by the policy",
    )
    pg.goto("/")
    pg.wait_for_function("() => document.getElementById('dispatcher').value === 'policy:dqn-small'")
    assert demo.patch({"dispatcher": "hungarian", "bidding": "mixed"}).status_code == 200
    assert page.errors == []


def test_dashboard__phone_size(phone: Page, demo: Demo) -> None:
    pg = _open(phone)
    # what sticks out past the screen, other than content of a scrolled box
    too_wide = """() => [...document.querySelectorAll("body *")]
        .filter((e) => !e.parentElement.closest(".scroll"))
        .filter((e) => e.getBoundingClientRect().right > 390.5)
        .map((e) => e.id || e.className || e.tagName)"""
    width = pg.evaluate("() => document.documentElement.scrollWidth")
    assert width <= PHONE["width"], f"horizontal scrolling at phone width: {pg.evaluate(too_wide)}"
    # and again with every panel filled: auction rounds, held tasks and KPI charts drawn
    pg.wait_for_selector("#rounds .round table", timeout=20000)
    pg.wait_for_selector("#charts svg.chart", timeout=20000)
    pg.wait_for_timeout(800)
    width = pg.evaluate("() => document.documentElement.scrollWidth")
    assert width <= PHONE["width"], f"horizontal scrolling at phone width: {pg.evaluate(too_wide)}"
    assert pg.locator("g.robot").count() == ROBOTS
    phone.shot("dashboard-phone")
    pg.goto("/training")
    pg.wait_for_selector('svg.chart[data-col="reward"] path.series.smooth')
    width = pg.evaluate("() => document.documentElement.scrollWidth")
    assert width <= PHONE["width"], f"training view scrolls sideways: {pg.evaluate(too_wide)}"
    phone.shot("training-phone")
    assert phone.errors == []


def test_dashboard__keyboard_creates_a_task(page: Page, demo: Demo) -> None:
    pg = _open(page)
    # on the map: arrows move the cursor from [0, 0], Enter picks start then end
    pg.locator("#map").focus()
    for key in ("ArrowRight", "ArrowRight", "ArrowUp", "Enter", "ArrowUp", "ArrowUp", "Enter"):
        pg.keyboard.press(key)
    values = [pg.locator(f"#{i}").input_value() for i in ("sx", "sy", "ex", "ey")]
    assert values == ["2", "1", "2", "3"]
    # or typed into the form
    pg.locator("#sx").focus()
    for value in ("4", "4", "6", "6"):
        pg.keyboard.press("Control+A")
        pg.keyboard.type(value)
        pg.keyboard.press("Tab")
    pg.locator("#create button[type=submit]").focus()
    pg.keyboard.press("Enter")
    pg.wait_for_function("() => document.getElementById('create-msg').dataset.task")
    tid = pg.locator("#create-msg").get_attribute("data-task")
    assert demo.get(f"/tasks/{tid}")["start"] == [4, 4]
    assert page.errors == []


def test_dashboard__stays_smooth_at_100_robots(page: Page, demo: Demo) -> None:
    """94 REST robots join the demo's 6 and move every half second; the page renders each
    update of 100 markers well within the update interval. (Last: it disturbs the demo.)"""
    extra = [f"rest-{i:02d}" for i in range(100 - ROBOTS)]
    rng = random.Random(7)
    cells = {rid: (rng.randrange(10), rng.randrange(10)) for rid in extra}
    for rid in extra:
        r = demo.http.post(
            "/api/robots", json={"id": rid, "ability": 2, "position": list(cells[rid])}
        )
        assert r.status_code == 201, r.text
    try:
        pg = _open(page)
        wait_until(lambda: pg.locator("g.robot").count() == 100, 15, "100 markers")
        pg.evaluate("() => { window.fleetbidStats.renderMs.length = 0; }")
        for _ in range(6):
            # every robot moves and reports a new battery level; then the page renders the
            # update while this test is quiet (on a 2-core machine the reports would compete
            # with the browser for the CPU and time the machine, not the page)
            for rid in extra:
                x, y = cells[rid]
                cells[rid] = (min(9, max(0, x + rng.choice((-1, 1)))), y)
                demo.http.put(
                    f"/api/robots/{rid}/state",
                    json={"position": list(cells[rid]), "battery": 0.5 + rng.random() / 2},
                )
            pg.wait_for_timeout(1200)
        times = sorted(pg.evaluate("() => window.fleetbidStats.renderMs"))
        assert len(times) >= 5
        median = times[len(times) // 2]
        parts = pg.evaluate("() => window.fleetbidStats.parts")
        # an update every 0.5 s: rendering one must stay well inside that, even on a loaded
        # 2-core CI machine (an idle one takes 5-15 ms)
        assert median < 100, f"median render {median:.1f} ms of {times}; by part {parts}"
        page.shot("dashboard-100-robots")
        assert page.errors == []
    finally:
        for rid in extra:
            demo.http.delete(f"/api/robots/{rid}")
