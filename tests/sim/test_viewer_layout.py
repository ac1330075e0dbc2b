"""The episode viewer on a floor layout (SPEC §10): the plan, robots on nodes and part-way along
edges, routes through the layout, the GIF of ``render_episode`` and ``fleetbid render --layout``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import to_rgb
from PIL import Image

from fleetbid.cli import main
from fleetbid.contracts.palette import ABILITY_COLORS, STATION_COLORS
from fleetbid.core.dispatchers import greedy_bids
from fleetbid.core.floor import Floor
from fleetbid.core.layout import (
    STATION_KINDS,
    Edge,
    Layout,
    Node,
    Station,
    grid_layout,
    save_layout,
)
from fleetbid.sim.floorplan import LayoutViewer, flips_y, lanes
from fleetbid.sim.generator import generate
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import EnvConfig, Instance
from fleetbid.sim.viewer import FleetViewer, render_episode, render_frame

WAREHOUSE = EnvConfig(layout="fleetbid-warehouse", num_agents=8, num_tasks=12)


def hall() -> Layout:
    """A station of every kind and a plain node f; ``a → b`` is a one-way lane of 4 m (4 steps),
    the rest two-way (e–d 2.8 m: 3 steps, f–a 2.1 m: 2 steps)::

                 e(2,5) park
                /
        d(0,3) charger ── c(4,3) drop
        │                    │
        │  f(-1.5,1.5)       │
        │ /                  │
        a(0,0) pickup ──▶ b(4,0) both
    """
    s = Station
    nodes = [
        Node("a", 0, 0, s("P", "pickup")),
        Node("b", 4, 0, s("B", "both")),
        Node("c", 4, 3, s("D", "drop")),
        Node("d", 0, 3, s("C", "charger")),
        Node("e", 2, 5, s("K", "park")),
        Node("f", -1.5, 1.5),
    ]
    two_way = [("b", "c"), ("c", "d"), ("d", "a"), ("d", "e"), ("f", "a")]
    edges = [Edge("a", "b")] + [Edge(u, v) for p, q in two_way for u, v in ((p, q), (q, p))]
    return Layout("hall", nodes, edges)


def hall_instance(robots: tuple[str, str] = ("a", "e"), create: int = 0) -> Instance:
    """Robot 0 (ability 0, at a) takes b → d; robot 1 (ability 2, at e) takes a → c; both
    tasks created at ``create``."""
    floor = Floor.from_layout(hall())
    n = floor.layout.index

    def col(*ids: str) -> np.ndarray:
        return np.asarray([[n[i]] for i in ids], dtype=np.int64)

    return Instance(
        width=0,
        height=0,
        agent_pos=col(*robots),
        agent_ability=np.asarray([0, 2]),
        task_id=np.asarray([0, 1]),
        task_start=col("b", "a"),
        task_end=col("d", "c"),
        task_create=np.asarray([create, create]),
        task_deadline=np.asarray([40, 40]),
        task_ability=np.asarray([0, 2]),
        name="hall",
        floor=floor,
    )


def edge_steps(floor: Floor, u: int, v: int) -> int:
    """The steps of the quickest edge ``u → v`` (independently of the viewer's hop table)."""
    layout = floor.layout
    steps = layout.edge_steps(floor.speed)
    return min(int(steps[k]) for k in layout.out_edges(u) if layout.index[layout.edges[k].end] == v)


def expected_position(sim: ReferenceSim, j: int) -> np.ndarray:
    agent = sim.agents[j]
    xy = sim.floor.layout.xy  # type: ignore[union-attr]
    u = agent.pos[0]
    if agent.next < 0:
        return xy[u]
    hop = edge_steps(sim.floor, u, agent.next)  # type: ignore[arg-type]
    return xy[u] + (xy[agent.next] - xy[u]) * (hop - agent.left) / hop


def expected_route(sim: ReferenceSim, j: int) -> np.ndarray:
    agent = sim.agents[j]
    floor = sim.floor
    assert floor is not None and agent.current is not None
    task = sim.tasks[agent.current]
    here = agent.next if agent.next >= 0 else agent.pos[0]
    if agent.loaded:
        nodes = floor.route(here, task.end[0])
    else:
        nodes = floor.route(here, task.start[0]) + floor.route(task.start[0], task.end[0])[1:]
    points = floor.layout.xy[nodes]
    if agent.next >= 0:
        points = np.vstack([expected_position(sim, j), points])
    return points


def colour_pixels(
    frame: np.ndarray, colour: str, box: tuple[int, int, int, int] | None = None
) -> int:
    rgb = np.asarray([round(255 * v) for v in to_rgb(colour)], dtype=np.uint8)
    if box is not None:
        x0, y0, x1, y1 = box
        frame = frame[max(y0, 0) : y1, max(x0, 0) : x1]
    return int(np.all(frame == rgb, axis=-1).sum())


def pixel(viewer: LayoutViewer, x: float, y: float) -> tuple[int, int]:
    """The frame's (column, row) of the point (x, y) [m]."""
    px, py = viewer.ax.transData.transform((x, y))
    return int(np.rint(px)), int(np.rint(viewer.size[1] - py))


def test_layout_viewer__draws_every_station_kind_and_the_one_way_arrow() -> None:
    inst = hall_instance(robots=("f", "f"), create=5)  # nothing on the stations at t = 0
    viewer = FleetViewer(inst)
    plan = viewer.floorplan
    assert plan is not None
    frame = viewer.draw(ReferenceSim(inst, 2, 0, 40))
    assert frame.shape == (500, plan.size[0], 3) and frame.dtype == np.uint8
    xy = inst.floor.layout.xy  # type: ignore[union-attr]
    assert set(plan.plan.stations) == set(STATION_KINDS)
    for kind, markers in plan.plan.stations.items():
        node = inst.floor.layout.station_nodes(kind)  # type: ignore[union-attr]
        assert np.allclose(markers.get_offsets(), xy[node])
        # the marker's fill, in the palette's colour, around the station's pixel
        cx, cy = pixel(plan, *xy[node[0]])
        assert colour_pixels(frame, STATION_COLORS[kind], (cx - 5, cy - 5, cx + 6, cy + 6)) >= 4
    legend = [t.get_text() for t in plan.legend.get_texts()]
    assert {"pickup (1)", "drop (1)", "pickup + drop (1)", "charger (1)", "park (1)"} <= set(legend)
    assert "one-way lane" in legend and "two-way lane" in legend
    # one arrow, at the middle of a → b, pointing from a to b; the lanes: 4 two-way, 1 one-way
    two, one = lanes(inst.floor.layout)  # type: ignore[union-attr]
    assert len(two) == 5 and one == [(0, 1, False)]
    arrows = plan.plan.arrows
    assert arrows is not None and arrows.N == 1
    assert np.allclose(arrows.get_offsets(), [[2.0, 0.0]])
    assert arrows.U[0] > 0 and arrows.V[0] == 0
    assert len(plan.plan.two_way.get_segments()) == 5
    assert np.allclose(plan.plan.nodes.get_offsets(), [[-1.5, 1.5]])  # the one plain node
    assert not plan.ax.yaxis_inverted()
    viewer.close()


def test_layout_viewer__robots_part_way_along_edges_and_routes_through_the_layout() -> None:
    inst = hall_instance()
    sim = ReferenceSim(inst, 2, 0, 40)
    viewer = FleetViewer(inst)
    plan = viewer.floorplan
    assert plan is not None
    first = viewer.draw(sim)
    xy = inst.floor.layout.xy  # type: ignore[union-attr]
    assert np.allclose(plan.robots.get_offsets(), xy[[0, 4]])  # on their nodes a and e
    assert all(len(r.get_xdata()) == 0 for r in plan.routes)  # no task held yet
    assert plan.queued_start.get_offsets().shape == (2, 2)

    sim.step(np.asarray([[10, 0], [0, 10]]))  # robot 0 wins b → d, robot 1 a → c
    frame = viewer.draw(sim)
    robot0 = sim.agents[0]
    assert (robot0.pos, robot0.next, robot0.left) == ((0,), 1, 3)  # 1 of 4 steps along a → b
    assert np.allclose(plan.robots.get_offsets()[0], [1.0, 0.0])
    route0 = plan.routes[0].get_xydata()
    # from the robot, on to b (the task's start), then b → c → d: the one-way lane's way
    assert np.allclose(route0, [[1, 0], [4, 0], [4, 3], [0, 3]])
    assert plan.routes[0].get_color() == ABILITY_COLORS[0]
    for j in range(2):
        assert np.allclose(plan.robots.get_offsets()[j], expected_position(sim, j))
        assert np.allclose(plan.routes[j].get_xydata(), expected_route(sim, j))
    assert plan.assigned_start.get_offsets().shape == (2, 2)
    assert plan.queued_start.get_offsets().shape == (0, 2)
    # robot 0's square, in its ability colour, drawn where it stands
    cx, cy = pixel(plan, 1.0, 0.0)
    assert colour_pixels(frame, ABILITY_COLORS[0], (cx - 7, cy - 7, cx + 8, cy + 8)) >= 20
    assert colour_pixels(first, ABILITY_COLORS[0], (cx - 3, cy - 3, cx + 4, cy + 4)) == 0
    assert np.array_equal(render_frame(sim, viewer), frame)  # same state, same pixels

    for _ in range(3):  # robot 0 reaches b: picked up, its route now b → c → d
        sim.step(np.zeros((2, 2), dtype=np.int64))
    viewer.draw(sim)
    assert sim.agents[0].loaded and sim.agents[0].next == -1
    assert np.allclose(plan.robots.get_offsets()[0], [4.0, 0.0])
    assert np.allclose(plan.routes[0].get_xydata(), [[4, 0], [4, 3], [0, 3]])
    assert plan.carried_end.get_offsets().tolist() == [[0.0, 3.0]]  # robot 0 carries to d
    assert plan.assigned_start.get_offsets().tolist() == [[0.0, 0.0]]  # robot 1 heads for a
    viewer.close()


def test_layout_viewer__refuses_a_sim_on_another_world() -> None:
    viewer = FleetViewer(hall_instance())
    grid = generate(EnvConfig(num_agents=2, num_tasks=2), 0, 0)
    with pytest.raises(ValueError, match="viewer is for layout 'hall' with 2 robots"):
        viewer.draw(ReferenceSim(grid, 1, 0, 20))
    with pytest.raises(ValueError, match="LayoutViewer needs an instance on a layout"):
        LayoutViewer(grid)


def test_layout_viewer__fleetbid_warehouse_along_an_episode() -> None:
    inst = generate(WAREHOUSE, 1, 0)
    floor = inst.floor
    assert floor is not None
    sim = ReferenceSim(inst, 5, 0, 60)
    viewer = FleetViewer(inst, dispatcher="greedy")
    plan = viewer.floorplan
    assert plan is not None
    rng = np.random.default_rng(0)
    on_edges = routed = 0
    while not sim.done:
        viewer.draw(sim)
        for j in range(len(sim.agents)):
            assert np.allclose(plan.robots.get_offsets()[j], expected_position(sim, j))
            if sim.agents[j].current is not None:
                assert np.allclose(plan.routes[j].get_xydata(), expected_route(sim, j))
                routed += 1
            on_edges += sim.agents[j].next >= 0
        sim.step(greedy_bids(sim.view(), rng))
    assert on_edges > 0 and routed > 0
    # every one-way lane has its arrow; the warehouse has every station kind
    _, one = lanes(floor.layout)
    assert plan.plan.arrows is not None and plan.plan.arrows.N == len(one) > 100
    assert set(plan.plan.stations) == set(STATION_KINDS)
    assert len(plan.plan.nodes.get_offsets()) + sum(
        len(m.get_offsets()) for m in plan.plan.stations.values()
    ) == len(floor.layout)
    viewer.close()


def test_render_episode__fleetbid_warehouse_gif_and_png(tmp_path: Path) -> None:
    inst = generate(WAREHOUSE, 1, 0)
    out = render_episode(
        inst, 5, 0, 40, "hungarian", 1, tmp_path / "w.gif", tmp_path / "w.png", max_frames=12
    )
    assert out["frames"] == 12 and out["steps"] == 40
    width, height = out["size"]
    assert height == 500 and width > height  # the warehouse is wider than high
    with Image.open(out["gif"]) as im:
        assert im.format == "GIF" and im.n_frames == 12 and im.size == (width, height)
        im.seek(6)
        mid = np.asarray(im.convert("RGB"))
    with Image.open(out["png"]) as im:
        assert im.size == (width, height)
        last = np.asarray(im.convert("RGB"))
    for frame in (mid, last):  # the palette's colours survive the GIF's quantisation
        for kind in STATION_KINDS:
            assert colour_pixels(frame, STATION_COLORS[kind]) > 10, kind


def test_layout_viewer__mapd_warehouse_points_y_down() -> None:
    inst = generate(EnvConfig(layout="mapd-warehouse", num_agents=4, num_tasks=4), 2, 0)
    viewer = FleetViewer(inst)
    plan = viewer.floorplan
    assert plan is not None and flips_y(inst.floor.layout)  # type: ignore[union-attr]
    sim = ReferenceSim(inst, 5, 0, 30)
    frame = viewer.draw(sim)
    assert plan.ax.yaxis_inverted()
    assert len(plan.plan.obstacles.get_paths()) == 35 * 21 - 635  # the blocked cells
    x, y = inst.floor.layout.xy[inst.agent_pos[0, 0]]  # type: ignore[union-attr]
    cx, cy = pixel(plan, x, y)
    colour = ABILITY_COLORS[int(inst.agent_ability[0])]
    assert colour_pixels(frame, colour, (cx - 7, cy - 7, cx + 8, cy + 8)) >= 20
    viewer.close()


def test_layout_viewer__a_floor_of_over_1000_nodes(tmp_path: Path) -> None:
    grid = grid_layout(40, 30)  # 1200 nodes, every 97th a station (pickup, drop, park)
    nodes = [
        Node(n.id, n.x, n.y, Station(f"s{i}", ("pickup", "drop", "park")[(i // 97) % 3]))
        if i % 97 == 0
        else n
        for i, n in enumerate(grid.nodes)
    ]
    path = save_layout(Layout("big-hall", nodes, grid.edges), tmp_path / "big-hall.json")
    inst = generate(EnvConfig(layout=str(path), num_agents=6, num_tasks=6), 0, 0)
    out = render_episode(
        inst, 5, 0, 20, "greedy", 0, tmp_path / "b.gif", tmp_path / "b.png", max_frames=4
    )
    assert out["frames"] == 4 and out["size"][1] == 500
    viewer = FleetViewer(inst)
    assert viewer.floorplan is not None and len(inst.floor.layout) == 1200  # type: ignore[union-attr]
    assert not viewer.floorplan.ax.yaxis_inverted()  # no MovingAI grid: y up
    viewer.close()


def test_cli__render_layout_writes_the_gif_and_png(tmp_path: Path, capsys) -> None:
    gif = tmp_path / "out" / "warehouse.gif"
    args = ["render", "--layout", "fleetbid-warehouse", "--agents", "3", "--tasks", "4"]
    assert main([*args, "--max-steps", "15", "--out", str(gif)]) == 0
    assert "frames: 16" in capsys.readouterr().out
    png = gif.with_suffix(".png")
    with Image.open(gif) as im:
        assert im.n_frames == 16 and im.size[1] == 500 and im.size[0] > 500
    with Image.open(png) as im:
        assert im.size[1] == 500


def test_cli__render_bad_layout_exits_2_naming_the_element(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "hall.json"
    bad.write_text(
        '{"format": "fleetbid-layout", "version": 1, "map_id": "hall",'
        ' "nodes": [{"id": "a", "x": 0, "y": 0}, {"id": "b", "x": 3, "y": 0}],'
        ' "edges": [{"from": "a", "to": "b", "two_way": true}, {"from": "b", "to": "x"}]}'
    )
    out = tmp_path / "x.gif"
    assert main(["render", "--layout", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err
    assert "--layout" in lines[0] and "edges[1] edge 'b'→'x'" in lines[0]
    assert "end node 'x' does not exist" in lines[0]
    assert not out.exists()
