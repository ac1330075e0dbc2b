"""Simulator throughput: the JAX env (batched, jitted) against the Python reference.

For 4A20T_K5_N0 and 20A1000T_K5_N0 and each batch size, whole episodes are run with
:func:`fleetbid.sim.env.run_episode` (one ``lax.while_loop`` that stops when every episode of
the batch has ended) under the ``random`` and the ``auction`` bid policy, and timed after a
warm-up call. **Agent-steps** are counted honestly: for each episode, its number of real
agents times the steps it simulated before it ended (``state.t`` at the end); the loop
iterations a finished episode idles while others in its batch still run are not counted
(``lane_use`` = mean episode length / loop iterations shows what they cost). The reference
(:class:`fleetbid.sim.reference.ReferenceSim` with the NumPy dispatchers) is stepped from
Python on a few episodes in the same run. Compile times of ``step`` and of ``run_episode``
are measured for the report's shapes (A in {4, 10, 20}, M in {20, 1000}, K = 20, N = 4).

Medians over ``--repeats`` timings (each at least about 0.1 s: short runs are repeated within
one timing) go to ``bench/results/sim.json`` with the machine, the load and the command.
Targets on the 2-core development machine: at least 5 million agent-steps/s on 4A20T at the
best batch size, at least 100x the reference, compile under 10 s.

Run: ``.venv/bin/python bench/bench_sim.py [--quick]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_result
from fleetbid.core.dispatchers import auction_bids, random_bids
from fleetbid.sim import env
from fleetbid.sim.env_types import FloorArrays, RoadArrays
from fleetbid.sim.generator import generate, traffic_seed
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import EnvConfig

CONFIGS = {
    "4A20T_K5_N0": EnvConfig(),
    "20A1000T_K5_N0": EnvConfig(num_agents=20, num_tasks=1000),
}
POLICIES: dict[str, env.Policy] = {"random": env.random_policy, "auction": env.auction_policy}
REFERENCE_POLICIES = {"random": random_bids, "auction": auction_bids}
BATCHES = (1, 4, 16, 64, 256, 1024, 4096)
QUICK_BATCHES = (1, 64, 1024)


def timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    return time.perf_counter() - t0, out


def batch_arrays(cfg: EnvConfig, batch: int, seed: int) -> tuple[Any, Any]:
    """``batch`` episodes of ``seed``; above 1024 the first 1024 instances are tiled."""
    distinct = min(batch, 1024)
    inst, params = env.generate_batch(cfg, seed, distinct)
    if batch > distinct:
        reps = -(-batch // distinct)

        def tile(x: Any) -> Any:  # a layout's tables (no batch axis) stay as they are
            if isinstance(x, FloorArrays | RoadArrays):
                return x
            return jnp.tile(x, (1,) * (x.ndim - 1) + (reps,))[..., :batch]

        inst, params = jax.tree_util.tree_map(
            tile, (inst, params), is_leaf=lambda x: isinstance(x, FloorArrays | RoadArrays)
        )
    return inst, params


def bench_jax(
    cfg: EnvConfig, policy: str, batch: int, repeats: int, seed: int, devices: int = 1
) -> dict[str, Any]:
    """One case; ``devices`` > 1: the batch split over that many local devices
    (:func:`fleetbid.sim.env.sharded_run_episode`)."""
    inst, params = batch_arrays(cfg, batch, seed)
    state = jax.jit(env.reset)(inst, params)
    key = jax.random.key(seed)
    if devices > 1:
        run = env.sharded_run_episode(POLICIES[policy], jax.local_devices()[:devices])
    else:
        run = jax.jit(lambda s, k: env.run_episode(POLICIES[policy], s, k))
    first, final = timed(lambda: run(state, key))
    # short runs are repeated within one timing, so that each timing lasts about 0.1 s
    inner = max(1, int(0.1 / max(timed(lambda: run(state, key))[0], 1e-6)))

    def calls() -> Any:
        for _ in range(inner):
            out = run(state, key)
        return out

    times = [timed(calls)[0] / inner for _ in range(repeats)]
    t = np.asarray(final.t)
    real_agents = np.asarray(inst.agent_mask).sum(axis=0)
    agent_steps = int((real_agents * t).sum())
    wall = float(np.median(times))
    return {
        "scenario": cfg.run_name,
        "policy": policy,
        "batch": batch,
        "devices": devices,
        "agent_steps": agent_steps,
        "env_steps": int(t.sum()),
        "loop_iterations": int(t.max()),
        "lane_use": float(t.mean() / t.max()),
        "completed_share": float(np.asarray(final.terminated).mean()),
        "seconds_median": wall,
        "calls_per_timing": inner,
        "seconds_all": times,
        "first_call_seconds": first,
        "agent_steps_per_s": agent_steps / wall,
    }


def bench_reference(
    cfg: EnvConfig, policy: str, episodes: int, repeats: int, seed: int
) -> dict[str, Any]:
    """The reference on ``episodes`` episodes, ``repeats`` times; the median rate."""
    bidder = REFERENCE_POLICIES[policy]
    rates, steps = [], 0
    for _ in range(repeats):
        rng = np.random.default_rng(seed)
        steps = 0
        t0 = time.perf_counter()
        for e in range(episodes):
            sim = ReferenceSim(
                generate(cfg, seed, e),
                cfg.lookahead,
                cfg.queue,
                cfg.horizon,
                traffic=cfg.traffic,
                traffic_seed=traffic_seed(seed, e),
            )
            sim.run(lambda view, rng=rng: bidder(view, rng))
            steps += sim.t
        rates.append(cfg.num_agents * steps / (time.perf_counter() - t0))
    return {
        "scenario": cfg.run_name,
        "policy": policy,
        "episodes": episodes,
        "agent_steps": cfg.num_agents * steps,
        "agent_steps_per_s_all": rates,
        "agent_steps_per_s": float(np.median(rates)),
    }


def bench_compile(agents: int, tasks: int, batch: int, seed: int) -> dict[str, Any]:
    cfg = EnvConfig(num_agents=agents, num_tasks=tasks, lookahead=20, queue=4)
    inst, params = batch_arrays(cfg, batch, seed)
    state = jax.jit(env.reset)(inst, params)
    bids = jnp.zeros(env.view(state).bid_shape, dtype=jnp.int32)
    out: dict[str, Any] = {"scenario": cfg.run_name, "batch": batch}
    for name, fn, args in (
        ("step", lambda s, b: env.step(s, b), (state, bids)),
        (
            "run_episode",
            lambda s, k: env.run_episode(env.auction_policy, s, k),
            (state, jax.random.key(0)),
        ),
    ):
        t0 = time.perf_counter()
        lowered = jax.jit(fn).lower(*args)
        t1 = time.perf_counter()
        lowered.compile()
        t2 = time.perf_counter()
        out[f"{name}_trace_lower_s"] = t1 - t0
        out[f"{name}_compile_s"] = t2 - t1
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="few batch sizes, one repeat")
    parser.add_argument("--repeats", type=int, default=5, help="timings per case (median)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    repeats = 1 if args.quick else args.repeats
    batches = QUICK_BATCHES if args.quick else BATCHES
    load_before = os.getloadavg()
    print(f"simulator throughput, seed {args.seed}, {repeats} repeat(s), jax {jax.__version__}")
    print(f"device: {jax.devices()[0].device_kind}, cpus: {os.cpu_count()}, load {load_before}")

    compile_rows = []
    print(f"\n{'compile (K=20, N=4)':<22} {'step s':>8} {'run_episode s':>14}")
    for agents in (4, 10, 20):
        for tasks in (20, 1000):
            row = bench_compile(agents, tasks, batch=64, seed=args.seed)
            compile_rows.append(row)
            step_s = row["step_trace_lower_s"] + row["step_compile_s"]
            run_s = row["run_episode_trace_lower_s"] + row["run_episode_compile_s"]
            print(f"{row['scenario']:<22} {step_s:>8.2f} {run_s:>14.2f}")

    reference_rows = []
    rows = []
    for name, cfg in CONFIGS.items():
        episodes = (3 if cfg.num_tasks > 100 else 10) // (3 if args.quick else 1)
        for policy in POLICIES:
            reference_rows.append(bench_reference(cfg, policy, episodes, repeats, args.seed))
        print(f"\n{name}: agent-steps/s (millions), lane use, first call s")
        print(f"{'batch':>6} " + " ".join(f"{p:>24}" for p in POLICIES))
        for batch in batches:
            cells = []
            for policy in POLICIES:
                row = bench_jax(cfg, policy, batch, repeats, args.seed)
                rows.append(row)
                cells.append(
                    f"{row['agent_steps_per_s'] / 1e6:>9.2f} {row['lane_use']:>6.2f}"
                    f" {row['first_call_seconds']:>7.2f}"
                )
            print(f"{batch:>6} " + " ".join(f"{c:>24}" for c in cells))
        for ref in reference_rows[-len(POLICIES) :]:
            best = max(
                r["agent_steps_per_s"]
                for r in rows
                if r["scenario"] == name and r["policy"] == ref["policy"]
            )
            ref["best_jax_speedup"] = best / ref["agent_steps_per_s"]
            rate = ref["agent_steps_per_s"] / 1e3
            print(
                f"reference {ref['policy']:<8} {rate:>9.1f}k agent-steps/s"
                f"  (best JAX {ref['best_jax_speedup']:.0f}x)"
            )

    best_4a = max(r["agent_steps_per_s"] for r in rows if r["scenario"] == "4A20T_K5_N0")
    worst_compile = max(
        max(
            r["step_trace_lower_s"] + r["step_compile_s"],
            r["run_episode_trace_lower_s"] + r["run_episode_compile_s"],
        )
        for r in compile_rows
    )
    summary = {
        "best_4A20T_agent_steps_per_s": best_4a,
        "target_agent_steps_per_s": 5e6,
        "min_reference_speedup": min(r["best_jax_speedup"] for r in reference_rows),
        "target_reference_speedup": 100,
        "max_compile_s": worst_compile,
        "target_compile_s": 10,
    }
    path = write_result(
        "sim",
        {
            "definition": (
                "agent_steps = sum over episodes of real agents x steps simulated before the "
                "episode ended; idle loop iterations of finished episodes are not counted"
            ),
            "repeats": repeats,
            "seed": args.seed,
            "jax": {
                "version": jax.__version__,
                "device": str(jax.devices()[0]),
                "xla_flags": os.environ.get("XLA_FLAGS", ""),
                "compilation_cache_dir": jax.config.jax_compilation_cache_dir,
            },
            "load_average": {"before": load_before, "after": os.getloadavg()},
            "summary": summary,
            "jax_rows": rows,
            "reference_rows": reference_rows,
            "compile_rows": compile_rows,
        },
    )
    print(
        f"\nbest 4A20T {best_4a / 1e6:.2f}M agent-steps/s (target 5M); "
        f"min speed-up over reference {summary['min_reference_speedup']:.0f}x (target 100x); "
        f"max compile {worst_compile:.2f} s (target 10 s)"
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
