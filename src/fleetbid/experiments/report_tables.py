"""The report's tables: Table 11 (progress of the reward) and the held-out comparison of every
run's policy against the classical dispatchers, as rows, Markdown and CSV."""

from __future__ import annotations

import csv
import fnmatch
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fleetbid.contracts.errors import ConfigError
from fleetbid.experiments.report_data import RunData, seed_band, smoothed

COMPARE_METRICS = (
    ("reward", "reward"),
    ("delay_mean", "delay"),
    ("leadtime_mean", "lead time"),
    ("late_rate", "late rate"),
    ("norm_distance", "norm. dist."),
)


# ----------------------------------------------------------------------------- Table 11


@dataclass(frozen=True)
class RewardProgress:
    initial: float
    final: float
    final_ci: float
    seeds: int
    episodes: int

    @property
    def increase_pct(self) -> float:
        if not (math.isfinite(self.initial) and math.isfinite(self.final)) or self.initial == 0:
            return math.nan
        return 100.0 * (self.final - self.initial) / abs(self.initial)


def progress(run: RunData, alpha: float, metric: str = "reward") -> RewardProgress:
    """Table 11's rule: per seed EMA at the first and the last episode, means over seeds."""
    smooth = smoothed(run, metric, alpha)
    init, _ = seed_band(smooth[:, :1])
    fin, half = seed_band(smooth[:, -1:])
    return RewardProgress(
        float(init[0]), float(fin[0]), float(half[0]), len(run.seeds), smooth.shape[1]
    )


TABLE11_COLUMNS = (
    "tasks",
    "queue",
    "lookahead",
    "agents",
    "run",
    "preset",
    "seeds",
    "episodes",
    "initial",
    "final",
    "final_ci95",
    "increase_pct",
)


def table11_rows(runs: Sequence[RunData], alpha: float) -> list[dict[str, Any]]:
    rows = []
    for r in sorted(runs, key=lambda r: (r.tasks, r.queue, r.lookahead, r.agents, r.preset)):
        p = progress(r, alpha)
        rows.append(
            {
                "tasks": r.tasks,
                "queue": r.queue,
                "lookahead": r.lookahead,
                "agents": r.agents,
                "run": r.run,
                "preset": r.preset,
                "seeds": p.seeds,
                "episodes": p.episodes,
                "initial": p.initial,
                "final": p.final,
                "final_ci95": p.final_ci,
                "increase_pct": p.increase_pct,
            }
        )
    return rows


def num(v: Any, digits: int = 4) -> str:
    """A table cell: ``—`` for a missing or non-finite value, floats to ``digits`` digits."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    if isinstance(v, float):
        return f"{v:.0f}" if abs(v) >= 10**digits else f"{v:.{digits}g}"
    return str(v)


def table11_markdown(rows: Sequence[dict[str, Any]], alpha: float) -> str:
    """One table per (M, N) in the report's layout: a row per K, three columns per agent count."""
    out = [
        "# Table 11: progress of the episode reward",
        "",
        f"Initial = EMA (α = {alpha:g}) at the first episode, final = EMA at the last episode, "
        "each the mean over seeds; increase = 100 · (final − initial) / |initial| %.",
        "",
    ]
    for m, n in sorted({(r["tasks"], r["queue"]) for r in rows}):
        part = [r for r in rows if r["tasks"] == m and r["queue"] == n]
        agents = sorted({r["agents"] for r in part})
        out.append(f"## {m} tasks, N{n}")
        out.append("")
        head = ["K"]
        for a in agents:
            head += [f"{a}A{m}T_N{n} initial", "final", "increase"]
        out.append("| " + " | ".join(head) + " |")
        out.append("| " + " | ".join(["---"] + ["---:"] * (len(head) - 1)) + " |")
        for k in sorted({r["lookahead"] for r in part}):
            cells = [f"K{k}"]
            for a in agents:
                hit = [r for r in part if r["lookahead"] == k and r["agents"] == a]
                if hit:
                    r = hit[0]
                    inc = r["increase_pct"]
                    cells += [
                        num(r["initial"]),
                        num(r["final"]),
                        "—" if not math.isfinite(inc) else f"{inc:.1f}%",
                    ]
                else:
                    cells += ["", "", ""]
            out.append("| " + " | ".join(cells) + " |")
        seeds = sorted({r["seeds"] for r in part})
        out.append("")
        out.append(f"Seeds per run: {', '.join(map(str, seeds))}.")
        out.append("")
    return "\n".join(out)


