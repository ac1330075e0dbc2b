"""The dashboard on a floor layout (SPEC §10) in a real browser (Debian Chromium via
Playwright) against a real ``fleetbid demo --layout``: the drawn floor is the layout of
``GET /api/layout`` (nodes, lanes with arrows on the one-way ones, stations by kind in the
palette's colours), robot markers sit at their reported metric x/y, routes run along the lanes
(the service's own quickest route, not straight lines), a click picks the nearest station, zoom
and pan change the view box, and zooming and panning a generated floor of 1 000+ nodes with
200 robots stays smooth. The screenshot ``docs/img/dashboard-layout.png`` is taken here."""

from __future__ import annotations

import itertools
import json
import math
import re
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from matplotlib.colors import to_rgb

from fleetbid.contracts import palette
from fleetbid.core.layout import load_layout
from support.common import wait_until
from support.dashboard import DESKTOP, PHONE, SHOTS, Demo, Page

SPEED = 2.6  # the demos' robot speed [m/s]: a step is 1 / 2.6 s
WAREHOUSE_ROBOTS = 3
BIG_ROBOTS = 200


def _start(d: Demo, robots: int) -> Demo:
    def ready() -> bool:
        d.running()
        try:
            return len(d.get("/robots")) >= robots and d.get("/layout")["version"] is not None
        except httpx.HTTPError:
            return False

    try:
        wait_until(ready, 90, "the demo on its layout")
    except BaseException:
        d.stop()
        raise
    return d


@pytest.fixture(scope="module")
def warehouse(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Demo]:
    """``fleetbid demo --layout fleetbid-warehouse``: 3 robot agents, tasks from the stations."""
    d = Demo(
        tmp_path_factory.mktemp("floor-demo"),
        *("--layout", "fleetbid-warehouse", "--robots", str(WAREHOUSE_ROBOTS)),
        *("--tasks-per-minute", "20", "--speed", str(SPEED)),
    )
    try:
        yield _start(d, WAREHOUSE_ROBOTS)
    finally:
        d.stop()


@pytest.fixture
def floor_page(browser: Any, warehouse: Demo) -> Iterator[Page]:
    ctx = browser.new_context(viewport=DESKTOP, base_url=warehouse.url)
    try:
        yield Page(ctx.new_page())
    finally:
        ctx.close()


@pytest.fixture(autouse=True)
def _dispatching(request: pytest.FixtureRequest) -> Iterator[None]:
    """The warehouse demo dispatches normally at the start and end of each test using it."""
    if "warehouse" not in request.fixturenames:
        yield
        return
    demo: Demo = request.getfixturevalue("warehouse")
    normal = {"paused": False, "lookahead": 5, "dispatcher": "hungarian", "bidding": "mixed"}
    assert demo.patch(normal).status_code == 200
    yield
    assert demo.patch(normal).status_code == 200


def _open(p: Page) -> Any:
    page = p.page
    page.goto("/")
    page.wait_for_function("() => +(document.body.dataset.updates || 0) >= 2", timeout=20000)
    page.wait_for_selector("#map g.floor", state="attached")
    return page


def _layout(demo: Demo) -> dict[str, Any]:
    layout: dict[str, Any] = demo.get("/layout")["layout"]
    return layout


def _view_box(page: Any) -> list[float]:
    return [float(v) for v in page.locator("#map").get_attribute("viewBox").split()]


def _vertices(d: str) -> list[tuple[float, float]]:
    return [(float(x), float(y)) for x, y in re.findall(r"[ML](-?[\d.]+),(-?[\d.]+)", d)]


def _node_at(layout: dict[str, Any], x: float, y: float) -> str:
    """The id of the node drawn at SVG point (x, y) (SVG y is the floor's -y)."""
    best = min(layout["nodes"], key=lambda n: (n["x"] - x) ** 2 + (n["y"] + y) ** 2)
    assert math.hypot(best["x"] - x, best["y"] + y) < 1e-3, f"({x}, {y}) is no node"
    node_id: str = best["id"]
    return node_id


def _screen_of(page: Any, x: float, y: float) -> tuple[float, float]:
    """Where the floor's metric point (x, y) is on the screen now."""
    sx, sy = page.evaluate(
        """([x, y]) => { const svg = document.getElementById("map");
        const p = svg.createSVGPoint(); p.x = x; p.y = -y;
        const q = p.matrixTransform(svg.getScreenCTM()); return [q.x, q.y]; }""",
        [x, y],
    )
    return float(sx), float(sy)


