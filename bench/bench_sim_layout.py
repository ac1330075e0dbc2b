"""Simulator throughput on a floor layout (SPEC §10, traffic off): JAX env against the reference.

The MAPD warehouse benchmark floor (``mapd-warehouse``: 635 nodes, 1 m cells) with 50 robots
and ``--tasks`` tasks (K = 5, N = 0): whole episodes with :func:`fleetbid.sim.env.run_episode`
under the ``random`` and the ``auction`` bid policy at several batch sizes, timed after a
warm-up call, and the reference (:class:`fleetbid.sim.reference.ReferenceSim` with the NumPy
bidders) stepped from Python on the first episodes of the same seed. Agent-steps are counted
as in ``bench_sim.py``: real agents times the steps each episode simulated before it ended.

The JAX rows come twice: on one device (``run_episode``: one XLA program on one core) and
with the batch split over ``--devices`` CPU devices (default: one per core;
:func:`fleetbid.sim.env.sharded_run_episode`, each device looping over its own episodes; the
script starts XLA with ``--xla_force_host_platform_device_count``). The reference is one Python
process on one core, as a user runs it.

Medians over ``--repeats`` timings go to ``bench/results/sim_layout.json``. Targets on the
2-core development machine: at least 2 million agent-steps/s at the best batch size and at
least 100x the reference, for each bid policy. With ``--traffic`` (SPEC §10 traffic on: the
PIBT planner of :mod:`fleetbid.sim.env_traffic` moves the robots; results in
``sim_layout_traffic.json``) the targets are 500 k agent-steps/s and 20x the reference.

Run: ``.venv/bin/python bench/bench_sim_layout.py [--quick]``
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any


def _cpu_devices() -> int:
    """``--devices`` (default: the cores), set for XLA before JAX starts."""
    n = os.cpu_count() or 1
    if "--devices" in sys.argv[:-1]:
        n = int(sys.argv[sys.argv.index("--devices") + 1])
    flags = os.environ.get("XLA_FLAGS", "")
    if n > 1 and "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()
    return n


DEVICES = _cpu_devices()

import jax  # noqa: E402 - after XLA_FLAGS

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_result  # noqa: E402
from bench_sim import POLICIES, bench_jax, bench_reference  # noqa: E402
from fleetbid.sim.types import EnvConfig  # noqa: E402

BATCHES = (1, 16, 64, 256, 1024)
QUICK_BATCHES = (16, 256)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="two batch sizes, one repeat")
    parser.add_argument("--repeats", type=int, default=5, help="timings per case (median)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--layout", default="mapd-warehouse")
    parser.add_argument("--agents", type=int, default=50)
    parser.add_argument("--tasks", type=int, default=500)
    parser.add_argument("--reference-episodes", type=int, default=3)
    parser.add_argument(
        "--traffic", action="store_true", help="traffic on (SPEC §10: the PIBT planner moves)"
    )
    parser.add_argument("--batches", type=int, nargs="*", help="batch sizes (default: a range)")
    parser.add_argument(
        "--devices",
        type=int,
        default=DEVICES,
        help="CPU devices of the split rows (default: one per core)",
    )
    args = parser.parse_args()
    repeats = 1 if args.quick else args.repeats
    batches = args.batches or (QUICK_BATCHES if args.quick else BATCHES)
    cfg = EnvConfig(
        layout=args.layout,
        num_agents=args.agents,
        num_tasks=args.tasks,
        lookahead=5,
        queue=0,
        traffic=args.traffic,
    )
    traffic = "on" if args.traffic else "off"
    floor = cfg.floor
    assert floor is not None
    load_before = os.getloadavg()
    print(
        f"layout simulator throughput: {cfg.run_name} ({floor.num_nodes} nodes), traffic {traffic}"
    )
    print(f"seed {args.seed}, {repeats} repeat(s), jax {jax.__version__}, load {load_before}")

    reference_rows = [
        bench_reference(cfg, policy, args.reference_episodes, repeats, args.seed)
        for policy in POLICIES
    ]
    rows: list[dict[str, Any]] = []
    splits = [1] + ([args.devices] if args.devices > 1 else [])
    print(f"\n{'batch':>6} {'dev':>3} " + " ".join(f"{p:>24}" for p in POLICIES))
    print(f"{'':>10} " + " ".join(f"{'M agent-steps/s  lane  1st s':>24}" for _ in POLICIES))
    for batch in batches:
        for devices in splits:
            if batch % devices:
                continue
            cells = []
            for policy in POLICIES:
                row = bench_jax(cfg, policy, batch, repeats, args.seed, devices)
                rows.append(row)
                cells.append(
                    f"{row['agent_steps_per_s'] / 1e6:>9.2f} {row['lane_use']:>6.2f}"
                    f" {row['first_call_seconds']:>7.2f}"
                )
            print(f"{batch:>6} {devices:>3} " + " ".join(f"{c:>24}" for c in cells))
    for ref in reference_rows:
        mine = [r for r in rows if r["policy"] == ref["policy"]]
        best = max(mine, key=lambda r: r["agent_steps_per_s"])
        one = max((r for r in mine if r["devices"] == 1), key=lambda r: r["agent_steps_per_s"])
        ref["best_jax_agent_steps_per_s"] = best["agent_steps_per_s"]
        ref["best_jax_batch"] = best["batch"]
        ref["best_jax_devices"] = best["devices"]
        ref["best_jax_speedup"] = best["agent_steps_per_s"] / ref["agent_steps_per_s"]
        ref["one_device_speedup"] = one["agent_steps_per_s"] / ref["agent_steps_per_s"]
        print(
            f"reference {ref['policy']:<8} {ref['agent_steps_per_s'] / 1e3:>9.1f}k agent-steps/s"
            f"  best JAX {best['agent_steps_per_s'] / 1e6:.2f}M at batch {best['batch']} on "
            f"{best['devices']} device(s) ({ref['best_jax_speedup']:.0f}x; one device "
            f"{ref['one_device_speedup']:.0f}x)"
        )

    summary = {
        "best_agent_steps_per_s": max(r["agent_steps_per_s"] for r in rows),
        "target_agent_steps_per_s": 5e5 if args.traffic else 2e6,
        "min_reference_speedup": min(r["best_jax_speedup"] for r in reference_rows),
        "min_one_device_speedup": min(r["one_device_speedup"] for r in reference_rows),
        "devices": args.devices,
        "target_reference_speedup": 20 if args.traffic else 100,
    }
    path = write_result(
        "sim_layout_traffic" if args.traffic else "sim_layout",
        {
            "definition": (
                "agent_steps = sum over episodes of real agents x steps simulated before the "
                "episode ended; idle loop iterations of finished episodes are not counted"
            ),
            "scenario": cfg.run_name,
            "layout": {"name": args.layout, "nodes": floor.num_nodes, "span": floor.span},
            "traffic": traffic,
            "repeats": repeats,
            "seed": args.seed,
            "jax": {
                "version": jax.__version__,
                "device": str(jax.devices()[0]),
                "xla_flags": os.environ.get("XLA_FLAGS", ""),
            },
            "load_average": {"before": load_before, "after": os.getloadavg()},
            "summary": summary,
            "jax_rows": rows,
            "reference_rows": reference_rows,
        },
    )
    print(
        f"\nbest {summary['best_agent_steps_per_s'] / 1e6:.2f}M agent-steps/s (target "
        f"{summary['target_agent_steps_per_s'] / 1e6:g}M); min speed-up over reference "
        f"{summary['min_reference_speedup']:.0f}x (target {summary['target_reference_speedup']}x)"
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
