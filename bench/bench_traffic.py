"""Traffic on (SPEC §10): the MAPD benchmark, planning time per step, and continuous arrivals.

Three parts, each with the reference simulator and the PIBT planner of
:mod:`fleetbid.core.traffic` (one process, one core):

1. **MAPD** (:mod:`fleetbid.experiments.mapd`, the PIBT paper's setting): the MAPD warehouse,
   500 tasks, one per step, 10 … 200 robots, fleetbid's dispatchers, seeds 0 … 9; service
   time (mean of complete − appear), throughput, makespan, conflicts. The PIBT reference
   implementation's own figures for the same setting (its nearest-free-agent assignment; run
   on this machine from Kei18/pibt2, seeds 0 … 9) are stored beside them.
2. **Planning time per step** on one core, under a task stream that keeps the fleet busy
   (``agents / 50`` tasks per step): 50 and 200 robots on the MAPD warehouse, 1 000 robots on
   ``mapd-warehouse-3x2`` (the MAPD warehouse tiled three by two: 3 810 nodes). Median, p99 and
   worst step of the planner alone, and of planner plus dispatcher.
3. **Continuous arrivals**: 10 000 steps of Poisson arrivals on the shipped warehouses with
   50, 100 and 200 robots (``greedy``), then until every task is done; every task must be
   completed and the replay checker must find no conflict.

Targets: zero conflicts everywhere; MAPD with 50 robots: service time at most 25 steps and below
PIBT's; planning time per step at most 5 ms (50 robots), 20 ms (200), 100 ms (1 000).

Run: ``.venv/bin/python bench/bench_traffic.py [--quick] [--parts mapd plan continuous]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_result
from fleetbid.core.dispatchers import get_dispatcher
from fleetbid.core.floor import Floor, floor_of
from fleetbid.core.layout.design import SHIPPED
from fleetbid.core.layout.movingai import build_layout, parse_map, parse_pd
from fleetbid.experiments.mapd import MapdSetup, run_mapd
from fleetbid.sim.generator import generate
from fleetbid.sim.metrics import reference_metrics
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import EnvConfig

#: Kei18/pibt2 (commit faab5b9, PIBT solver, ``-s PIBT``) on ``instances/mapd/sample.txt``
#: (warehouse, 500 tasks, task_frequency 1) with the shared warehouse.map/.pd, seeds 0 … 9 for
#: 50 robots and 0 … 4 for fewer; built and run on the development machine. pibt2 takes no
#: more robots than the map's 50 endpoints (beyond them it reads start cells out of bounds).
PIBT_REFERENCE: dict[str, Any] = {
    "source": "Kei18/pibt2 faab5b9, mapd -s PIBT, instances/mapd/sample.txt",
    "service_time": {
        "50": [25.700, 25.070, 24.840, 23.886, 24.808, 25.128, 25.064, 25.078, 24.346, 24.328],
    },
    "service_time_mean": {"10": 296.42, "20": 76.85, "30": 31.51, "40": 26.36, "50": 24.825},
    "makespan_mean": {"10": 1134.8, "20": 660.6, "30": 547.6, "40": 540.0, "50": 537.1},
}


def tiled_warehouse(nx: int = 3, ny: int = 2) -> Floor:
    """The MAPD warehouse repeated ``nx × ny`` times (a floor for 1 000 robots)."""
    rows = parse_map((SHIPPED / "mapd-warehouse.map").read_text(), "mapd-warehouse.map")
    marks = parse_pd((SHIPPED / "mapd-warehouse.map.pd").read_text(), rows, "pd")
    width, height = len(rows[0]), len(rows)
    big = ["".join(row * nx) for row in rows] * ny
    big_marks = {
        (x + i * width, y + k * height): m
        for (x, y), m in marks.items()
        for i in range(nx)
        for k in range(ny)
    }
    layout = build_layout(big, big_marks, map_id=f"mapd-warehouse-{nx}x{ny}")
    return Floor.from_layout(layout, source=f"mapd-warehouse-{nx}x{ny}")


def _mapd_case(case: tuple[int, str, int]) -> dict[str, Any]:
    agents, dispatcher, seed = case
    return run_mapd(
        MapdSetup(floor_of("mapd-warehouse"), agents=agents, dispatcher=dispatcher, seed=seed)
    )


def part_mapd(quick: bool) -> dict[str, Any]:
    fleets = (50,) if quick else (10, 20, 30, 40, 50, 100, 150, 200)
    seeds = range(3) if quick else range(10)
    dispatchers = ("greedy", "hungarian") if quick else ("greedy", "hungarian", "auction")
    cases = [(a, d, s) for a in fleets for d in dispatchers for s in seeds]
    with ProcessPoolExecutor(max_workers=max(1, min(2, os.cpu_count() or 1))) as pool:
        runs = list(pool.map(_mapd_case, cases))
    rows = []
    print(f"\nMAPD warehouse, 500 tasks, 1 per step, seeds 0..{len(seeds) - 1}")
    print(
        f"{'robots':>6} {'dispatcher':>10} {'service':>8} {'median':>7} {'thru/1k':>8}"
        f" {'makespan':>8} {'conf':>4}  pibt2"
    )
    for a in fleets:
        for d in dispatchers:
            mine = [r for (ca, cd, _), r in zip(cases, runs, strict=True) if ca == a and cd == d]
            st = [r["service_time"] for r in mine]
            row = {
                "agents": a,
                "dispatcher": d,
                "seeds": len(mine),
                "service_time_mean": float(np.mean(st)),
                "service_time_median": float(np.median(st)),
                "service_time": st,
                "throughput_mean": float(np.mean([r["throughput"] for r in mine])),
                "makespan_mean": float(np.mean([r["makespan"] for r in mine])),
                "conflicts": int(sum(r["conflicts"] for r in mine)),
                "completed_all": all(r["completed"] == 500 for r in mine),
                "wait_steps_mean": float(np.mean([r["wait_steps_mean"] for r in mine])),
            }
            rows.append(row)
            ref = PIBT_REFERENCE["service_time_mean"].get(str(a))
            print(
                f"{a:>6} {d:>10} {row['service_time_mean']:>8.2f} "
                f"{row['service_time_median']:>7.2f} {row['throughput_mean']:>8.1f} "
                f"{row['makespan_mean']:>8.1f} {row['conflicts']:>4}  "
                + (f"{ref:.2f}" if ref is not None else "-")
            )
    best50 = min((r for r in rows if r["agents"] == 50), key=lambda r: r["service_time_mean"])
    return {
        "rows": rows,
        "pibt_reference": PIBT_REFERENCE,
        "best_50": {
            "dispatcher": best50["dispatcher"],
            "service_time_mean": best50["service_time_mean"],
            "service_time_median": best50["service_time_median"],
            "pibt_service_time_mean": PIBT_REFERENCE["service_time_mean"]["50"],
            "pibt_service_time_median": float(np.median(PIBT_REFERENCE["service_time"]["50"])),
            "target_max": 25.0,
        },
    }


def part_plan(quick: bool) -> dict[str, Any]:
    cases = [(floor_of("mapd-warehouse"), 50, 5.0), (floor_of("mapd-warehouse"), 200, 20.0)]
    began = time.perf_counter()
    big = tiled_warehouse()
    build_s = time.perf_counter() - began
    cases.append((big, 1000, 100.0))
    rows = []
    print(f"\nplanning time per step (one core; tiled floor built in {build_s:.1f} s)")
    for floor, agents, target in cases:
        steps = 300 if quick else 1000
        setup = MapdSetup(
            floor,
            agents=agents,
            tasks=steps * agents // 50,
            task_frequency=agents / 50,
            dispatcher="greedy",
            lookahead=max(50, agents // 5),
            max_steps=steps,
        )
        r = run_mapd(setup)
        row = {
            "layout": floor.source,
            "nodes": floor.num_nodes,
            "agents": agents,
            "steps": r["steps"],
            "plan_ms": r["plan_ms"],
            "step_ms": r["step_ms"],
            "target_ms": target,
            "conflicts": r["conflicts"],
            "load": os.getloadavg()[0],
        }
        rows.append(row)
        print(
            f"{floor.source:>20} {agents:>5} robots: plan median {r['plan_ms']['median']:.2f} ms"
            f" p99 {r['plan_ms']['p99']:.2f} ms max {r['plan_ms']['max']:.2f} ms; with dispatch"
            f" p99 {r['step_ms']['p99']:.2f} ms (target {target:.0f} ms), conflicts"
            f" {r['conflicts']}"
        )
    return {"rows": rows, "tiled_floor_build_s": build_s}


def _continuous_case(case: tuple[str, int, float, int]) -> dict[str, Any]:
    layout, agents, rate, steps = case
    cfg = EnvConfig(
        layout=layout,
        num_agents=agents,
        num_tasks=int(rate * steps),
        traffic=True,
        arrival_rate=rate,
        initial_tasks=0,
        lookahead=10,
        max_steps=steps * 5,
    )
    inst = generate(cfg, 0)
    sim = ReferenceSim(inst, cfg.lookahead, 0, cfg.horizon, traffic=True, traffic_seed=0)
    bidder = get_dispatcher("greedy")
    rng = np.random.default_rng(0)
    began = time.perf_counter()
    while not sim.done:
        sim.step(bidder(sim.view(), rng))
    wall = time.perf_counter() - began
    m = reference_metrics(sim)
    arrivals_end = int(inst.task_create.max())
    return {
        "layout": layout,
        "agents": agents,
        "arrival_rate": rate,
        "tasks": inst.num_tasks,
        "arrivals_until": arrivals_end,
        "steps": int(m["steps"]),
        "completed": int(m["completed"]),
        "all_completed": int(m["completed"]) == inst.num_tasks,
        "conflicts": int(m["conflicts"]),
        "service_time": m["service_time"],
        "throughput": m["throughput"],
        "wait_steps_mean": m["wait_steps_mean"],
        "plan_ms_p99": float(np.percentile(sim.plan_seconds, 99) * 1e3),
        "wall_s": wall,
    }


def part_continuous(quick: bool) -> dict[str, Any]:
    steps = 2000 if quick else 10_000
    rates = {"fleetbid-warehouse": 0.15, "mapd-warehouse": 1.0}
    cases = [(lay, a, rates[lay], steps) for lay in rates for a in (50, 100, 200)]
    with ProcessPoolExecutor(max_workers=max(1, min(2, os.cpu_count() or 1))) as pool:
        rows = list(pool.map(_continuous_case, cases))
    print(f"\ncontinuous arrivals for {steps} steps, then until done (greedy, K = 10)")
    for r in rows:
        print(
            f"{r['layout']:>20} {r['agents']:>4} robots, {r['arrival_rate']}/step: "
            f"{r['completed']}/{r['tasks']} done by step {r['steps']}, conflicts "
            f"{r['conflicts']}, service {r['service_time']:.1f}, waits/task "
            f"{r['wait_steps_mean']:.1f}, plan p99 {r['plan_ms_p99']:.2f} ms"
        )
    return {"rows": rows, "arrival_steps": steps}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer fleets, seeds and steps")
    parser.add_argument(
        "--parts",
        nargs="*",
        default=["mapd", "plan", "continuous"],
        choices=["mapd", "plan", "continuous"],
    )
    args = parser.parse_args()
    print(f"traffic benchmark: parts {args.parts}, load {os.getloadavg()}")
    out: dict[str, Any] = {"quick": args.quick, "load_before": os.getloadavg()}
    if "mapd" in args.parts:
        out["mapd"] = part_mapd(args.quick)
    if "plan" in args.parts:
        out["plan"] = part_plan(args.quick)
    if "continuous" in args.parts:
        out["continuous"] = part_continuous(args.quick)
    name = "traffic_quick" if args.quick else "traffic"
    print(f"\nwrote {write_result(name, out)}")


if __name__ == "__main__":
    main()