# screen px -> SVG user units of the map, as the browser maps them now
TO_SVG = """([x, y]) => { const s = document.getElementById('map'); const p = s.createSVGPoint();
    p.x = x; p.y = y; const q = p.matrixTransform(s.getScreenCTM().inverse());
    return [q.x, q.y]; }"""


def _stations(layout: dict[str, Any], kinds: set[str]) -> list[dict[str, Any]]:
    return [n for n in layout["nodes"] if n.get("station", {}).get("kind") in kinds]


# ----------------------------------------------------------------------------- the floor


def test_floor__draws_nodes_lanes_arrows_and_stations_of_the_layout(
    floor_page: Page, warehouse: Demo
) -> None:
    pg = _open(floor_page)
    body = warehouse.get("/layout")
    layout = body["layout"]
    assert body["map_id"] == "fleetbid-warehouse" and body["grid"] is None
    floor = pg.locator("#map g.floor")
    assert floor.get_attribute("data-map-id") == "fleetbid-warehouse"
    assert floor.get_attribute("data-version") == str(body["version"])
    # every node once, at its coordinates
    drawn = pg.eval_on_selector_all(
        "#map .nodes circle",
        "cs => cs.map(c => [c.dataset.node, +c.getAttribute('cx'), +c.getAttribute('cy')])",
    )
    assert len(drawn) == len(layout["nodes"]) == body["nodes"]
    assert {n: (x, -y) for n, x, y in drawn} == {
        n["id"]: (pytest.approx(n["x"], abs=1e-3), pytest.approx(n["y"], abs=1e-3))
        for n in layout["nodes"]
    }
    # every directed edge: a two-way lane draws a pair of opposite edges, a one-way lane one
    edges = {(e["from"], e["to"]) for e in layout["edges"]}
    lanes = pg.eval_on_selector_all(
        "#map .lanes .lane",
        """ls => ls.map(l => [l.dataset.from, l.dataset.to, l.classList.contains('one-way'),
            getComputedStyle(l).markerMid, +l.dataset.edges])""",
    )
    assert sum(n for *_, n in lanes) == len(layout["edges"]) == body["edges"]
    one_way = {(a, b) for a, b in edges if (b, a) not in edges}
    assert one_way, "the warehouse has one-way rack aisles"
    drawn_one_way = {(a, b) for a, b, one, _, _ in lanes if one}
    assert drawn_one_way == one_way  # the direction drawn is the edge's
    for a, b, one, marker, _ in lanes:
        assert ("lane-arrow" in marker) is one, (a, b, marker)  # arrows on one-way lanes only
        assert (a, b) in edges and (one or (b, a) in edges)
    # the arrow points from `from` to `to`: the lane's middle vertex carries it
    d = pg.locator("#map .lane.one-way").first.get_attribute("d")
    (x1, y1), (xm, ym), (x2, y2) = _vertices(d)
    assert (xm, ym) == (
        pytest.approx((x1 + x2) / 2, abs=1e-3),
        pytest.approx((y1 + y2) / 2, abs=1e-3),
    )
    # stations by kind, each in its kind's colour from the palette
    kinds = Counter(n["station"]["kind"] for n in layout["nodes"] if "station" in n)
    assert sum(kinds.values()) == body["stations"]
    marks = pg.eval_on_selector_all(
        "#map .stations .stn", "ss => ss.map(s => [s.dataset.kind, getComputedStyle(s).fill])"
    )
    assert Counter(k for k, _ in marks) == kinds
    for kind, fill in marks:
        rgb = tuple(round(255 * v) for v in to_rgb(palette.STATION_COLORS[kind]))
        assert fill == f"rgb({rgb[0]}, {rgb[1]}, {rgb[2]})", (kind, fill)
    # the form offers stations, not cells
    assert pg.locator("#floor-ends").is_visible() and not pg.locator("#cell-ends").is_visible()
    starts = pg.eval_on_selector_all("#s-node option", "os => os.map(o => o.value).filter(Boolean)")
    assert sorted(starts) == sorted(n["id"] for n in _stations(layout, {"pickup", "both"}))
    assert floor_page.errors == []