def write_table_csv(path: Path, columns: Sequence[str], rows: Sequence[dict[str, Any]]) -> Path:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in rows:
            w.writerow([_csv_cell(r.get(c)) for c in columns])
    return path


def _csv_cell(v: Any) -> Any:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return repr(v) if isinstance(v, float) else v


# ----------------------------------------------------------------------------- comparison


#: Notes printed under the comparison tables (``fleetbid report``'s Markdown and ``fleetbid
#: evaluate``'s table): what a reader asks on first sight of the numbers. Keys: when each shows.
COMPARISON_NOTES = {
    "delay": "delay = completion step − deadline, averaged over completed tasks: negative means "
    "early (done before the deadline on average); late rate counts the tasks with delay > 0. "
    "lead time = completion step − creation step; norm. dist. = travelled / loaded distance "
    "(1 = no empty travel).",
    "offline": "The offline solver has the best lead time because it has full information: it "
    "knows every task (creation step, start, end, deadline) in advance and plans the whole "
    "episode at once, which no online dispatcher can; it is a reference, not a rival, solved on "
    "the first B episodes only (--bound-episodes), with the dispatchers on those same episodes.",
    "dqn": "dqn: the policy of the training seed with the best greedy validation lead time — "
    "greedy = no exploration (ε = 0), validation = episodes of val_seed, kept apart from the "
    "training seeds and from this held-out seed.",
}


def comparison_notes(*, offline: bool, dqn: bool) -> list[str]:
    """The notes that apply to a table with (or without) an offline reference and a dqn row."""
    shown = {"delay": True, "offline": offline, "dqn": dqn}
    return [text for key, text in COMPARISON_NOTES.items() if shown[key]]


COMPARE_COLUMNS = (
    "run",
    "dispatcher",
    "episodes",
    "seed",
    *(f"{m}{suffix}" for m, _ in COMPARE_METRICS for suffix in ("", "_ci95")),
)


def select_runs(runs: Sequence[RunData], patterns: str | None) -> list[RunData]:
    if not patterns:
        return list(runs)
    pats = [p.strip() for p in patterns.split(",") if p.strip()]
    chosen = [r for r in runs if any(fnmatch.fnmatchcase(r.run, p) for p in pats)]
    if not chosen:
        raise ConfigError("--compare-runs", f"no run matches {patterns!r}")
    return chosen


