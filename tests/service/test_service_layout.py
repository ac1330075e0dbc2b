"""The fleet service on a floor layout (SPEC §10, issue 6): ``--layout`` loaded and checked at
start, stored in the database with its version (a restart keeps it, a new one fails the open
tasks whose places vanished), ``GET /api/layout``, tasks by station name or node id, dispatch
on travel times, robots' places on the layout, and ``fleetbid robot`` driving routes on it.

The floor of most tests, ``hall`` (metres)::

    d P2 (0,3) ── f (7,1)              e D2 (8,3)
    │                                  │
    a D1 (0,0) ── b (4,0) ── c P1 (8,0) ←── z (12,0)   (one way: nothing reaches z)

Two-way lanes a–b, b–c, a–d, d–f, c–e. From f the route to c runs f→d→a→b→c (18 steps),
though c is 1.4 m away: on the layout a robot at a (8 steps) is nearer to c than one at f.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import create_engine, func, select

from fleetbid.service.db.models import Event, LayoutVersion, Task
from support.common import fleetbid_cmd, wait_until
from support.servers import FAST, Live

NODES: list[dict[str, Any]] = [
    {"id": "a", "x": 0, "y": 0, "station": {"name": "D1", "kind": "drop"}},
    {"id": "b", "x": 4, "y": 0},
    {"id": "c", "x": 8, "y": 0, "station": {"name": "P1", "kind": "pickup"}},
    {"id": "d", "x": 0, "y": 3, "station": {"name": "P2", "kind": "pickup"}},
    {"id": "e", "x": 8, "y": 3, "station": {"name": "D2", "kind": "drop"}},
    {"id": "f", "x": 7, "y": 1},
    {"id": "z", "x": 12, "y": 0},
]
EDGES: list[dict[str, Any]] = [
    {"from": "a", "to": "b", "two_way": True},
    {"from": "b", "to": "c", "two_way": True},
    {"from": "a", "to": "d", "two_way": True},
    {"from": "d", "to": "f", "two_way": True},
    {"from": "c", "to": "e", "two_way": True},
    {"from": "z", "to": "c"},
]


def hall(**changes: Any) -> dict[str, Any]:
    return {
        "format": "fleetbid-layout",
        "map_id": "hall",
        "nodes": NODES,
        "edges": EDGES,
        **changes,
    }


def write(folder: Path, name: str, data: dict[str, Any]) -> str:
    path = folder / name
    path.write_text(json.dumps(data))
    return str(path)


@pytest.fixture
def hall_file(tmp_path: Path) -> str:
    return write(tmp_path, "hall.json", hall())


def post(live: Live, start: Any, end: Any, **fields: Any) -> Any:
    return live.client.post("/api/tasks", json={"start": start, "end": end, **fields})


# ----------------------------------------------------------------------------- bad layouts

BAD = {
    "dangling-edge": (hall(edges=[*EDGES, {"from": "a", "to": "nowhere"}]), "'nowhere'"),
    "duplicate-node": (hall(nodes=[*NODES, {"id": "b", "x": 5, "y": 5}]), "node 'b'"),
    "unknown-kind": (
        hall(
            nodes=[
                *NODES[:-1],
                {"id": "z", "x": 12, "y": 0, "station": {"name": "Z", "kind": "dock"}},
            ]
        ),
        "'dock'",
    ),
    # the drop D2 hangs off c by a one-way edge: no route from D2 back to the pickups
    "pickup-drop-unreachable": (
        hall(edges=[e for e in EDGES if e["to"] != "e"] + [{"from": "c", "to": "e"}]),
        "'D2'",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_layout__a_broken_file_exits_2_with_one_line_naming_the_element(
    tmp_path: Path, case: str
) -> None:
    data, element = BAD[case]
    path = write(tmp_path, f"{case}.json", data)
    db = tmp_path / "fleet.db"
    proc = subprocess.run(
        [*fleetbid_cmd(), "serve", "--layout", path, "--db", f"sqlite:///{db}", "--port", "0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fleetbid: error: --layout: "), lines
    assert element in lines[0] and "Traceback" not in proc.stderr
    assert not db.exists()  # nothing started, not even the database


def test_layout__a_lif_file_of_another_version_is_refused_naming_it(tmp_path: Path) -> None:
    from fleetbid.core.layout import load_layout
    from fleetbid.core.layout.lif import lif_document

    doc = lif_document(load_layout(write(tmp_path, "hall.json", hall())))
    doc["metaInformation"]["lifVersion"] = "2.0.0"
    path = write(tmp_path, "hall.lif.json", doc)
    proc = subprocess.run(
        [*fleetbid_cmd(), "serve", "--layout", path, "--db", f"sqlite:///{tmp_path / 'f.db'}"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "lifVersion" in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_layout__and_map_exclude_each_other(tmp_path: Path, hall_file: str) -> None:
    proc = subprocess.run(
        [*fleetbid_cmd(), "serve", "--layout", hall_file, "--map", hall_file],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "--layout: excludes --map" in proc.stderr, proc.stderr


# ----------------------------------------------------------------------------- stored, versions


def test_layout__stored_with_its_version_kept_on_restart_and_replaced_without_loss(
    db_url: str, tmp_path: Path, hall_file: str, live_factory: Any
) -> None:
    live = live_factory(db_url, layout=hall_file)
    got = live.client.get("/api/layout").json()
    assert (got["map_id"], got["version"], got["nodes"], got["stations"]) == ("hall", 1, 7, 4)
    assert got["layout"]["format"] == "fleetbid-layout"
    assert {n["id"] for n in got["layout"]["nodes"]} == {n["id"] for n in NODES}
    live.client.post("/api/robots", json={"id": "r1", "position": [0.0, 0.0]})
    live.client.patch("/api/auctioneer", json={"paused": True})  # the tasks stay queued
    keep = post(live, "P1", "D1", id="keep").json()  # c → a
    by_node = post(live, "b", "a", id="by-node").json()
    lost = post(live, "P2", "D2", id="lost").json()  # d → e: D2 is gone in the new layout
    assert keep["start_node"] == "c" and by_node["start_node"] == "b" and lost["end_node"] == "e"
    live.stop()

    again = live_factory(db_url)  # no --layout: the stored one
    got = again.client.get("/api/layout").json()
    assert (got["map_id"], got["version"], got["source"]) == ("hall", 1, hall_file)
    assert post(again, "P2", "D1").status_code == 201
    again.stop()

    same = live_factory(db_url, layout=hall_file)  # the same layout: no new version
    assert same.client.get("/api/layout").json()["version"] == 1
    same.stop()

    smaller = write(
        tmp_path,
        "hall-2.json",
        hall(
            map_id="hall-2",
            nodes=[n for n in NODES if n["id"] != "e"],
            edges=[e for e in EDGES if "e" not in (e["from"], e["to"])],
        ),
    )
    new = live_factory(db_url, layout=smaller)
    got = new.client.get("/api/layout").json()
    assert (got["map_id"], got["version"]) == ("hall-2", 2)
    failed = new.task("lost")
    assert failed["status"] == "failed"
    cause = failed["events"][-1]["cause"]
    assert "'D2'" in cause and "'e'" in cause and "version 2" in cause, cause
    assert new.task("keep")["status"] == "queued" and new.task("by-node")["status"] == "queued"
    new.stop()

    engine = create_engine(db_url)
    with engine.connect() as conn:  # nothing dropped: every task and both versions are kept
        assert conn.execute(select(func.count()).select_from(Task)).scalar() == 4
        versions = conn.execute(select(LayoutVersion.version, LayoutVersion.map_id)).all()
        assert sorted(versions) == [(1, "hall"), (2, "hall-2")]
        kinds = conn.execute(select(Event.cause).where(Event.kind == "layout")).scalars().all()
        assert len(kinds) == 2 and "1 open task(s) failed" in kinds[-1]
    engine.dispose()


def test_layout__a_grid_map_is_refused_on_a_database_that_runs_on_a_layout(
    sqlite_url: str, tmp_path: Path, hall_file: str, live_factory: Any
) -> None:
    from fleetbid.contracts.errors import ConfigError

    live_factory(sqlite_url, layout=hall_file).stop()
    grid = write(tmp_path, "map.json", {"grid": [5, 5]})
    with pytest.raises(ConfigError, match="--map: this database runs on layout 'hall'"):
        Live(sqlite_url, map=Path(grid))


def test_layout__without_one_the_grid_is_served_as_before(
    sqlite_url: str, live_factory: Any
) -> None:
    live = live_factory(sqlite_url)
    got = live.client.get("/api/layout").json()
    assert (got["map_id"], got["version"], got["grid"], got["nodes"]) == (
        "grid:10x10",
        None,
        [10, 10],
        100,
    )
    live.client.post("/api/robots", json={"id": "r1", "position": [0.0, 0.0]})
    task = post(live, [1, 2], [3, 4]).json()
    assert task["start"] == [1, 2] and task["start_node"] is None
    assert post(live, "cell-1-2", [3, 4]).status_code == 422  # node ids are a layout's


def test_layout__a_grid_layout_takes_cells_and_node_ids(sqlite_url: str, live_factory: Any) -> None:
    live = live_factory(sqlite_url, layout="grid:6x4")
    assert live.client.get("/api/layout").json()["map_id"] == "grid:6x4"
    live.client.post("/api/robots", json={"id": "r1", "position": [0.0, 0.0]})
    task = post(live, [1, 2], "cell-5-3").json()
    assert (task["start_node"], task["end_node"], task["end"]) == ("cell-1-2", "cell-5-3", [5, 3])
    r = post(live, [6, 0], [1, 1])
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "start"]


# ----------------------------------------------------------------------------- tasks, dispatch


def test_layout__tasks_by_station_or_node_and_422_naming_the_field(
    sqlite_url: str, hall_file: str, live_factory: Any
) -> None:
    live = live_factory(sqlite_url, layout=hall_file)
    live.client.post("/api/robots", json={"id": "r1", "position": [0.0, 0.0]})
    task = post(live, "P1", "D2").json()
    assert (task["start_station"], task["start_node"], task["end_node"]) == ("P1", "c", "e")
    assert task["start_xy"] == [8.0, 0.0] and task["end"] == [8, 3]
    assert post(live, "b", "f").status_code == 201
    for body, field, words in (
        ({"start": "P9", "end": "D1"}, "start", "'P9'"),
        ({"start": "P1", "end": "nowhere"}, "end", "'nowhere'"),
        ({"start": "P1", "end": "z"}, "end", "no route"),  # nothing reaches z
        ({"start": [8, 0], "end": "D1"}, "start", "grid layouts only"),
        ({"start": "c", "end": "P1"}, "end", "start's node"),
    ):
        r = live.client.post("/api/tasks", json=body)
        assert r.status_code == 422, (body, r.text)
        (detail,) = r.json()["detail"]
        assert detail["loc"] == ["body", field] and words in detail["msg"], (body, detail)


def test_layout__the_auction_uses_travel_times_not_coordinates(
    sqlite_url: str, hall_file: str, live_factory: Any
) -> None:
    """Hungarian with server-side bids: f is 1.4 m from c but 18 steps away; a is 8 away."""
    live = live_factory(sqlite_url, layout=hall_file, dispatcher="hungarian")
    live.client.patch("/api/auctioneer", json={"paused": True})
    for rid, node in (("near-by-air", "f"), ("near-by-road", "a")):
        r = live.client.post("/api/robots", json={"id": rid, "position": [0.0, 0.0], "node": node})
        assert r.status_code == 201, r.text
        assert r.json()["node"] == node
    task = post(live, "P1", "D2").json()
    rnd = live.client.post("/api/auctioneer/round").json()
    assert [a["robot"] for a in rnd["awards"]] == ["near-by-road"]
    assert live.task(task["id"])["robot"] == "near-by-road"


def test_layout__the_auction_uses_each_robots_own_speed(
    sqlite_url: str, hall_file: str, live_factory: Any
) -> None:
    """A robot's own speed (SPEC §10 time on the fleet's clock): from a, c is 8 steps at the
    fleet's speed; from f, 18 steps, but 5 at four times that speed (edges of 7.3, 3, 4 and
    4 m: 2 + 1 + 1 + 1 steps). The robot at a registered first, so a tie would go to it."""
    live = live_factory(sqlite_url, layout=hall_file, dispatcher="hungarian")
    live.client.patch("/api/auctioneer", json={"paused": True})
    fast = 4 * FAST["speed"]
    for rid, node, speed in (("near-at-fleet-speed", "a", None), ("far-and-fast", "f", fast)):
        body: dict[str, Any] = {"id": rid, "position": [0.0, 0.0], "node": node}
        if speed is not None:
            body["speed"] = speed
        r = live.client.post("/api/robots", json=body)
        assert r.status_code == 201, r.text
        assert r.json()["speed"] == speed
    task = post(live, "P1", "D2").json()
    rnd = live.client.post("/api/auctioneer/round").json()
    assert [a["robot"] for a in rnd["awards"]] == ["far-and-fast"]
    assert live.task(task["id"])["robot"] == "far-and-fast"
    for bad in (0, -1.0, 1e9, "fast"):
        r = live.client.post("/api/robots", json={"id": "bad", "speed": bad})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "speed"], bad


def test_layout__rest_robots_report_node_edge_progress_and_metres(
    sqlite_url: str, hall_file: str, live_factory: Any
) -> None:
    live = live_factory(sqlite_url, layout=hall_file)
    live.client.post("/api/robots", json={"id": "r1", "position": [3.9, 0.2]})
    assert live.robot("r1")["node"] == "b"  # the nearest node
    r = live.client.put(
        "/api/robots/r1/state",
        json={"position": [6.0, 0.0], "node": "b", "next_node": "c", "progress": 0.5},
    )
    assert r.status_code == 200, r.text
    got = live.robot("r1")
    assert (got["node"], got["edge"], got["progress"], got["position"]) == (
        "b",
        ["b", "c"],
        0.5,
        [6.0, 0.0],
    )
    bad = live.client.put("/api/robots/r1/state", json={"position": [6.0, 0.0], "node": "q"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "node"]
    far = live.client.put("/api/robots/r1/state", json={"position": [60.0, 0.0]})
    assert far.status_code == 422


# ----------------------------------------------------------------------------- robot agents


def test_layout__robot_agents_drive_the_routes_and_report_nodes(
    sqlite_url: str, hall_file: str, live_factory: Any, spawn_robot: Any
) -> None:
    live = live_factory(sqlite_url, layout=hall_file)
    spawn_robot(live.command, "r-a", 0, (0, 0), "--node", "a")
    spawn_robot(live.command, "r-f", 0, (0, 0), "--node", "f")
    for rid, node in (("r-a", "a"), ("r-f", "f")):
        live.wait_online(rid, timeout=30)
        wait_until(
            lambda rid=rid, node=node: live.robot(rid)["node"] == node, 10, f"{rid} at {node}"
        )
        assert live.robot(rid)["speed"] == FAST["speed"]  # its --speed, the fleet's here
    task = post(live, "P1", "D2").json()  # c → e: r-a is 8 steps from c, r-f 18
    done = live.wait_status(task["id"], "completed", timeout=30)
    assert done["robot"] == "r-a"
    robot = wait_until(
        lambda: (r := live.robot("r-a"))["node"] == "e" and r["edge"] is None and r, 10, "r-a at e"
    )
    assert robot["position"] == [8.0, 3.0]
    # the route a → b → c → e is 11 m (an x-then-y move would be the same here; its length
    # along the edges is what the robot's odometer counts)
    assert robot["distance"] == pytest.approx(11.0, abs=0.01)
    second = post(live, "P2", "D1").json()  # d → a: r-f (f → d, 7 steps) is nearer than r-a
    assert live.wait_status(second["id"], "completed", timeout=30)["robot"] == "r-f"
    assert FAST["step_s"] > 0


def test_layout__the_first_layout_takes_the_grid_tasks_it_can_and_fails_the_rest(
    sqlite_url: str, hall_file: str, live_factory: Any
) -> None:
    grid = live_factory(sqlite_url)
    grid.client.post("/api/robots", json={"id": "r1", "position": [0.0, 0.0]})
    grid.client.patch("/api/auctioneer", json={"paused": True})
    cells = post(grid, [1, 2], [3, 4], id="cells").json()
    assert cells["start_node"] is None
    grid.stop()

    on_grid = live_factory(sqlite_url, layout="grid:10x10")  # the grid as a layout: by cell
    moved = on_grid.task("cells")
    assert moved["status"] in ("queued", "assigned")  # the pause is not kept over restarts
    assert (moved["start_node"], moved["end_node"]) == ("cell-1-2", "cell-3-4")
    on_grid.stop()

    hall = live_factory(sqlite_url, layout=hall_file)  # no cells: failed, with the cause
    failed = hall.task("cells")
    assert failed["status"] == "failed"
    assert "'cell-1-2'" in failed["events"][-1]["cause"], failed["events"][-1]
    assert hall.client.get("/api/layout").json()["version"] == 2


def test_layout__a_standing_by_server_cannot_replace_the_layout(
    sqlite_url: str, tmp_path: Path, hall_file: str, live_factory: Any
) -> None:
    from fleetbid.contracts.errors import ConfigError

    first = live_factory(sqlite_url, layout=hall_file, lease_ttl_s=30)
    other = write(tmp_path, "other.json", hall(map_id="other"))
    with pytest.raises(ConfigError, match="--layout: another server dispatches on this database"):
        Live(sqlite_url, layout=other)
    second = live_factory(sqlite_url)  # without --layout it stands by on the stored one
    assert second.client.get("/api/layout").json()["map_id"] == "hall"
    assert first.client.get("/api/layout").json()["version"] == 1