def test_floor__robots_sit_at_their_reported_xy_and_move_along_the_lanes(
    floor_page: Page, warehouse: Demo
) -> None:
    pg = _open(floor_page)
    wait_until(lambda: pg.locator("g.robot").count() == WAREHOUSE_ROBOTS, 15, "the markers")
    # the demo's robots drive: their markers move
    first = pg.eval_on_selector_all("g.robot", "gs => gs.map(g => g.style.transform)")
    wait_until(
        lambda: pg.eval_on_selector_all("g.robot", "gs => gs.map(g => g.style.transform)") != first,
        30,
        "the markers to move",
    )
    # a REST robot half-way along the main corridor, then half-way into an aisle: its marker
    # is drawn at each reported x/y, and between the two it drove round the corner node
    layout = _layout(warehouse)
    xy = {n["id"]: (n["x"], n["y"]) for n in layout["nodes"]}
    edges = {(e["from"], e["to"]) for e in layout["edges"]}
    a, b, c = "main-01", "main-02", "aisle-01-00"
    assert (a, b) in edges and (b, c) in edges and xy[a][1] == xy[b][1] != xy[c][1]
    rid = "rest-pin"
    r = warehouse.http.post(
        "/api/robots", json={"id": rid, "ability": 1, "position": list(xy[a]), "node": a}
    )
    assert r.status_code == 201, r.text
    marker = pg.locator(f'g.robot[data-robot="{rid}"]')
    try:
        for u, v, via in ((a, b, None), (b, c, b)):
            (ux, uy), (vx, vy) = xy[u], xy[v]
            mid = [(ux + vx) / 2, (uy + vy) / 2]
            put = {"position": mid, "node": u, "next_node": v, "progress": 0.5}
            assert warehouse.http.put(f"/api/robots/{rid}/state", json=put).status_code == 200
            robot = warehouse.get(f"/robots/{rid}")
            assert robot["edge"] == [u, v] and robot["position"] == pytest.approx(mid)
            marker.wait_for(state="attached", timeout=10000)
            pg.wait_for_function(
                "([id, x, y]) => { const g = document.querySelector(`g.robot[data-robot='${id}']`);"
                " return g.dataset.x === x && g.dataset.y === y; }",
                arg=[rid, f"{mid[0]:.2f}", f"{mid[1]:.2f}"],
                timeout=10000,
            )
            if via:
                assert marker.get_attribute("data-via") == via  # round the corner, not across
            pg.wait_for_timeout(700)  # the marker's move between two reports has ended
            box = marker.locator("circle.body").bounding_box()
            cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
            ex, ey = _screen_of(pg, *robot["position"])
            assert (cx, cy) == (pytest.approx(ex, abs=1.5), pytest.approx(ey, abs=1.5))
    finally:
        warehouse.http.delete(f"/api/robots/{rid}")
    assert floor_page.errors == []


def test_floor__routes_are_the_service_route_along_the_lanes(
    floor_page: Page, warehouse: Demo
) -> None:
    """A held task's route (robot → start → end) and a selected queued task's route (start →
    end) are polylines through the layout's nodes along its edges: the service's quickest
    route (core.layout's Layout.route at the fleet's speed), not straight lines."""
    pg = _open(floor_page)
    layout = _layout(warehouse)
    model = load_layout("fleetbid-warehouse")
    ids = [n.id for n in model.nodes]
    edges = {(e["from"], e["to"]) for e in layout["edges"]}

    def service_route(a: str, b: str) -> list[str]:
        return [ids[i] for i in model.route(a, b, SPEED)]

    def check_polyline(d: str, want: list[str], skip_first: bool) -> None:
        pts = _vertices(d)
        nodes = [_node_at(layout, x, y) for x, y in pts[1 if skip_first else 0 :]]
        assert nodes == want
        for u, v in itertools.pairwise(nodes):
            assert (u, v) in edges, f"{u}→{v} is no edge of the layout"
        xs, ys = {round(x, 3) for x, _ in pts}, {round(y, 3) for _, y in pts}
        assert len(pts) > 3 and len(xs) > 1 and len(ys) > 1  # it turns: no straight line

    assert warehouse.patch({"paused": True}).status_code == 200
    pg.wait_for_timeout(1200)  # a round begun before the pause ends
    rid, home = "rest-route", "park-1"
    x, y = next((n["x"], n["y"]) for n in layout["nodes"] if n["id"] == home)
    r = warehouse.http.post(
        "/api/robots", json={"id": rid, "ability": 0, "position": [x, y], "node": home}
    )
    assert r.status_code == 201, r.text
    try:
        beat = {"position": [x, y], "node": home, "status": "idle"}
        assert warehouse.http.put(f"/api/robots/{rid}/state", json=beat).status_code == 200
        held = warehouse.http.post(
            "/api/tasks", json={"start": "aisle-08-09", "end": "dock-1", "robot": rid}
        ).json()
        queued = warehouse.http.post(
            "/api/tasks", json={"start": "aisle-01-03", "end": "dock-6"}
        ).json()
        assert (held["start_node"], held["end_node"]) == ("aisle-08-09", "dock-1")
        route = pg.locator(f'path.route[data-route="{rid}"]')
        route.wait_for(state="attached", timeout=15000)
        check_polyline(
            route.get_attribute("d"),
            service_route(home, "aisle-08-09") + service_route("aisle-08-09", "dock-1")[1:],
            skip_first=True,  # the first vertex is the robot itself
        )
        # the queued task, selected in the queue: its route from start to end
        pg.get_by_label(f"select task {queued['id']}").check()
        sel = pg.locator(f'path.task-route[data-task-route="{queued["id"]}"]')
        sel.wait_for(state="attached", timeout=5000)
        check_polyline(sel.get_attribute("d"), service_route("aisle-01-03", "dock-6"), False)
        warehouse.http.post(f"/api/tasks/{queued['id']}/cancel")
        warehouse.http.post(f"/api/tasks/{held['id']}/cancel")
    finally:
        warehouse.http.delete(f"/api/robots/{rid}")
    assert floor_page.errors == []