def compare_run(
    run_dir: Path,
    run: RunData,
    episodes: int,
    seed: int,
    bound_episodes: int,
    bound_time_limit: float,
    on_episode: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """``dqn`` (this run's policy) and every classical dispatcher on held-out episodes."""
    from fleetbid.core.dispatchers import DISPATCHERS
    from fleetbid.core.policy import load_policy
    from fleetbid.experiments.evaluate import (
        evaluate,
        make_setup,
        offline_comparison,
        results_json,
    )
    from fleetbid.learn.config import load_config

    try:
        cfg = load_config(run_dir)
    except ConfigError as exc:  # load_config words its errors for --resume
        raise ConfigError(str(run_dir), exc.reason) from None
    setup = make_setup(cfg.env_config(), episodes, seed)
    policy = load_policy(run_dir, lookahead=cfg.lookahead, grid=(cfg.width, cfg.height))
    names = ["dqn", *sorted(DISPATCHERS)]

    def advance(_name: str, _episode: int) -> None:
        if on_episode is not None:
            on_episode()

    results = evaluate(setup, names, on_episode=advance, policy=policy)
    offline = None
    if bound_episodes:
        offline = offline_comparison(setup, results, bound_episodes, bound_time_limit)
    obj = results_json(setup, results, offline)
    for r in obj["results"]:
        r.pop("per_episode", None)
        if r["dispatcher"] == "dqn":
            r["dispatcher"] = f"dqn ({run.preset})"
    obj["run"] = run.run
    return obj


def compare_rows(obj: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for r in obj["results"]:
        row: dict[str, Any] = {
            "run": obj["run"],
            "dispatcher": r["dispatcher"],
            "episodes": r["episodes"],
            "seed": r["seed"],
        }
        for m, _ in COMPARE_METRICS:
            row[m] = r["metrics"].get(m)
            row[f"{m}_ci95"] = r["ci95"].get(m)
        rows.append(row)
    off = obj.get("offline")
    if off:
        for name, part in (("offline solver (upper bound)", "upper"), ("lower bound", "lower")):
            row = {"run": obj["run"], "dispatcher": name, "episodes": off["episodes"]}
            row["seed"] = obj["seed"]
            for m, _ in COMPARE_METRICS:
                row[m] = off[part].get(m)
            rows.append(row)
    return rows


def _cell(row: dict[str, Any], metric: str) -> str:
    """``mean ± ci95`` of ``metric`` in a comparison row."""
    v, ci = row.get(metric), row.get(f"{metric}_ci95")
    text = num(v)
    if v is not None and ci is not None and math.isfinite(ci):
        text += f" ± {ci:.3g}"
    return text


def comparison_markdown(rows: Sequence[dict[str, Any]], seed: int) -> str:
    out = [
        "# Held-out comparison",
        "",
        f"Episodes 0 … E−1 of seed {seed} (not a training seed), common random numbers; mean ± "
        "Student-t 95% CI over episodes. The offline reference (full information) is solved on "
        "the first episodes only (its `episodes` column); the lower bound covers the distance.",
        "",
    ]
    out += [
        "## Summary: the learned bidder against the best classical dispatcher (by reward)",
        "",
        "| run | dqn reward | best classical | its reward | dqn lead time | its lead time |",
        "| --- | ---: | --- | ---: | ---: | ---: |",
    ]
    for run in dict.fromkeys(r["run"] for r in rows):
        mine = [r for r in rows if r["run"] == run]
        dqn = next((r for r in mine if str(r["dispatcher"]).startswith("dqn")), None)
        classical = [r for r in mine if r is not dqn and r.get("reward_ci95") is not None]
        if dqn is None or not classical:
            continue
        best = max(classical, key=lambda r: r["reward"] if r["reward"] is not None else -math.inf)
        out.append(
            f"| {run} | {_cell(dqn, 'reward')} | {best['dispatcher']} | {_cell(best, 'reward')} "
            f"| {_cell(dqn, 'leadtime_mean')} | {_cell(best, 'leadtime_mean')} |"
        )
    out.append("")
    for run in dict.fromkeys(r["run"] for r in rows):
        out += [f"## {run}", ""]
        head = ["dispatcher", "episodes", *(label for _, label in COMPARE_METRICS)]
        out.append("| " + " | ".join(head) + " |")
        out.append("| --- | ---: | " + " | ".join("---:" for _ in COMPARE_METRICS) + " |")
        for r in (r for r in rows if r["run"] == run):
            cells = [r["dispatcher"], str(r["episodes"])]
            cells += [_cell(r, m) for m, _ in COMPARE_METRICS]
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
    names = [str(r["dispatcher"]) for r in rows]
    notes = comparison_notes(
        offline=any(n.startswith("offline") for n in names),
        dqn=any(n.startswith("dqn") for n in names),
    )
    out += ["Notes:", "", *(f"- {n}" for n in notes), ""]
    return "\n".join(out)
