"""Sweep benchmark: the report grid (one seed, ``--preset report``) on the local backend and on
a 2-worker local Ray cluster, and whether batching seeds in one program beats one per core.

    python bench/bench_sweep.py                      # the subset (below), both backends
    python bench/bench_sweep.py --subset full        # all 120 runs (hours on 2 cores)
    python bench/bench_sweep.py --parts local        # one backend only
    python bench/bench_sweep.py --parts merging      # merged runs against one program a run

Writes ``bench/results/sweep.json``.

The whole grid (120 runs: 60 of 1000 episodes × 20 tasks, 60 of 50 episodes × 1000 tasks)
takes longer than a benchmark session on 2 shared cores, so by default a representative subset
is measured and the grid extrapolated from it: one run per (A, M) cell of the grid, at the middle
of the K and N ranges (K = 10, N = 2), i.e. 6 runs that stand for the 20 runs of their cell. The
extrapolation (20 × the runs' summed wall times over 2 workers) is labelled as such in the JSON;
it assumes a cell's runs cost about what its K = 10, N = 2 run costs. (The subset has one N per
cell, so nothing is merged in it; ``--subset full`` merges the runs that differ only in N.)

``merging``: 20 runs (4A, M ∈ {20, 1000}, K ∈ {1, 20}, N ∈ {0 … 4}) swept with ``--merge`` (4
programs of 5 runs) and ``--no-merge`` (20 programs), one after the other in this run, and
whether the two gave the same results table; once with 10 episodes a run (compilation
dominates) and once with the preset's episodes (the report grid's runs).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, write_result
from fleetbid.experiments import sweep
from fleetbid.experiments.grid import DEFAULT_GRID, REPORT_GRID, Grid, Plan
from fleetbid.experiments.results import read_results, same_results
from fleetbid.experiments.sweep_ray import LocalCluster, run_ray

TARGET_S = 30 * 60
SUBSET = Grid(agents=(4, 10, 20), tasks=(20, 1000), lookahead=(10,), queue=(2,))
MERGING = Grid(agents=(4,), tasks=(20, 1000), lookahead=(1, 20), queue=(0, 1, 2, 3, 4))


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def measure(plan: Plan, backend: Any, info: dict[str, Any]) -> dict[str, Any]:
    load_before = _load()
    t0 = time.perf_counter()
    result = sweep.run_sweep(plan, backend, info, log=lambda m: print(m, flush=True))
    wall = time.perf_counter() - t0
    runs = {r["name"]: r["wall_s"] for r in result["runs"]}
    failed = [r["name"] for r in result["runs"] if r["status"] != "done"]
    return {
        **info,
        "runs": len(runs),
        "failed": failed,
        "wall_s": round(wall, 1),
        "run_wall_s": runs,
        "sum_run_wall_s": round(sum(v or 0.0 for v in runs.values()), 1),
        "load_average_before": load_before,
        "load_average_after": _load(),
    }


def merging(workers: int, folder: Path, episodes: int | None, grid: Grid) -> dict[str, Any]:
    """``grid`` with and without merging, side by side in this run."""
    out: dict[str, Any] = {"runs": [r.name for r in grid.runs()], "workers": workers}
    out["episodes"] = episodes or "the preset's"
    for label, merge in (("merged", True), ("one_program_a_run", False)):
        plan = Plan(grid, "report", (0,), episodes, {}, folder / label, "bench", merge=merge)
        res = measure(plan, sweep.run_local(workers), {"backend": "local", "merge": merge})
        out[label] = {k: v for k, v in res.items() if k != "run_wall_s"}
        # worker-seconds per (A, M, K) cell: a group's wall time is each member's wall_s
        cells: dict[str, float] = {}
        for name, wall in res["run_wall_s"].items():
            cell = name.rsplit("_N", 1)[0]
            share = 1 / len(grid.queue) if merge else 1.0
            cells[cell] = round(cells.get(cell, 0.0) + (wall or 0.0) * share, 1)
        out[label]["cell_worker_s"] = cells
    out["cell_speedup"] = {
        c: round(out["one_program_a_run"]["cell_worker_s"][c] / w, 2)
        for c, w in out["merged"]["cell_worker_s"].items()
    }
    out["speedup"] = round(out["one_program_a_run"]["wall_s"] / out["merged"]["wall_s"], 2)
    out["same_results"] = same_results(
        read_results(folder / "merged"), read_results(folder / "one_program_a_run")
    )
    return out


def batching(workers: int, episodes: int) -> dict[str, Any]:
    """Two seeds of 4A20T_K5_N0: in one program (the trainer's seed vmap, one process) against
    one process per seed (two runs side by side)."""
    out: dict[str, Any] = {"scenario": "4A20T_K5_N0", "episodes": episodes}
    with tempfile.TemporaryDirectory() as d:
        for label, seeds_sets in (("vmap_1_process", [(0, 1)]), ("2_processes", [(0,), (1,)])):
            tasks = []
            for i, seeds in enumerate(seeds_sets):
                plan = Plan(DEFAULT_GRID, "report", seeds, episodes, {}, Path(d) / label)
                (spec, cfg) = plan.configs()[0]
                tasks.append(
                    {
                        "name": f"{spec.name}_{i}",
                        "config": cfg.to_json(),
                        "out": str(Path(d) / label / str(i)),
                        "resume": False,
                        "device": "cpu",
                    }
                )
            results: list[dict[str, Any]] = []
            t0 = time.perf_counter()
            sweep.run_local(workers)(tasks, results.append)
            out[label] = {
                "wall_s": round(time.perf_counter() - t0, 1),
                "status": [r["status"] for r in results],
                "load_average_after": _load(),
            }
    out["faster"] = min(("vmap_1_process", "2_processes"), key=lambda k: out[k]["wall_s"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--subset", choices=("mid", "full"), default="mid")
    ap.add_argument("--parts", default="local,ray,merging,batching")
    ap.add_argument("--merging-episodes", choices=("both", "preset"), default="both")
    ap.add_argument(
        "--merging-agents", default="4", help="merging: the agent counts of its grid (4: MERGING)"
    )
    ap.add_argument(
        "--no-merge", action="store_true", help="local and ray: one program a run (--no-merge)"
    )
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--batching-episodes", type=int, default=200)
    ap.add_argument(
        "--keep", type=Path, help="sweep folders go here (DIR/local, DIR/ray) and are kept"
    )
    args = ap.parse_args()
    parts = set(args.parts.split(","))
    grid = REPORT_GRID if args.subset == "full" else SUBSET
    scale = len(REPORT_GRID.runs()) / len(grid.runs())
    payload: dict[str, Any] = {
        "grid": "report" if args.subset == "full" else "subset",
        "measured_runs": [r.name for r in grid.runs()],
        "preset": "report",
        "seeds": [0],
        "episodes": "the preset's: 1000 for 20-task runs, 50 for 1000-task runs",
        "target_s": TARGET_S,
        "note": "2-core machine: the load averages say what else ran",
        "merge": not args.no_merge,
    }
    with tempfile.TemporaryDirectory() as tmp:
        d = args.keep or Path(tmp)
        for part in ("local", "ray"):
            if part not in parts:
                continue
            plan = Plan(
                grid,
                "report",
                (0,),
                None,
                {},
                Path(d) / part,
                "bench",
                merge=not args.no_merge,
            )
            if part == "local":
                res = measure(plan, sweep.run_local(args.workers), {"backend": "local"})
                res["workers"] = args.workers
            else:
                with LocalCluster(num_cpus=args.workers) as cluster:
                    os.environ.update(cluster.client_env)  # its token: the driver connects
                    res = measure(
                        plan, run_ray(cluster.address), {"backend": "ray", "ray_cpus": args.workers}
                    )
            if scale > 1:
                work = res["sum_run_wall_s"] * scale  # worker-seconds of the whole grid
                res["extrapolated_full_grid_wall_s"] = round(work / args.workers, 1)
                res["extrapolated_upper_bound_s"] = round(res["wall_s"] * scale, 1)
                res["extrapolation"] = (
                    f"EXTRAPOLATED, not measured: each measured run stands for the 20 runs of "
                    f"its (A, M) cell; grid wall = {scale:g} x the runs' summed wall times "
                    f"(measured {args.workers} at a time) / {args.workers} workers, i.e. "
                    "assuming 120 runs pack the workers evenly; upper bound = "
                    f"{scale:g} x the subset's own wall time (its uneven tail included)"
                )
            full = res.get("extrapolated_full_grid_wall_s", res["wall_s"])
            res["meets_target"] = bool(full <= TARGET_S)
            payload[part] = res
            print(json.dumps({part: res}, indent=1), flush=True)
    if "merging" in parts:
        agents = sweep.parse_list("--merging-agents", args.merging_agents)
        grid = dataclasses.replace(MERGING, agents=agents)
        old = (
            json.loads((RESULTS / "sweep.json").read_text())
            if (RESULTS / "sweep.json").is_file()
            else {}
        )
        payload["merging"] = dict(old.get("merging", {}))  # other agent counts: kept
        prefix = "" if agents == MERGING.agents else f"{','.join(map(str, agents))}A_"
        lengths = (("short_runs_10_episodes", 10), ("preset_episodes", None))
        for key, episodes in lengths if args.merging_episodes == "both" else lengths[1:]:
            with tempfile.TemporaryDirectory() as tmp:
                payload["merging"][prefix + key] = merging(args.workers, Path(tmp), episodes, grid)
        print(json.dumps({"merging": payload["merging"]}, indent=1), flush=True)
    if "batching" in parts:
        payload["batching"] = batching(args.workers, args.batching_episodes)
        print(json.dumps({"batching": payload["batching"]}, indent=1), flush=True)
    previous = RESULTS / "sweep.json"
    if previous.is_file():  # the parts not run now keep their last figures, if of this grid
        old = json.loads(previous.read_text())
        if old.get("grid") == payload["grid"]:
            for part in ("local", "ray", "merging", "batching"):
                if part not in parts and part in old:
                    # where the figures were measured: the earliest run that wrote them
                    origin = old[part].get("from_run") or old.get("machine", {})
                    payload[part] = {**old[part], "from_run": origin}
    path = write_result("sweep", payload)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
