"""Figures for evaluations: the side-by-side comparison of dispatchers."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.figure import Figure

from fleetbid.contracts.palette import dispatcher_color

COMPARISON_METRICS = (
    ("leadtime_mean", "mean lead time [steps]"),
    ("delay_mean", "mean delay [steps], < 0: early"),
    ("late_rate", "late rate"),
    ("norm_distance", "normalised distance"),
    ("reward", "episode reward"),
)


#: Metrics whose axis starts near the data, not at 0: the differences between dispatchers are
#: a few percent of the value (rewards in the hundreds, distances around 1).
NEAR_DATA = frozenset({"reward", "norm_distance"})


def _near_data(ax: Any, values: Sequence[float]) -> None:
    """Limit the y axis to ``values`` (bar tops, CI ends, reference lines) plus a margin."""
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return
    lo, hi = min(finite), max(finite)
    pad = 0.15 * (hi - lo) if hi > lo else 0.05 * abs(hi) or 1.0
    ax.set_ylim(lo - pad, hi + pad)


def comparison_figure(
    title: str,
    results: Sequence[dict[str, Any]],
    path: str | Path,
    offline: dict[str, Any] | None = None,
) -> Path:
    """Write :func:`build_comparison`'s figure to ``path`` (PNG)."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig = build_comparison(title, results, offline)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def build_comparison(
    title: str,
    results: Sequence[dict[str, Any]],
    offline: dict[str, Any] | None = None,
) -> Figure:
    """Bar chart of §4 metrics with 95% CIs, one bar per dispatcher (``results``: §8 objects).

    Colours come from :mod:`fleetbid.contracts.palette`. The reward and distance axes start
    near the data (see :data:`NEAR_DATA`); the offline reference lines say how many episodes
    they cover (the first B of ``--bound-episodes``, fewer than the bars); the legend sits
    below the panels, outside every axes.
    """
    names = [r["dispatcher"] for r in results]
    fig, axes = plt.subplots(
        1, len(COMPARISON_METRICS), figsize=(3.2 * len(COMPARISON_METRICS), 4.2)
    )
    colors = [dispatcher_color(n) for n in names]
    handles: list[Any] = []
    for ax, (key, label) in zip(axes, COMPARISON_METRICS, strict=True):
        means = [
            r["metrics"][key] if r["metrics"][key] is not None else float("nan") for r in results
        ]
        cis = [r["ci95"][key] if r["ci95"][key] is not None else 0.0 for r in results]
        ax.bar(range(len(names)), means, yerr=cis, capsize=3, color=colors)
        ax.set_xticks(range(len(names)), names, rotation=45, ha="right")
        ax.set_title(label, fontsize=10)
        span = [m - c for m, c in zip(means, cis, strict=True)]
        span += [m + c for m, c in zip(means, cis, strict=True)]
        if offline is not None and key == "norm_distance":
            first = f"first {offline['episodes']} episodes"
            lb = offline["lower"].get("norm_distance")
            ub = offline["upper"].get("norm_distance")
            if lb is not None:
                handles.append(
                    ax.axhline(lb, color="k", ls=":", lw=1, label=f"lower bound, {first}")
                )
                span.append(lb)
            if ub is not None:
                handles.append(
                    ax.axhline(
                        ub,
                        color=dispatcher_color("offline"),
                        ls="--",
                        lw=1,
                        label=f"offline solver, {first}",
                    )
                )
                span.append(ub)
        if key in NEAR_DATA:
            _near_data(ax, span)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(title, fontsize=11)
    if handles:
        fig.legend(
            handles=handles,
            loc="lower center",
            ncol=len(handles),
            fontsize=8,
            frameon=False,
            bbox_to_anchor=(0.5, 0.0),
        )
        fig.tight_layout(rect=(0.0, 0.07, 1.0, 1.0))
    else:
        fig.tight_layout()
    return fig
