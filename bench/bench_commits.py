"""Two commits side by side: the same benchmarks on a base commit and on this tree, interleaved.

A change that should not change speed (a restructuring, say) is checked by running
``bench_sim``, ``bench_dispatch`` and ``bench_service`` of each tree with that tree's own code,
alternating base and head in every round (the order flips each round, so a machine that drifts
penalises neither), and comparing the headline figures as ratios head / base within a round.
The base commit is checked out with ``git worktree`` into a temporary folder and runs against
its own sources (``PYTHONPATH``) in this environment; this tree's own published
``bench/results/{sim,dispatch,service}.json`` are restored afterwards.

Each run's own JSON is kept under ``bench/results/NAME/``; the summary (per figure: the
base and head medians over rounds, the per-round ratios and their median) goes to
``bench/results/NAME.json`` (``--name``, default ``commits``). Throughputs are ratios above 1
when head is faster; latencies are ratios below 1 when head is faster.

Run: ``.venv/bin/python bench/bench_commits.py --base COMMIT [--rounds 2] [--quick]``
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, write_result

HERE = Path(__file__).resolve().parents[1]
Figures = dict[str, float]


def sim_figures(d: dict[str, Any]) -> Figures:
    out: Figures = {}
    for r in d["jax_rows"]:
        key = f"sim {r['scenario']} {r['policy']} batch {r['batch']} agent-steps/s"
        out[key] = r["agent_steps"] / r["seconds_median"]
    for r in d["reference_rows"]:
        out[f"sim reference {r['scenario']} {r['policy']} agent-steps/s"] = r["agent_steps_per_s"]
    out["sim max compile s"] = d["summary"]["max_compile_s"]
    return out


def dispatch_figures(d: dict[str, Any]) -> Figures:
    out: Figures = {}
    for r in d["rows"]:
        for stat in ("median_ms", "p99_ms"):
            out[f"dispatch {r['dispatcher']} {r['agents']}x{r['slots']} {stat}"] = r[stat]
    return out


def service_figures(d: dict[str, Any]) -> Figures:
    out: Figures = {}
    for r in d["round_latency"]:
        for stat in ("median_ms", "p99_ms"):
            out[f"service round {r['dispatcher']} {r['robots']} robots {stat}"] = r[stat]
    for r in d["task_creation"]:
        out[f"service task creation {r['database']} per s"] = r["per_second"]
    return out


BENCHES: dict[str, tuple[str, Callable[[dict[str, Any]], Figures]]] = {
    "sim": ("bench_sim.py", sim_figures),
    "dispatch": ("bench_dispatch.py", dispatch_figures),
    "service": ("bench_service.py", service_figures),
}


def run_bench(tree: Path, bench: str, quick: bool, keep: Path) -> Figures:
    script, figures = BENCHES[bench]
    env = {**os.environ, "PYTHONPATH": str(tree / "src")}
    cmd = [sys.executable, f"bench/{script}", *(["--quick"] if quick else [])]
    subprocess.run(cmd, cwd=tree, env=env, check=True, stdout=subprocess.DEVNULL)
    result = tree / "bench" / "results" / f"{bench}.json"
    keep.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(result, keep)
    return figures(json.loads(result.read_text()))


def commit_of(tree: Path, ref: str = "HEAD") -> str:
    return subprocess.run(
        ["git", "rev-parse", "--short", ref], cwd=tree, capture_output=True, text=True, check=True
    ).stdout.strip()


def measure(
    benches: list[str], base_commit: str, rounds: int, quick: bool, name: str
) -> dict[str, dict[str, list[Figures]]]:
    """Run every benchmark on base and head, interleaved, ``rounds`` times."""
    tmp = Path(tempfile.mkdtemp(prefix="fleetbid-base-"))
    base_tree = tmp / "tree"
    subprocess.run(
        ["git", "worktree", "add", "--detach", str(base_tree), base_commit],
        cwd=HERE,
        check=True,
        capture_output=True,
    )
    trees = {"base": base_tree, "head": HERE}
    # this tree's published results stay as they are: each run's JSON is kept under NAME/
    published = {
        b: (RESULTS / f"{b}.json").read_bytes() for b in benches if (RESULTS / f"{b}.json").exists()
    }
    runs: dict[str, dict[str, list[Figures]]] = {b: {"base": [], "head": []} for b in benches}
    try:
        for rnd in range(rounds):
            order = ("base", "head") if rnd % 2 == 0 else ("head", "base")
            for bench in benches:
                for label in order:
                    keep = RESULTS / name / f"{bench}_{label}_{rnd}.json"
                    print(f"round {rnd + 1}/{rounds}: {bench} on {label}", flush=True)
                    runs[bench][label].append(run_bench(trees[label], bench, quick, keep))
    finally:
        subprocess.run(
            ["git", "worktree", "remove", "--force", str(base_tree)], cwd=HERE, check=False
        )
        shutil.rmtree(tmp, ignore_errors=True)
        for bench, data in published.items():
            (RESULTS / f"{bench}.json").write_bytes(data)
    return runs


def kept_runs(benches: list[str], name: str) -> dict[str, dict[str, list[Figures]]]:
    """The figures of the runs kept under ``bench/results/NAME/``, round by round."""
    runs: dict[str, dict[str, list[Figures]]] = {b: {"base": [], "head": []} for b in benches}
    for bench in benches:
        for label in ("base", "head"):
            rnd = 0
            while (path := RESULTS / name / f"{bench}_{label}_{rnd}.json").exists():
                runs[bench][label].append(BENCHES[bench][1](json.loads(path.read_text())))
                rnd += 1
        done = min(len(runs[bench]["base"]), len(runs[bench]["head"]))
        runs[bench] = {label: runs[bench][label][:done] for label in ("base", "head")}
    return runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", required=True, help="the commit to compare against")
    parser.add_argument("--rounds", type=int, default=2, help="interleaved rounds")
    parser.add_argument("--benches", default="sim,dispatch,service", help="comma list")
    parser.add_argument("--quick", action="store_true", help="each benchmark's --quick")
    parser.add_argument(
        "--name", default="commits", help="results: bench/results/NAME.json and NAME/ (kept runs)"
    )
    parser.add_argument(
        "--kept",
        action="store_true",
        help="only summarise the runs kept under bench/results/NAME/ (e.g. of a cut run)",
    )
    args = parser.parse_args()
    benches = [b for b in args.benches.split(",") if b]
    unknown = sorted(set(benches) - set(BENCHES))
    if unknown:
        parser.error(f"--benches: unknown {', '.join(unknown)} (known: {', '.join(BENCHES)})")
    base_commit = commit_of(HERE, args.base)
    head_commit = commit_of(HERE)
    if args.kept:
        runs = kept_runs(benches, args.name)
    else:
        runs = measure(benches, base_commit, args.rounds, args.quick, args.name)
    rows = []
    for bench in benches:
        for key in runs[bench]["head"][0] if runs[bench]["head"] else {}:
            base_v = [r[key] for r in runs[bench]["base"] if key in r]
            head_v = [r[key] for r in runs[bench]["head"] if key in r]
            if not base_v or len(base_v) != len(head_v):  # a bench with no complete round
                continue
            ratios = [h / b for h, b in zip(head_v, base_v, strict=True) if b]
            rows.append(
                {
                    "figure": key,
                    "base_median": statistics.median(base_v),
                    "head_median": statistics.median(head_v),
                    "ratios": ratios,
                    "ratio_median": statistics.median(ratios) if ratios else None,
                }
            )
    path = write_result(
        args.name,
        {
            "definition": "ratio = head / base within one round; rounds alternate the order",
            "base": base_commit,
            "head": head_commit,
            "rounds": min((len(runs[b]["head"]) for b in benches), default=0),
            "quick": args.quick,
            "load_average_after": list(os.getloadavg()),
            "rows": rows,
        },
    )
    for row in rows:
        ratio = row["ratio_median"]
        shown = "n/a" if ratio is None else f"{ratio:.3f}"
        print(
            f"{row['figure']}: base {row['base_median']:.4g} head {row['head_median']:.4g} "
            f"ratio {shown}"
        )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
