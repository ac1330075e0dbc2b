"""The held-out comparison of docs/learning.md: learned policies against the classical
dispatchers on the same episodes (common random numbers), with paired 95% intervals.

For each configuration, every dispatcher of SPEC §5, the reference rule
``busy_matching`` (``fleetbid.core.matching.busy_matching_bids``, not a SPEC dispatcher) and
each ``--policy NAME=DIR`` play episodes ``0 … E-1`` of ``--seed``; the first policy is compared
pairwise with every other row. Writes ``bench/results/compare_<agents>A.json`` and prints the
Markdown tables the docs quote.

Run: ``.venv/bin/python bench/compare_policies.py --agents 4 --episodes 500 --seed 1000 \\
      --policy "dqn (fleetbid)=runs/fb_4A" --policy "dqn (report)=runs/report_4A"``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_result
from fleetbid.core.dispatchers import DISPATCHERS
from fleetbid.core.matching import busy_matching_bids
from fleetbid.core.policy import load_policy
from fleetbid.experiments.evaluate import make_setup, run_episode
from fleetbid.sim.metrics import reference_metrics
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import EnvConfig

METRICS = ("leadtime_mean", "late_rate", "norm_distance", "wait_mean", "reward", "truncated")
PAIRED = ("leadtime_mean", "late_rate", "norm_distance")
NO_DRAWS = np.random.default_rng(0)
CLASSICAL = ("hungarian", "auction", "greedy", "fifo", "random")


def interval(x: np.ndarray) -> tuple[float, float]:
    """Mean and the half-width of its 95% Student-t interval."""
    if len(x) < 2:
        return float(x.mean()), 0.0
    half = stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x))
    return float(x.mean()), float(half)


def cell(metric: str, mean: float, half: float, paired: bool = False) -> str:
    """``mean ± half`` with the metric's digits; a paired difference is signed, and bold where
    its interval excludes 0."""
    digits = 0 if metric == "reward" else (3 if metric == "late_rate" else 2)
    if not paired:
        return f"{mean:.{digits}f} ± {half:.{digits}f}"
    text = f"{mean:+.{digits}f} ± {half:.{digits}f}"
    return f"**{text}**" if abs(mean) > half else text


def play(setup: Any, name: str, policy: Any = None) -> list[dict[str, float]]:
    rows = []
    for e in range(setup.episodes):
        inst = setup.instance(e)
        if name == "busy_matching":  # deterministic: the rng is never drawn from
            sim = ReferenceSim(
                inst, setup.config.lookahead, setup.config.queue, setup.config.horizon
            )
            sim.run(lambda view: busy_matching_bids(view, NO_DRAWS))
        else:
            sim = run_episode(inst, setup.config, name, setup.seed, e, policy)
        rows.append(reference_metrics(sim))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=4)
    ap.add_argument("--tasks", type=int, default=20)
    ap.add_argument("--lookahead", type=int, default=5)
    ap.add_argument("--queue", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--policy", action="append", default=[], help="NAME=DIR (repeatable)")
    args = ap.parse_args()
    if not args.policy:
        sys.exit("compare_policies: give at least one --policy NAME=DIR")
    cfg = EnvConfig(
        num_agents=args.agents, num_tasks=args.tasks, lookahead=args.lookahead, queue=args.queue
    )
    setup = make_setup(cfg, args.episodes, args.seed)
    runs: dict[str, list[dict[str, float]]] = {}
    t0 = time.perf_counter()
    for spec in args.policy:
        name, _, folder = spec.partition("=")
        runs[name] = play(setup, "dqn", load_policy(folder))
    for name in (*CLASSICAL, "busy_matching"):
        assert name == "busy_matching" or name in DISPATCHERS
        runs[name] = play(setup, name)
    seconds = time.perf_counter() - t0

    def col(name: str, metric: str) -> np.ndarray:
        return np.array([float(r[metric]) for r in runs[name]])

    first = next(iter(runs))
    summary = {n: {m: interval(col(n, m)) for m in METRICS} for n in runs}
    paired = {
        n: {m: interval(col(first, m) - col(n, m)) for m in PAIRED} for n in runs if n != first
    }
    title = f"{cfg.run_name}, seed {args.seed}, episodes 0-{args.episodes - 1}"
    print(f"#### {title}\n")
    print("| dispatcher | lead time | late rate | norm. distance | wait | reward | truncated |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for n, s in summary.items():
        print(f"| {n} | " + " | ".join(cell(m, *s[m]) for m in METRICS) + " |")
    print(f"\nPaired differences, {first} minus each (negative = {first} better):\n")
    print("| vs | lead time | late rate | norm. distance |")
    print("| --- | --- | --- | --- |")
    for n, p in paired.items():
        print(f"| {n} | " + " | ".join(cell(m, *p[m], paired=True) for m in PAIRED) + " |")
    ratio = summary[first]["norm_distance"][0] / summary["greedy"]["norm_distance"][0]
    print(f"\nnorm_distance {first} / greedy = {ratio:.3f}")
    path = write_result(
        f"compare_{args.agents}A",
        {
            "config": {**vars(args), "run": cfg.run_name},
            "seconds": seconds,
            "summary": summary,
            "paired_vs_first": paired,
            "norm_distance_vs_greedy": ratio,
        },
    )
    print(f"\n{path}")


if __name__ == "__main__":
    main()