def test_floor__a_click_picks_the_nearest_station_and_creates_the_task(
    floor_page: Page, warehouse: Demo
) -> None:
    pg = _open(floor_page)
    assert warehouse.patch({"paused": True}).status_code == 200
    layout = _layout(warehouse)
    nodes = {n["id"]: n for n in layout["nodes"]}
    # a click a little off a pickup station picks it; then a click near a dock picks the dock
    # (the nearest drop station, though the aisle nodes above it are nearer)
    start, dock = nodes["aisle-02-07"], nodes["dock-3"]
    sx, sy = _screen_of(pg, start["x"] + 0.2, start["y"] + 0.1)
    pg.mouse.click(sx, sy)
    assert pg.locator("#s-node").input_value() == "aisle-02-07"
    ex, ey = _screen_of(pg, dock["x"], dock["y"] + 2.2)
    pg.mouse.click(ex, ey)
    assert pg.locator("#e-node").input_value() == "dock-3"
    assert pg.locator('#layer-pick circle.pick-start[data-node="aisle-02-07"]').count() == 1
    assert pg.locator('#layer-pick circle.pick-end[data-node="dock-3"]').count() == 1
    pg.locator("#deadline").fill("300")
    pg.get_by_role("button", name="Create task").click()
    pg.wait_for_function("() => document.getElementById('create-msg').dataset.task")
    tid = pg.locator("#create-msg").get_attribute("data-task")
    task = warehouse.get(f"/tasks/{tid}")
    assert (task["start_node"], task["end_node"], task["status"]) == (
        "aisle-02-07",
        "dock-3",
        "queued",
    )
    # the queue names the stations; the task's marks sit on its nodes
    row = pg.locator(f'#queue tr[data-task="{tid}"]')
    row.wait_for(timeout=5000)
    names = (start["station"]["name"], dock["station"]["name"])
    assert f"{names[0]} → {names[1]}" in row.inner_text()
    mark = pg.locator(f'g.task[data-task="{tid}"]')
    mark.wait_for(state="attached", timeout=5000)
    assert (mark.get_attribute("data-start"), mark.get_attribute("data-end")) == (
        "aisle-02-07",
        "dock-3",
    )
    # the keyboard: arrows move between stations, Enter picks
    pg.locator("#map").focus()
    for key in ("ArrowRight", "Enter", "ArrowDown", "Enter"):
        pg.keyboard.press(key)
    s_id, e_id = pg.locator("#s-node").input_value(), pg.locator("#e-node").input_value()
    assert nodes[s_id]["station"]["kind"] in {"pickup", "both"}
    assert nodes[e_id]["station"]["kind"] in {"drop", "both"}
    warehouse.http.post(f"/api/tasks/{tid}/cancel")
    assert floor_page.errors == []


