"""The report's figures: the four metrics over episodes per K or per N (report Figs 11–18),
and the reward per K and agent count (Fig 19); PNG and SVG, matplotlib imported on use."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fleetbid.contracts.palette import series_color
from fleetbid.experiments.report_data import RunData, seed_band, smoothed
from fleetbid.experiments.report_tables import progress

#: The four metrics of report Figs 11 and 15, in the report's order (SPEC §4 names).
FIGURE_METRICS = (
    ("delay_mean", "mean delay [steps]"),
    ("leadtime_mean", "mean lead time [steps]"),
    ("norm_distance", "normalised distance"),
    ("reward", "episode reward"),
)
FORMATS = ("png", "svg")
LINESTYLES = ("-", "--", ":", "-.")  # one per preset when a figure shows several


def _draw(
    ax: Any, run: RunData, metric: str, alpha: float, label: str, color: Any, ls: str = "-"
) -> None:
    raw, _ = seed_band(run.values[metric])
    mean, half = seed_band(smoothed(run, metric, alpha))
    x = run.episodes
    ax.plot(x, raw, color=color, alpha=0.18, linewidth=0.6, ls=ls)
    ax.plot(x, mean, color=color, linewidth=1.5, label=label, ls=ls)
    if np.any(np.isfinite(half)):
        ax.fill_between(x, mean - half, mean + half, color=color, alpha=0.2, linewidth=0)


def _save(fig: Any, folder: Path, stem: str) -> list[Path]:
    import matplotlib.pyplot as plt

    paths = []
    for ext in FORMATS:
        p = folder / f"{stem}.{ext}"
        fig.savefig(p, dpi=110, metadata={"Date": None} if ext == "svg" else None)
        paths.append(p)
    plt.close(fig)
    return paths


def _band_note(runs: Sequence[RunData], alpha: float) -> str:
    seeds = sorted({len(r.seeds) for r in runs})
    n = "/".join(map(str, seeds))
    band = "95% t band over seeds" if max(seeds) >= 2 else "no band: 1 seed"
    return f"EMA α = {alpha:g}, raw faint, {n} seed(s), {band}"


def _value(run: RunData, key: str) -> int:
    return {"K": run.lookahead, "N": run.queue, "A": run.agents}[key]


def _label(run: RunData, key: str, presets: int) -> str:
    return f"{key}{_value(run, key)}" + (f" ({run.preset})" if presets > 1 else "")


def metrics_figure(
    runs: Sequence[RunData], key: str, title: str, folder: Path, stem: str, alpha: float
) -> list[Path]:
    """2 × 2 panels (delay, lead time, distance, reward) over episodes, one curve per ``key``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    presets = len({r.preset for r in runs})
    styles = {
        p: LINESTYLES[i % len(LINESTYLES)] for i, p in enumerate(sorted({r.preset for r in runs}))
    }
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for ax, (metric, label) in zip(axes.flat, FIGURE_METRICS, strict=True):
        for run in runs:
            color = series_color(_value(run, key))  # by value: the same K in every figure
            _draw(ax, run, metric, alpha, _label(run, key, presets), color, styles[run.preset])
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("episode")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # episodes are whole numbers
    axes.flat[-1].legend(loc="best", fontsize=8)
    fig.suptitle(f"{title}\n({_band_note(runs, alpha)})", fontsize=11)
    fig.tight_layout()
    return _save(fig, folder, stem)


def agents_figure(
    runs: Sequence[RunData], title: str, folder: Path, stem: str, alpha: float
) -> list[Path]:
    """Report Fig 19: reward over episodes per K, one panel per agent count, and the final
    reward (Table 11 rule) against the agent count per K, with the 95% t interval over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    agents = sorted({r.agents for r in runs})
    ks = sorted({r.lookahead for r in runs})
    colors = {k: series_color(k) for k in ks}
    presets = len({r.preset for r in runs})
    fig, axes = plt.subplots(1, len(agents) + 1, figsize=(4.2 * (len(agents) + 1), 4.0))
    for ax, a in zip(axes[:-1], agents, strict=True):
        for run in sorted((r for r in runs if r.agents == a), key=lambda r: r.lookahead):
            _draw(ax, run, "reward", alpha, _label(run, "K", presets), colors[run.lookahead])
        ax.set_title(f"{a} agents", fontsize=10)
        ax.set_xlabel("episode")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_ylabel("episode reward")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    last = axes[-1]
    for k in ks:
        pts = sorted((r.agents, progress(r, alpha)) for r in runs if r.lookahead == k)
        xs = [p[0] for p in pts]
        ys = [p[1].final for p in pts]
        ci = [0.0 if math.isnan(p[1].final_ci) else p[1].final_ci for p in pts]
        last.errorbar(xs, ys, yerr=ci, marker="o", capsize=3, color=colors[k], label=f"K{k}")
    last.set_xticks(agents)
    last.set_xlabel("agents A")
    last.set_ylabel("final reward (EMA at the last episode)")
    last.set_title("final reward against A", fontsize=10)
    last.grid(alpha=0.3)
    last.legend(fontsize=8, loc="best")
    fig.suptitle(f"{title}\n({_band_note(runs, alpha)})", fontsize=11)
    fig.tight_layout()
    return _save(fig, folder, stem)


def figure_plan(runs: Sequence[RunData]) -> list[tuple[str, str, str, list[RunData]]]:
    """``(kind, stem, title, runs)`` of every figure: by K per (A, M, N), by N per (A, M, K),
    by agent count per (M, N)."""
    plan: list[tuple[str, str, str, list[RunData]]] = []

    def group(key: Callable[[RunData], tuple[int, ...]], order: Callable[[RunData], Any]) -> Any:
        groups: dict[tuple[int, ...], list[RunData]] = {}
        for r in runs:
            groups.setdefault(key(r), []).append(r)
        return [(k, sorted(v, key=order)) for k, v in sorted(groups.items())]

    for (a, m, n), rs in group(lambda r: (r.agents, r.tasks, r.queue), lambda r: r.lookahead):
        name = f"{a}A{m}T_N{n}"
        plan.append(("K", f"{name}_by_K", f"{name}: the four metrics for each look-ahead K", rs))
    for (a, m, k), rs in group(lambda r: (r.agents, r.tasks, r.lookahead), lambda r: r.queue):
        name = f"{a}A{m}T_K{k}"
        plan.append(("N", f"{name}_by_N", f"{name}: the four metrics for each queue N", rs))
    for (m, n), rs in group(lambda r: (r.tasks, r.queue), lambda r: (r.agents, r.lookahead)):
        plan.append(
            ("A", f"{m}T_N{n}_by_agents", f"{m}T_N{n}: reward for each K and agent count", rs)
        )
    return plan
