"""Figures for evaluations: the side-by-side comparison of dispatchers."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

COMPARISON_METRICS = (
    ("leadtime_mean", "mean lead time [steps]"),
    ("delay_mean", "mean delay [steps]"),
    ("late_rate", "late rate"),
    ("norm_distance", "normalised distance"),
    ("reward", "episode reward"),
)


def comparison_figure(
    title: str,
    results: Sequence[dict[str, Any]],
    path: str | Path,
    offline: dict[str, Any] | None = None,
) -> Path:
    """Bar chart of §4 metrics with 95% CIs, one bar per dispatcher (``results``: §8 objects)."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    names = [r["dispatcher"] for r in results]
    fig, axes = plt.subplots(
        1, len(COMPARISON_METRICS), figsize=(3.2 * len(COMPARISON_METRICS), 3.6)
    )
    colors = [plt.get_cmap("tab10")(i % 10) for i in range(len(names))]
    for ax, (key, label) in zip(axes, COMPARISON_METRICS, strict=True):
        means = [
            r["metrics"][key] if r["metrics"][key] is not None else float("nan") for r in results
        ]
        cis = [r["ci95"][key] if r["ci95"][key] is not None else 0.0 for r in results]
        ax.bar(range(len(names)), means, yerr=cis, capsize=3, color=colors[: len(names)])
        ax.set_xticks(range(len(names)), names, rotation=45, ha="right")
        ax.set_title(label, fontsize=10)
        if offline is not None and key == "norm_distance":
            lb = offline["lower"].get("norm_distance")
            ub = offline["upper"].get("norm_distance")
            if lb is not None:
                ax.axhline(lb, color="k", ls=":", lw=1, label="lower bound")
            if ub is not None:
                ax.axhline(ub, color="k", ls="--", lw=1, label="offline solver")
            ax.legend(fontsize=7, loc="lower right")
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