def test_floor__zoom_and_pan_change_the_view_box(floor_page: Page, warehouse: Demo) -> None:
    pg = _open(floor_page)
    full = _view_box(pg)
    box = pg.locator("#map").bounding_box()
    cx, cy = box["x"] + box["width"] * 0.3, box["y"] + box["height"] * 0.4
    before = pg.evaluate(
        TO_SVG,
        [cx, cy],
    )
    # the wheel zooms about the pointer: the point under it stays put
    pg.mouse.move(cx, cy)
    pg.mouse.wheel(0, -300)
    pg.wait_for_function(
        "w => +document.getElementById('map').getAttribute('viewBox').split(' ')[2] < w",
        arg=full[2],
    )
    zoomed = _view_box(pg)
    assert zoomed[2] < full[2] * 0.7 and zoomed[3] < full[3] * 0.7
    assert zoomed[2] / zoomed[3] == pytest.approx(full[2] / full[3], rel=1e-3)
    after = pg.evaluate(
        TO_SVG,
        [cx, cy],
    )
    assert after == [pytest.approx(before[0], abs=0.05), pytest.approx(before[1], abs=0.05)]
    # the + button zooms further, about the centre
    pg.get_by_role("button", name="Zoom in").click()
    pg.wait_for_function(
        "w => +document.getElementById('map').getAttribute('viewBox').split(' ')[2] < w",
        arg=zoomed[2] * 0.9,
    )
    z2 = _view_box(pg)
    assert z2[2] == pytest.approx(zoomed[2] / 1.5, rel=1e-3)
    # dragging pans by the distance dragged (screen px / px per metre); it is no click
    chosen = pg.locator("#s-node").input_value()
    k = min(box["width"] / z2[2], box["height"] / z2[3])  # px per metre
    pg.mouse.move(box["x"] + 300, box["y"] + 250)
    pg.mouse.down()
    for i in range(1, 11):
        pg.mouse.move(box["x"] + 300 - 8 * i, box["y"] + 250 - 5 * i)
    pg.mouse.up()
    # while dragging, the drawn map only moves; its viewBox follows once the drag rests
    pg.wait_for_function(
        "x => +document.getElementById('map').getAttribute('viewBox').split(' ')[0] !== x",
        arg=z2[0],
    )
    pg.wait_for_function("() => document.getElementById('map').style.transform === ''")
    panned = _view_box(pg)
    assert panned[2:] == z2[2:]
    assert panned[0] - z2[0] == pytest.approx(80 / k, rel=0.02)
    assert panned[1] - z2[1] == pytest.approx(50 / k, rel=0.02)
    assert pg.locator("#s-node").input_value() == chosen
    # − zooms out, the fit button shows the whole floor again
    pg.get_by_role("button", name="Zoom out").click()
    pg.wait_for_timeout(100)
    assert _view_box(pg)[2] == pytest.approx(z2[2] * 1.5, rel=1e-3)
    pg.get_by_role("button", name="Show the whole map").click()
    pg.wait_for_timeout(100)
    assert _view_box(pg) == pytest.approx(full)
    assert floor_page.errors == []


def test_floor__phone_size(browser: Any, warehouse: Demo) -> None:
    ctx = browser.new_context(
        viewport=PHONE,
        base_url=warehouse.url,
        device_scale_factor=2,
        is_mobile=True,
        has_touch=True,
    )
    try:
        p = Page(ctx.new_page())
        pg = _open(p)
        pg.wait_for_timeout(800)
        width = pg.evaluate("() => document.documentElement.scrollWidth")
        assert width <= PHONE["width"], "the floor view scrolls sideways at phone width"
        box = pg.locator("#map").bounding_box()
        assert 0 < box["width"] <= PHONE["width"] and box["height"] > 100
        assert pg.locator("#s-node").bounding_box()["width"] <= PHONE["width"]
        # the zoom buttons are inside the map
        tools = pg.locator(".map-tools").bounding_box()
        assert box["x"] <= tools["x"] and tools["x"] + tools["width"] <= box["x"] + box["width"]
        assert p.errors == []
    finally:
        ctx.close()


def test_floor__screenshot_of_the_warehouse_with_robots_moving(
    floor_page: Page, warehouse: Demo
) -> None:
    pg = _open(floor_page)
    wait_until(lambda: warehouse.get("/metrics")["completed"] >= 1, 60, "a completed task")
    wait_until(lambda: pg.locator("#layer-routes path.route").count() >= 1, 30, "a robot's route")
    pg.wait_for_timeout(300)
    SHOTS.mkdir(parents=True, exist_ok=True)
    pg.locator("#map-panel").screenshot(path=str(SHOTS / "dashboard-layout.png"))
    assert floor_page.errors == []


