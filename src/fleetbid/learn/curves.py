"""Learning curves of a training run, smoothed with the report's EMA (report Eq. 13)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

from fleetbid.contracts import runs

PANELS = (
    ("reward", "episode reward"),
    ("leadtime_mean", "mean lead time [steps]"),
    ("late_rate", "late rate"),
    ("norm_distance", "normalised distance"),
)


def ema(values: Sequence[float], alpha: float) -> list[float]:
    """``EMA_t = α·x_t + (1 − α)·EMA_{t−1}``, ``EMA_0 = x_0`` (report Eq. 13); NaNs are skipped."""
    out: list[float] = []
    current = math.nan
    for x in values:
        if not math.isnan(x):
            current = x if math.isnan(current) else alpha * x + (1 - alpha) * current
        out.append(current)
    return out


def _floats(cells: Sequence[str | None]) -> list[float]:
    """``""`` and ``nan`` are NaN; any other cell must be a number."""
    return [float(x) if x not in ("", "nan") and x is not None else math.nan for x in cells]


def read_metrics(run_dir: Path) -> dict[str, dict[str, list[float]]]:
    """``{seed_dir_name: {column: values}}`` from every ``seed_*/metrics.csv`` of a run."""
    out: dict[str, dict[str, list[float]]] = {}
    for path in runs.seed_metrics_files(run_dir):
        cols = runs.read_columns(path)
        has_rows = any(len(v) for v in cols.values())
        out[path.parent.name] = {k: _floats(v) for k, v in cols.items()} if has_rows else {}
    return out


def learning_curve(run_dir: Path, path: Path, alpha: float = 0.05, title: str = "") -> Path:
    """Write a PNG: EMA-smoothed reward, lead time, late rate and distance per seed, and ε."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seeds = read_metrics(run_dir)
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for ax, (key, label) in zip(axes.flat, PANELS, strict=True):
        for name, cols in seeds.items():
            if cols:
                ax.plot(cols["episode"], ema(cols[key], alpha), label=name, linewidth=1.4)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    first = next((c for c in seeds.values() if c), None)
    if first is not None:
        twin = axes.flat[0].twinx()
        twin.plot(first["episode"], first["epsilon"], color="grey", linestyle=":", label="ε")
        twin.set_ylabel("ε", color="grey")
        twin.set_ylim(0, 1.05)
    envs = 1
    config = run_dir / runs.CONFIG
    if config.is_file():
        envs = int(json.loads(config.read_text()).get("num_envs", 1))
    for ax in axes[-1]:
        ax.set_xlabel("episode" if envs == 1 else f"episode (a batch of {envs} run side by side)")
    axes.flat[0].legend(loc="lower right", fontsize=8)
    fig.suptitle(title or f"{run_dir.name}: learning curves (EMA, α = {alpha})")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
