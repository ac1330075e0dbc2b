"""All-pairs travel times on a 2 000-node floor (``fleetbid.core.layout``, SPEC §10).

The floor: a 63 × 50 warehouse grid of 1 m cells (2 000 free) with shelf blocks, one-way storage
aisles (alternately east- and westbound), two-way cross aisles, a slow zone (0.5 m/s), stations.
Each run builds the :class:`Layout` afresh (the check in the constructor is timed apart) and
computes ``travel_steps`` at 1 m/s (SciPy Dijkstra from every node); also timed: the same for a
slower speed class, the empty 50 × 40 grid, and single routes on the warm cache. Median and
worst of the runs go to ``bench/results/layout.json``. Target: all-pairs under 1 s.

Also timed on the same floor: :class:`~fleetbid.core.floor.Floor` (travel, next-hop and
hop-step tables, what the simulators and the service read), and one ``hungarian`` dispatch round
(bids + mask + look-ahead auction) with 200 robots × K 20 at random nodes on travel times.
Target: p99 under 10 ms.

Run: ``.venv/bin/python bench/bench_layout.py [--runs 7]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_result
from fleetbid.core.dispatchers import dispatch_round, hungarian_bids
from fleetbid.core.floor import Floor
from fleetbid.core.layout import UNREACHABLE, Edge, Layout, Node, Station, grid_layout
from fleetbid.core.types import AuctionView

WIDTH, HEIGHT = 63, 50
TARGET_S = 1.0
DISPATCH_TARGET_MS = 10.0
ROBOTS, SLOTS, ROUNDS = 200, 20, 400


def cross_aisle(x: int) -> bool:
    return x in (0, 1, WIDTH - 2, WIDTH - 1) or x % 12 in (0, 1)


def shelf(x: int, y: int) -> bool:
    return 2 <= y < HEIGHT - 2 and y % 4 in (1, 2) and not cross_aisle(x)


def warehouse() -> tuple[list[Node], list[Edge]]:
    """The nodes and edges of the benchmark floor (x moves listed before y moves)."""
    free = {(x, y) for x in range(WIDTH) for y in range(HEIGHT) if not shelf(x, y)}
    nodes, edges = [], []
    for y in range(HEIGHT):
        for x in range(WIDTH):
            if (x, y) not in free:
                continue
            station = None
            if (x, y + 1) not in free and x % 3 == 0:
                station = Station(f"pick-{x}-{y}", "pickup")
            elif y == HEIGHT - 1 and x % 4 == 2:
                station = Station(f"drop-{x}", "drop")
            elif y == 0 and x % 10 == 5:
                station = Station(f"charge-{x}", "charger")
            nodes.append(Node(f"c{x}-{y}", float(x), float(y), station))
            # storage aisles (between shelf rows) are one way: eastbound on y % 4 == 0 rows,
            # westbound on y % 4 == 3 rows; cross aisles and the outer rows are two way
            one_way = 2 <= y < HEIGHT - 2 and not cross_aisle(x)
            slow = 0.5 if x in (24, 25) else None
            for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                nx, ny = x + dx, y + dy
                if (nx, ny) not in free:
                    continue
                wrong_way = (y % 4 == 0) != (dx == 1)
                if dy == 0 and one_way and not cross_aisle(nx) and wrong_way:
                    continue
                edges.append(Edge(f"c{x}-{y}", f"c{nx}-{ny}", 1.0, slow))
    return nodes, edges


def timed(fn: Callable[[], object], runs: int) -> list[float]:
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def row(case: str, times: list[float], **extra: object) -> dict[str, object]:
    return {
        "case": case,
        "median_s": statistics.median(times),
        "worst_s": max(times),
        "runs": len(times),
        **extra,
    }


def dispatch_times(floor: Floor, rng: np.random.Generator) -> dict[str, object]:
    """One hungarian round per fresh random state: robots and task starts/ends at random nodes
    of the floor (positions ``(…, 1)`` node indices), abilities mixed."""
    n = floor.num_nodes
    times = []
    for _ in range(ROUNDS):
        view = AuctionView(
            grid=(0, 0),
            t=10,
            queue_capacity=0,
            agent_pos=rng.integers(0, n, size=(ROBOTS, 1)),
            agent_ability=np.arange(ROBOTS, dtype=np.int64) % 3,
            agent_held=np.zeros(ROBOTS, dtype=np.int64),
            agent_eligible=np.ones(ROBOTS, dtype=bool),
            slot_valid=np.ones(SLOTS, dtype=bool),
            task_start=rng.integers(0, n, size=(SLOTS, 1)),
            task_end=rng.integers(0, n, size=(SLOTS, 1)),
            task_ability=rng.integers(0, 3, size=SLOTS),
            task_deadline=rng.integers(20, 60, size=SLOTS),
            task_create=np.zeros(SLOTS, dtype=np.int64),
            max_steps=1000,
            floor=floor,
        )
        t0 = time.perf_counter()
        winners = dispatch_round(view, hungarian_bids(view, rng))
        times.append(time.perf_counter() - t0)
        assert (winners >= 0).all()
    ms = np.asarray(times) * 1e3
    return {
        "case": "hungarian_200x20",
        "robots": ROBOTS,
        "slots": SLOTS,
        "rounds": ROUNDS,
        "median_ms": float(np.median(ms)),
        "p99_ms": float(np.percentile(ms, 99)),
        "worst_ms": float(ms.max()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7, help="timed runs per case")
    parser.add_argument("--seed", type=int, default=0, help="seed of the timed routes")
    args = parser.parse_args()
    nodes, edges = warehouse()
    floor = Layout("bench-warehouse", nodes, edges)
    n, e = len(floor.nodes), len(floor.edges)
    travel = floor.travel_steps()
    assert (travel < UNREACHABLE).all(), "the benchmark floor must be strongly connected"
    print(f"floor {WIDTH} x {HEIGHT}: {n} nodes, {e} edges, {len(floor.stations)} stations")
    print(f"runs {args.runs}, seed {args.seed}; largest travel time {int(travel.max())} steps")

    rows = [
        row("build_and_check", timed(lambda: Layout("b", nodes, edges), args.runs), nodes=n),
        row(
            "all_pairs_1.0",
            timed(lambda: Layout("b", nodes, edges).travel_steps(1.0), args.runs),
            nodes=n,
            edges=e,
            speed=1.0,
            note="includes building the Layout",
        ),
    ]
    fresh = [Layout("b", nodes, edges) for _ in range(args.runs)]
    it = iter(fresh)
    rows.append(
        row(
            "all_pairs_0.26_only",
            timed(lambda: next(it).travel_steps(0.26), args.runs),
            nodes=n,
            edges=e,
            speed=0.26,
            note="travel_steps alone on a built Layout (TurtleBot3 speed)",
        )
    )
    grid = grid_layout(50, 40)
    grids = [grid_layout(50, 40) for _ in range(args.runs)]
    it = iter(grids)
    rows.append(
        row(
            "grid_50x40_all_pairs_only",
            timed(lambda: next(it).travel_steps(), args.runs),
            nodes=len(grid.nodes),
            edges=len(grid.edges),
        )
    )
    rng = np.random.default_rng(args.seed)
    pairs = rng.integers(0, n, size=(2000, 2))
    t0 = time.perf_counter()
    for a, b in pairs:
        floor.route(int(a), int(b))
    per_route = (time.perf_counter() - t0) / len(pairs)
    rows.append({"case": "route_warm", "mean_ms": per_route * 1e3, "routes": len(pairs)})

    built = [Layout("b", nodes, edges) for _ in range(args.runs)]
    it = iter(built)
    rows.append(
        row(
            "floor_tables",
            timed(lambda: Floor.from_layout(next(it)), args.runs),
            nodes=n,
            note="Floor.from_layout: travel + next-hop + hop-step tables, on a built Layout",
        )
    )
    dispatch = dispatch_times(Floor.from_layout(floor), rng)
    rows.append(dispatch)

    for r in rows:
        if "median_s" in r:
            print(f"{r['case']:<28} median {r['median_s']:.3f} s   worst {r['worst_s']:.3f} s")
    print(f"{'route_warm':<28} mean {per_route * 1e3:.3f} ms per route")
    print(
        f"{'hungarian_200x20':<28} median {dispatch['median_ms']:.2f} ms   "
        f"p99 {dispatch['p99_ms']:.2f} ms (target p99 < {DISPATCH_TARGET_MS:g} ms)"
    )
    main_row = rows[1]
    met = float(main_row["worst_s"]) < TARGET_S  # type: ignore[arg-type]
    dispatch_met = float(dispatch["p99_ms"]) < DISPATCH_TARGET_MS  # type: ignore[arg-type]
    path = write_result(
        "layout",
        {
            "floor": {
                "grid": [WIDTH, HEIGHT],
                "nodes": n,
                "edges": e,
                "stations": len(floor.stations),
                "max_travel_steps": int(travel.max()),
            },
            "rows": rows,
            "target": {"all_pairs_1.0_worst_s_below": TARGET_S, "met": met},
            "dispatch_target": {"hungarian_p99_ms_below": DISPATCH_TARGET_MS, "met": dispatch_met},
            # other work on the machine slows the timings: the 1-minute load when they ended
            "load_average_1m": os.getloadavg()[0],
        },
    )
    print(
        f"all pairs on {n} nodes: median {main_row['median_s']:.3f} s, worst "
        f"{main_row['worst_s']:.3f} s (target < {TARGET_S:g} s: {'met' if met else 'NOT met'})"
        f"; hungarian 200 x 20 p99 {dispatch['p99_ms']:.2f} ms (target < "
        f"{DISPATCH_TARGET_MS:g} ms: {'met' if dispatch_met else 'NOT met'}) -> {path}"
    )


if __name__ == "__main__":
    main()