# ----------------------------------------------------------------------------- 1 000+ nodes


def big_layout(path: Path, cols: int = 36, rows: int = 31) -> dict[str, Any]:
    """A generated warehouse of cols x rows nodes (1.5 m apart): two-way cross aisles every
    6th row and two-way columns every 6th column, the other columns one-way rack aisles
    alternating north and south; pickup stations along the aisles, drops on the south row,
    chargers and parking on the north row."""
    nid = lambda c, r: f"n-{c}-{r}"  # noqa: E731
    nodes, edges = [], []
    for c in range(cols):
        for r in range(rows):
            node: dict[str, Any] = {"id": nid(c, r), "x": 1.5 * c, "y": 1.5 * r}
            if r % 6 == 3 and c % 6:
                node["station"] = {"name": f"P{c}-{r}", "kind": "pickup"}
            elif r == 0 and c % 3 == 1:
                node["station"] = {"name": f"D{c}", "kind": "drop"}
            elif r == rows - 1 and c % 4 == 2:
                node["station"] = {"name": f"C{c}", "kind": "charger" if c % 8 == 2 else "park"}
            nodes.append(node)
    for r in range(0, rows, 6):
        for c in range(cols - 1):
            edges.append({"from": nid(c, r), "to": nid(c + 1, r), "two_way": True})
    for c in range(cols):
        for r in range(rows - 1):
            if c % 6 == 0:
                edges.append({"from": nid(c, r), "to": nid(c, r + 1), "two_way": True})
            elif c % 2:
                edges.append({"from": nid(c, r), "to": nid(c, r + 1), "max_speed": 1.0})
            else:
                edges.append({"from": nid(c, r + 1), "to": nid(c, r), "max_speed": 1.0})
    layout = {
        "format": "fleetbid-layout",
        "version": 1,
        "map_id": "big-hall",
        "name": "big hall",
        "nodes": nodes,
        "edges": edges,
    }
    path.write_text(json.dumps(layout))
    return layout


@pytest.fixture(scope="module")
def big(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Demo]:
    folder = tmp_path_factory.mktemp("big-floor")
    big_layout(folder / "big-hall.json")
    d = Demo(
        folder,
        *("--layout", str(folder / "big-hall.json"), "--robots", "1"),
        *("--tasks-per-minute", "0", "--speed", str(SPEED)),
    )
    try:
        yield _start(d, 1)
    finally:
        d.stop()


# One phase of a scripted zoom and pan through the map's own handlers (wheel and pointer
# events on the map), one event per animation frame; returns the frame-to-frame times [ms].
FRAMES_JS = """async ([phase, steps]) => {
  const svg = document.getElementById("map");
  const r = svg.getBoundingClientRect();
  const frame = () => new Promise((ok) => requestAnimationFrame(ok));
  const deltas = [];
  let last = await frame();
  const tick = async () => {
    const t = await frame();
    deltas.push(t - last);
    last = t;
  };
  const wheel = (i, dy) => svg.dispatchEvent(new WheelEvent("wheel", {
    deltaY: dy, bubbles: true, cancelable: true,
    clientX: r.left + r.width * (0.3 + (0.4 * ((i * 37) % 100)) / 100),
    clientY: r.top + r.height * (0.35 + (0.3 * ((i * 53) % 100)) / 100) }));
  const pointer = (type, x, y) => svg.dispatchEvent(new PointerEvent(type, {
    pointerId: 7, button: 0, clientX: x, clientY: y, bubbles: true }));
  if (phase === "pan") {  // a drag around a circle
    let x = r.left + r.width / 2, y = r.top + r.height / 2;
    pointer("pointerdown", x, y);
    for (let i = 0; i < steps; i++) {
      x += 9 * Math.cos(i / 6); y += 9 * Math.sin(i / 6);
      pointer("pointermove", x, y);
      await tick();
    }
    pointer("pointerup", x, y);
  } else {
    for (let i = 0; i < steps; i++) { wheel(i, phase === "in" ? -40 : 40); await tick(); }
  }
  return deltas;
}"""


