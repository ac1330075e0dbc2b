"""Dispatch latency of each core dispatcher: one full round (bids + mask + look-ahead auction).

For A eligible agents and K = 20 queued tasks drawn at random on the 10 x 10 grid, each
dispatcher is timed over many rounds on fresh random states; median and p99 in milliseconds
go to ``bench/results/dispatch.json``. Target: ``hungarian`` under 10 ms at 1000 x 20.

Run: ``.venv/bin/python bench/bench_dispatch.py [--quick]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_result
from fleetbid.core.dispatchers import DISPATCHERS, dispatch_round
from fleetbid.core.types import AuctionView


def random_view(rng: np.random.Generator, agents: int, slots: int) -> AuctionView:
    width = height = 10
    return AuctionView(
        grid=(width, height),
        t=10,
        queue_capacity=0,
        agent_pos=rng.integers(0, 10, size=(agents, 2)),
        agent_ability=np.arange(agents, dtype=np.int64) % 3,
        agent_held=np.zeros(agents, dtype=np.int64),
        agent_eligible=np.ones(agents, dtype=bool),
        slot_valid=np.ones(slots, dtype=bool),
        task_start=rng.integers(0, 10, size=(slots, 2)),
        task_end=rng.integers(0, 10, size=(slots, 2)),
        task_ability=rng.integers(0, 3, size=slots),
        task_deadline=rng.integers(20, 60, size=slots),
        task_create=np.zeros(slots, dtype=np.int64),
        max_steps=364,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer rounds (smoke run)")
    parser.add_argument("--rounds", type=int, default=400, help="timed rounds per case")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rounds = 30 if args.quick else args.rounds
    slots = 20
    rng = np.random.default_rng(args.seed)
    rows = []
    print(f"dispatch latency, K = {slots}, {rounds} rounds per case, seed {args.seed}")
    print(f"{'dispatcher':<10} {'agents':>6} {'median ms':>10} {'p99 ms':>9}")
    for agents in (20, 100, 1000):
        views = [random_view(rng, agents, slots) for _ in range(rounds)]
        for name, fn in DISPATCHERS.items():
            drng = np.random.default_rng(args.seed)
            for v in views[:5]:  # warm-up
                dispatch_round(v, fn(v, drng))
            times = []
            for v in views:
                t0 = time.perf_counter()
                dispatch_round(v, fn(v, drng))
                times.append((time.perf_counter() - t0) * 1e3)
            med = float(np.median(times))
            p99 = float(np.percentile(times, 99))
            rows.append(
                {
                    "dispatcher": name,
                    "agents": agents,
                    "slots": slots,
                    "median_ms": med,
                    "p99_ms": p99,
                    "rounds": rounds,
                }
            )
            print(f"{name:<10} {agents:>6} {med:>10.3f} {p99:>9.3f}")
    target = next(r for r in rows if r["dispatcher"] == "hungarian" and r["agents"] == 1000)
    path = write_result(
        "dispatch",
        {
            "rows": rows,
            "target": {"hungarian_1000x20_p99_ms_below": 10.0, "met": target["p99_ms"] < 10.0},
        },
    )
    print(
        f"hungarian 1000 x 20: median {target['median_ms']:.2f} ms, p99 {target['p99_ms']:.2f} ms"
        f" (target < 10 ms: {'met' if target['p99_ms'] < 10 else 'NOT met'}) -> {path}"
    )


if __name__ == "__main__":
    main()