def test_floor__zoom_and_pan_stay_smooth_with_1000_nodes_and_200_robots(
    browser: Any, big: Demo
) -> None:
    """A generated floor of 1 116 nodes and 1 680 edges with 200 REST robots that move along
    the lanes while a script zooms in, pans and zooms out, one wheel or pointer event per frame
    (the map's own handlers): the frames (requestAnimationFrame deltas) stay smooth — median
    under 34 ms, the 95th percentile under 100 ms, on a loaded 2-core CI machine (an idle one
    gives 17 and 17-33 ms) — and the static floor is drawn once, never again."""
    body = big.get("/layout")
    layout = body["layout"]
    assert body["nodes"] >= 1000
    ids = [n["id"] for n in layout["nodes"]]
    xy = {n["id"]: (n["x"], n["y"]) for n in layout["nodes"]}
    out: dict[str, list[str]] = {}
    for e in layout["edges"]:
        out.setdefault(e["from"], []).append(e["to"])
    robots = [f"bulk-{i:03d}" for i in range(BIG_ROBOTS)]
    at = {rid: ids[(i * 7919) % len(ids)] for i, rid in enumerate(robots)}
    for i, rid in enumerate(robots):
        x, y = xy[at[rid]]
        r = big.http.post(
            "/api/robots", json={"id": rid, "ability": i % 3, "position": [x, y], "node": at[rid]}
        )
        assert r.status_code == 201, r.text
    progress = dict.fromkeys(robots, 0.0)

    def report_all(share: float) -> None:
        # every robot drives on along its lane (onto the next one at a node) and reports
        for rid in robots:
            a = at[rid]
            b = out[a][0]
            progress[rid] += share
            if progress[rid] >= 1:
                at[rid], progress[rid] = b, 0.0
                a, b = b, out[b][0]
            (ax, ay), (bx, by) = xy[a], xy[b]
            p = progress[rid]
            big.http.put(
                f"/api/robots/{rid}/state",
                json={
                    "position": [ax + p * (bx - ax), ay + p * (by - ay)],
                    "node": a,
                    "next_node": b,
                    "progress": p,
                },
            )

    ctx = browser.new_context(viewport=DESKTOP, base_url=big.url)
    try:
        p = Page(ctx.new_page())
        pg = _open(p)
        wait_until(lambda: pg.locator("g.robot").count() == BIG_ROBOTS + 1, 20, "201 markers")
        assert pg.locator("#map .nodes circle").count() == len(layout["nodes"])
        lanes = pg.eval_on_selector_all(
            "#map .lane", "ls => ls.reduce((s, l) => s + +l.dataset.edges, 0)"
        )
        assert lanes == len(layout["edges"])
        floor = pg.locator("#map g.floor").element_handle()
        places = (
            "() => [...document.querySelectorAll('g.robot')].map(g => g.dataset.x + g.dataset.y)"
        )
        before = pg.evaluate(places)
        deltas: list[float] = []
        for phase in ("in", "pan", "pan", "out"):
            # the robots report new places along the lanes; while the page animates their
            # markers there, the script zooms or pans (the reports come first: on a 2-core
            # machine, sent meanwhile they would time the machine rather than the page)
            report_all(0.45)
            seen = pg.evaluate("() => +document.body.dataset.updates")
            pg.wait_for_function("n => +document.body.dataset.updates >= n + 1", arg=seen + 1)
            deltas += pg.evaluate(FRAMES_JS, [phase, 45])
        deltas = sorted(deltas)
        p50, p95 = deltas[len(deltas) // 2], deltas[int(0.95 * (len(deltas) - 1))]
        print(
            f"frame times over {len(deltas)} frames: p50 {p50:.1f} ms, p95 {p95:.1f} ms,"
            f" max {deltas[-1]:.1f} ms"
        )
        # the floor was never redrawn: the same element; the robots moved meanwhile
        moved = sum(a != b for a, b in zip(before, pg.evaluate(places), strict=True))
        assert moved >= BIG_ROBOTS * 0.9, f"{moved} markers moved"
        assert pg.evaluate(
            "f => f.isConnected && f === document.querySelector('#map g.floor')", floor
        )
        assert pg.evaluate("() => +document.getElementById('map').dataset.zoom") == pytest.approx(
            1, abs=1e-6
        )
        assert len(deltas) == 180
        assert p50 < 34 and p95 < 100, f"p95 frame {p95:.1f} ms (p50 {p50:.1f}) of {deltas}"
        assert p.errors == []
    finally:
        ctx.close()
        for rid in robots:
            big.http.delete(f"/api/robots/{rid}")
