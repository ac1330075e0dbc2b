"""``fleetbid report RUNS_DIR``: figures and tables of a sweep (report §4: Figs 11–19, Table 11).

Input, the output of ``fleetbid sweep``::

    RUNS_DIR/sweep.json                  format version, grid, preset, seeds, per-run status
    RUNS_DIR/results.parquet | .csv      one row per run × seed × episode: RESULT_COLUMNS
    RUNS_DIR/runs/{A}A{M}T_K{K}_N{N}/    a ``fleetbid train`` folder (config.json, policy, …)

The table is read from the Parquet file (pyarrow), else from the CSV; a folder with only
``runs/*/`` is read from each run's ``config.json`` and ``seed_*/metrics.csv``.

The rules every figure and table follows (docs/results.md repeats them):

- **Smoothing** (report Eq. 13), per run and seed over its episodes in order:
  ``EMA_0 = x_0`` and ``EMA_t = α·x_t + (1 − α)·EMA_{t−1}``; an episode whose value is NaN (no
  completed task) is skipped: it keeps the previous EMA, and the first finite value starts it.
- **Curves**: the mean over seeds of the per-seed EMAs, drawn over the mean over seeds of the
  raw values (faint).
- **Band**: at each episode, the Student-t 95% confidence interval of the mean over the ``n``
  seeds of the per-seed EMAs, ``± t_{0.975, n−1} · sd / √n`` (sd with ``n − 1``); with one seed
  there is no band.
- **Table 11**: per seed, initial = EMA at the first episode (``= x_0``), final = EMA at the last
  episode; both are means over seeds; increase = ``100 · (final − initial) / |initial|`` %.
- **Comparison**: every run's exported policy (``dqn``, greedy) against every classical
  dispatcher on the held-out episodes ``0 … E−1`` of seed ``--eval-seed`` (default 1000; never a
  training seed, and not the trainer's validation seed 10000), common random numbers, means and
  Student-t 95% CIs over episodes (SPEC §4); the offline reference on the first B of them.
"""

from __future__ import annotations

import csv
import dataclasses
import fnmatch
import html
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import stats

from fleetbid.contracts.errors import ConfigError
from fleetbid.learn.curves import ema as ema_list
from fleetbid.learn.dqn import METRIC_COLUMNS

#: The ``format`` and ``version`` of sweep.json this report reads (those ``fleetbid sweep`` writes).
SWEEP_FORMAT = "fleetbid-sweep"
SWEEP_VERSION = 1
ID_COLUMNS = ("run", "agents", "tasks", "lookahead", "queue", "preset", "seed")
TEXT_COLUMNS = ("run", "preset")
RESULT_COLUMNS: tuple[str, ...] = (*ID_COLUMNS, *METRIC_COLUMNS)
#: The four metrics of report Figs 11 and 15, in the report's order (SPEC §4 names).
FIGURE_METRICS = (
    ("delay_mean", "mean delay [steps]"),
    ("leadtime_mean", "mean lead time [steps]"),
    ("norm_distance", "normalised distance"),
    ("reward", "episode reward"),
)
COMPARE_METRICS = (
    ("reward", "reward"),
    ("delay_mean", "delay"),
    ("leadtime_mean", "lead time"),
    ("late_rate", "late rate"),
    ("norm_distance", "norm. dist."),
)
HELD_OUT_SEED = 1000
FORMATS = ("png", "svg")

FloatArray = npt.NDArray[np.float64]


# ----------------------------------------------------------------------------- smoothing


def check_alpha(alpha: float) -> float:
    if not (0.0 < alpha <= 1.0) or math.isnan(alpha):
        raise ConfigError("--alpha", f"must lie in (0, 1], got {alpha}")
    return float(alpha)


def ema(values: Sequence[float] | FloatArray, alpha: float) -> FloatArray:
    """Report Eq. 13 over ``values`` in order (NaNs skipped, see the module docstring)."""
    return np.asarray(ema_list([float(v) for v in values], check_alpha(alpha)), dtype=np.float64)


def seed_band(values: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Mean over seeds (rows) and the Student-t 95% half width; NaN where fewer than 2 seeds."""
    finite = ~np.isnan(values)
    n = finite.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        total = np.where(finite, values, 0.0).sum(axis=0)
        mean = np.where(n > 0, total / np.maximum(n, 1), np.nan)
        dev = np.where(finite, values - mean, 0.0)
        sd = np.sqrt((dev**2).sum(axis=0) / np.maximum(n - 1, 1))
        t = stats.t.ppf(0.975, np.maximum(n - 1, 1))
        half = np.where(n >= 2, t * sd / np.sqrt(np.maximum(n, 1)), np.nan)
    return mean.astype(np.float64), half.astype(np.float64)


# ----------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class RunData:
    """One run's per-episode metrics: ``values[m]`` is ``(seeds, episodes)``, NaN where absent."""

    run: str
    agents: int
    tasks: int
    lookahead: int
    queue: int
    preset: str
    seeds: tuple[int, ...]
    episodes: FloatArray
    values: dict[str, FloatArray] = field(repr=False)


@dataclass(frozen=True)
class Results:
    runs_dir: Path
    source: str
    runs: list[RunData]
    failed: dict[str, str] = field(default_factory=dict)  # sweep.json: run → status and error

    @property
    def seeds(self) -> tuple[int, ...]:
        return tuple(sorted({s for r in self.runs for s in r.seeds}))


def _float(text: Any) -> float:
    if text is None or text == "":
        return math.nan
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def _read_table(path: Path) -> dict[str, list[Any]]:
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        try:
            return dict(pq.read_table(path).to_pydict())
        except Exception as exc:  # arrow's errors for a truncated or foreign file
            raise ConfigError(str(path), f"cannot read ({exc})") from None
    try:
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            rows = list(reader)
            names = list(reader.fieldnames or [])
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ConfigError(str(path), f"cannot read ({exc})") from None
    return {c: [r.get(c) for r in rows] for c in names}


def read_sweep(runs_dir: Path) -> dict[str, Any]:
    """``sweep.json`` (``{}`` if absent); another format or version raises ``ConfigError``."""
    path = runs_dir / "sweep.json"
    if not path.is_file():
        return {}
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(str(path), f"cannot read ({exc})") from None
    if not isinstance(meta, dict):
        raise ConfigError(str(path), f"is not a {SWEEP_FORMAT} file")
    fmt, version = meta.get("format"), meta.get("version")
    if fmt != SWEEP_FORMAT or version != SWEEP_VERSION:
        raise ConfigError(
            str(path),
            f"format {fmt!r} version {version!r} is not {SWEEP_FORMAT} version {SWEEP_VERSION}, "
            "the one this fleetbid reads (re-run fleetbid sweep with this version)",
        )
    return meta


def _runs_from_table(table: dict[str, list[Any]], path: Path) -> list[RunData]:
    missing = [c for c in RESULT_COLUMNS if c not in table]
    if missing:
        raise ConfigError(
            str(path),
            f"not a results table of this fleetbid version (missing columns: "
            f"{', '.join(missing)}); re-run fleetbid sweep",
        )
    n = len(table["run"])
    if n == 0:
        raise ConfigError(str(path), "has no results (no run of the sweep has finished)")
    num = {
        c: np.array([_float(v) for v in table[c]]) for c in RESULT_COLUMNS if c not in TEXT_COLUMNS
    }
    names = [str(v) for v in table["run"]]
    presets = [str(v) for v in table["preset"]]
    by_run: dict[str, list[int]] = {}
    for i, name in enumerate(names):
        by_run.setdefault(name, []).append(i)
    runs = []
    for name, rows in sorted(by_run.items()):
        idx = np.asarray(rows)
        ids = {c: np.unique(num[c][idx]) for c in ("agents", "tasks", "lookahead", "queue")}
        bad = [c for c, v in ids.items() if v.size != 1 or not np.isfinite(v[0])]
        if bad or len({presets[i] for i in rows}) != 1:
            raise ConfigError(str(path), f"run {name}: {', '.join(bad) or 'preset'} differ")
        seeds = np.unique(num["seed"][idx])
        episodes = np.unique(num["episode"][idx])
        if not (np.all(np.isfinite(seeds)) and np.all(np.isfinite(episodes))):
            raise ConfigError(str(path), f"run {name}: a seed or episode is not a number")
        si = np.searchsorted(seeds, num["seed"][idx])
        ei = np.searchsorted(episodes, num["episode"][idx])
        values = {}
        for m in METRIC_COLUMNS:
            grid = np.full((seeds.size, episodes.size), np.nan)
            grid[si, ei] = num[m][idx]
            values[m] = grid
        runs.append(
            RunData(
                run=name,
                agents=int(ids["agents"][0]),
                tasks=int(ids["tasks"][0]),
                lookahead=int(ids["lookahead"][0]),
                queue=int(ids["queue"][0]),
                preset=presets[rows[0]],
                seeds=tuple(int(s) for s in seeds),
                episodes=episodes,
                values=values,
            )
        )
    return sorted(runs, key=lambda r: (r.tasks, r.agents, r.lookahead, r.queue, r.run))


def _table_from_run_folders(runs_dir: Path) -> dict[str, list[Any]]:
    """The results table rebuilt from ``runs/*/config.json`` and ``seed_*/metrics.csv``."""
    table: dict[str, list[Any]] = {c: [] for c in RESULT_COLUMNS}
    for cfg_path in sorted((runs_dir / "runs").glob("*/config.json")):
        try:
            cfg = json.loads(cfg_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ConfigError(str(cfg_path), f"cannot read ({exc})") from None
        for metrics in sorted(cfg_path.parent.glob("seed_*/metrics.csv")):
            seed = metrics.parent.name.removeprefix("seed_")
            part = _read_table(metrics)
            missing = [c for c in METRIC_COLUMNS if c not in part]
            if missing:
                raise ConfigError(
                    str(metrics), f"not of this fleetbid version (missing: {', '.join(missing)})"
                )
            rows = len(part["episode"])
            ident = {
                "run": cfg_path.parent.name,
                "agents": cfg.get("agents"),
                "tasks": cfg.get("tasks"),
                "lookahead": cfg.get("lookahead"),
                "queue": cfg.get("queue"),
                "preset": cfg.get("preset"),
                "seed": seed,
            }
            for c, v in ident.items():
                table[c].extend([v] * rows)
            for c in METRIC_COLUMNS:
                table[c].extend(part[c])
    return table


def load_results(runs_dir: Path) -> Results:
    """Read a sweep's results (see the module docstring); bad input raises ``ConfigError``."""
    if not runs_dir.exists():
        raise ConfigError("RUNS_DIR", f"{runs_dir} does not exist")
    if not runs_dir.is_dir():
        raise ConfigError("RUNS_DIR", f"{runs_dir} is not a directory")
    sweep = read_sweep(runs_dir)
    failed = {
        str(r.get("name")): f"{r.get('status')}: {r.get('error') or ''}".rstrip(": ")
        for r in sweep.get("runs", [])
        if isinstance(r, dict) and r.get("status") != "done"
    }
    parquet, table_csv = runs_dir / "results.parquet", runs_dir / "results.csv"
    source: Path | None = None
    if parquet.is_file():
        try:
            import pyarrow.parquet  # noqa: F401

            source = parquet
        except ImportError:
            source = table_csv if table_csv.is_file() else None
    elif table_csv.is_file():
        source = table_csv
    if source is not None:
        return Results(runs_dir, str(source), _runs_from_table(_read_table(source), source), failed)
    table = _table_from_run_folders(runs_dir)
    if not table["run"]:
        raise ConfigError(
            "RUNS_DIR",
            f"{runs_dir} has no results (no results.parquet, results.csv or "
            "runs/*/seed_*/metrics.csv)",
        )
    return Results(
        runs_dir, str(runs_dir / "runs"), _runs_from_table(table, runs_dir / "runs"), failed
    )


# ----------------------------------------------------------------------------- figures


def _smoothed(run: RunData, metric: str, alpha: float) -> FloatArray:
    return np.stack([ema(row, alpha) for row in run.values[metric]])


def _draw(ax: Any, run: RunData, metric: str, alpha: float, label: str, color: Any) -> None:
    raw, _ = seed_band(run.values[metric])
    mean, half = seed_band(_smoothed(run, metric, alpha))
    x = run.episodes
    ax.plot(x, raw, color=color, alpha=0.18, linewidth=0.6)
    ax.plot(x, mean, color=color, linewidth=1.5, label=label)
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


def _label(run: RunData, key: str, presets: int) -> str:
    value = {"K": run.lookahead, "N": run.queue, "A": run.agents}[key]
    return f"{key}{value}" + (f" ({run.preset})" if presets > 1 else "")


def metrics_figure(
    runs: Sequence[RunData], key: str, title: str, folder: Path, stem: str, alpha: float
) -> list[Path]:
    """2 × 2 panels (delay, lead time, distance, reward) over episodes, one curve per ``key``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    presets = len({r.preset for r in runs})
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for ax, (metric, label) in zip(axes.flat, FIGURE_METRICS, strict=True):
        for i, run in enumerate(runs):
            _draw(ax, run, metric, alpha, _label(run, key, presets), plt.get_cmap("tab10")(i % 10))
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("episode")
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

    agents = sorted({r.agents for r in runs})
    ks = sorted({r.lookahead for r in runs})
    colors = {k: plt.get_cmap("tab10")(i % 10) for i, k in enumerate(ks)}
    presets = len({r.preset for r in runs})
    fig, axes = plt.subplots(1, len(agents) + 1, figsize=(4.2 * (len(agents) + 1), 4.0))
    for ax, a in zip(axes[:-1], agents, strict=True):
        for run in sorted((r for r in runs if r.agents == a), key=lambda r: r.lookahead):
            _draw(ax, run, "reward", alpha, _label(run, "K", presets), colors[run.lookahead])
        ax.set_title(f"{a} agents", fontsize=10)
        ax.set_xlabel("episode")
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
    smooth = _smoothed(run, metric, alpha)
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


def _num(v: Any, digits: int = 4) -> str:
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
                        _num(r["initial"]),
                        _num(r["final"]),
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


def _write_csv(path: Path, columns: Sequence[str], rows: Sequence[dict[str, Any]]) -> Path:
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
    from fleetbid.learn.dqn import load_config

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
    text = _num(v)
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
    return "\n".join(out)


# ----------------------------------------------------------------------------- findings


@dataclass(frozen=True)
class Finding:
    """One statement of the report's results section, checked on this sweep's training curves."""

    key: str
    claim: str
    rule: str
    verdict: str  # "reproduces", "partly", "does not reproduce" or "not in this grid"
    numbers: list[str]


def _curve(run: RunData, alpha: float) -> FloatArray:
    """The seed-mean of the per-seed reward EMAs (the curve the figures draw)."""
    return seed_band(_smoothed(run, "reward", alpha))[0]


def _count_verdict(hits: int, total: int) -> str:
    if total == 0:
        return "not in this grid"
    if hits == total:
        return "reproduces"
    return "partly" if hits else "does not reproduce"


def findings(runs: Sequence[RunData], alpha: float) -> list[Finding]:
    """The six findings of report §4.3–4.5, each by the rule it states (on the reward curves)."""

    def pick(**want: int) -> list[RunData]:
        return [r for r in runs if all(getattr(r, k) == v for k, v in want.items())]

    def by_scenario(**want: int) -> dict[tuple[int, int], list[RunData]]:
        out: dict[tuple[int, int], list[RunData]] = {}
        for r in pick(**want):
            out.setdefault((r.agents, r.tasks), []).append(r)
        return dict(sorted(out.items()))

    def finals(rs: Sequence[RunData], key: str) -> dict[int, RewardProgress]:
        return {getattr(r, key): progress(r, alpha) for r in sorted(rs, key=lambda r: r.run)}

    def fmt(ps: dict[int, RewardProgress], key: str, field: str = "final") -> str:
        if field == "final":
            return ", ".join(f"{key}{v} {_num(p.final)}" for v, p in sorted(ps.items()))
        return ", ".join(f"{key}{v} {_num(p.increase_pct, 3)}%" for v, p in sorted(ps.items()))

    out = []
    # 1. K5 best for 4A20T_N0
    base = finals(pick(agents=4, tasks=20, queue=0), "lookahead")
    verdict = "not in this grid"
    if 5 in base and len(base) >= 2:
        best = max(base, key=lambda k: base[k].final)
        verdict = "reproduces" if best == 5 else "does not reproduce"
    out.append(
        Finding(
            "k5_best",
            "K5 performs best on 4A20T_N0",
            "K5 has the highest final reward among the K of 4A20T_N0",
            verdict,
            [f"4A20T_N0 final reward: {fmt(base, 'K')}"] if base else [],
        )
    )
    # 2. K1 peaks then deteriorates
    hits, nums = 0, []
    k1 = pick(lookahead=1, queue=0)
    for r in sorted(k1, key=lambda r: (r.tasks, r.agents)):
        c = _curve(r, alpha)
        i = int(np.nanargmax(c))
        init, peak, fin = float(c[0]), float(c[i]), float(c[-1])
        ok = i < 0.9 * (c.size - 1) and peak > init and (peak - fin) >= 0.25 * (peak - init)
        hits += ok
        nums.append(
            f"{r.agents}A{r.tasks}T_K1_N0: initial {_num(init)}, peak {_num(peak)} at episode "
            f"{int(r.episodes[i])} of {c.size}, final {_num(fin)}" + (" ✓" if ok else "")
        )
    out.append(
        Finding(
            "k1_peaks",
            "K1 improves fastest, peaks and then deteriorates",
            "the seed-mean EMA peaks before the last 10% of episodes and the final value has "
            "lost at least a quarter of the gain (peak − initial)",
            _count_verdict(hits, len(k1)),
            nums,
        )
    )
    # 3. K20 grows least; 6. the number of agents does not change the picture
    hits = total = 0
    nums = []
    extremes: dict[int, list[tuple[int, int, int]]] = {}
    for (a, m), rs in by_scenario(queue=0).items():
        ps = finals(rs, "lookahead")
        if len(ps) < 2:
            continue
        least = min(ps, key=lambda k: ps[k].increase_pct)
        most = max(ps, key=lambda k: ps[k].final)
        extremes.setdefault(m, []).append((a, least, most))
        if 20 in ps:
            total += 1
            hits += least == 20
        nums.append(f"{a}A{m}T_N0 increase: {fmt(ps, 'K', 'increase')} (least: K{least})")
    out.append(
        Finding(
            "k20_least",
            "K20 shows the smallest growth of the reward",
            "K20 has the smallest Table 11 increase among the K of each {A}A{M}T_N0",
            _count_verdict(hits, total),
            nums,
        )
    )
    # 4. N0 beats longer queues; 5. N4 collapses
    hits = total = 0
    nums, n4_hits, n4_total, n4_nums = [], 0, 0, []
    for (a, m), rs in by_scenario(lookahead=5).items():
        ps = finals(rs, "queue")
        if 0 in ps and len(ps) >= 2:
            total += 1
            hits += max(ps, key=lambda n: ps[n].final) == 0
            nums.append(f"{a}A{m}T_K5 final reward: {fmt(ps, 'N')}")
        for r in rs:
            if r.queue == 4:
                c = _curve(r, alpha)
                i = int(np.nanargmax(c))
                ok = float(c[i]) > float(c[0]) and float(c[-1]) < float(c[0])
                n4_total += 1
                n4_hits += ok
                n4_nums.append(
                    f"{a}A{m}T_K5_N4: initial {_num(float(c[0]))}, peak {_num(float(c[i]))} at "
                    f"episode {int(r.episodes[i])}, final {_num(float(c[-1]))}"
                    + (" ✓" if ok else "")
                )
    out.append(
        Finding(
            "n0_best",
            "N0 beats longer individual queues",
            "N0 has the highest final reward among the N of each {A}A{M}T_K5",
            _count_verdict(hits, total),
            nums,
        )
    )
    out.append(
        Finding(
            "n4_collapses",
            "N4 rises, then collapses below its initial reward",
            "the seed-mean EMA of {A}A{M}T_K5_N4 rises above its initial value and ends below it",
            _count_verdict(n4_hits, n4_total),
            n4_nums,
        )
    )
    nums = []
    same = 0
    for m, rows in sorted(extremes.items()):
        leasts = {least for _a, least, _most in rows}
        bests = {most for _a, _least, most in rows}
        same += (len(leasts) == 1) + (len(bests) == 1)
        nums.append(
            f"{m} tasks, N0: "
            + "; ".join(f"{a}A best K{most}, least growth K{least}" for a, least, most in rows)
        )
    multi = [m for m, rows in extremes.items() if len(rows) >= 2]
    verdict = "not in this grid"
    if multi:
        verdict = _count_verdict(same, 2 * len(extremes))
    out.append(
        Finding(
            "agents_same",
            "The number of agents does not change the picture",
            "for every agent count the same K has the highest final reward and the same K the "
            "smallest increase (N0); partly: one of the two holds",
            verdict,
            nums,
        )
    )
    return out


def findings_markdown(items: Sequence[Finding], alpha: float, seeds: Sequence[int]) -> str:
    out = [
        "# The report's findings on this sweep",
        "",
        f"Training curves of the reward, EMA α = {alpha:g}, seeds {', '.join(map(str, seeds))}; "
        "final and increase as in Table 11.",
        "",
    ]
    for f in items:
        out += [f"## {f.claim}: **{f.verdict}**", "", f"Rule: {f.rule}.", ""]
        out += [f"- {n}" for n in f.numbers] or ["- (no run of this grid applies)"]
        out.append("")
    return "\n".join(out)


# ----------------------------------------------------------------------------- the report


@dataclass
class ReportOptions:
    alpha: float = 0.05
    compare: bool = True
    eval_episodes: int = 20
    eval_seed: int = HELD_OUT_SEED
    bound_episodes: int = 2
    bound_time_limit: float = 1.0
    compare_runs: str | None = None

    def check(self) -> None:
        check_alpha(self.alpha)
        if self.eval_episodes < 1:
            raise ConfigError("--eval-episodes", f"must be >= 1, got {self.eval_episodes}")
        if self.bound_episodes < 0:
            raise ConfigError("--bound-episodes", f"must be >= 0, got {self.bound_episodes}")
        if self.bound_time_limit <= 0:
            raise ConfigError("--bound-time-limit", f"must be > 0, got {self.bound_time_limit}")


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


def write_report(
    runs_dir: Path,
    out_dir: Path | None = None,
    options: ReportOptions | None = None,
    log: Callable[[str], None] | None = None,
    on_phase: Callable[[str, int], None] | None = None,
    on_advance: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """Write figures, tables and ``index.html``; returns a manifest (paths relative to out).

    ``log`` gets a line per stage; ``on_phase(name, total)`` starts a stage of ``total`` steps
    and ``on_advance()`` marks one step done (a progress bar).
    """
    opts = options or ReportOptions()
    opts.check()
    results = load_results(runs_dir)
    if opts.compare and opts.eval_seed in results.seeds:
        raise ConfigError(
            "--eval-seed", f"{opts.eval_seed} is a training seed of this sweep; pick another"
        )
    out = out_dir if out_dir is not None else runs_dir / "report"
    figures_dir = out / "figures"
    figures_dir.mkdir(parents=True, exist_ok=True)
    say = log or (lambda _m: None)
    phase = on_phase or (lambda _name, _total: None)
    advance = on_advance or (lambda: None)

    plan = figure_plan(results.runs)
    figures: list[dict[str, Any]] = []
    phase("figures", len(plan))
    for kind, stem, title, rs in plan:
        if kind == "A":
            paths = agents_figure(rs, title, figures_dir, stem, opts.alpha)
        else:
            paths = metrics_figure(rs, kind, title, figures_dir, stem, opts.alpha)
        figures.append(
            {"kind": kind, "title": title, "files": [str(p.relative_to(out)) for p in paths]}
        )
        advance()

    rows = table11_rows(results.runs, opts.alpha)
    _write_csv(out / "table11.csv", TABLE11_COLUMNS, rows)
    (out / "table11.md").write_text(table11_markdown(rows, opts.alpha))
    tables = ["table11.md", "table11.csv"]

    found = findings(results.runs, opts.alpha)
    (out / "findings.md").write_text(findings_markdown(found, opts.alpha, results.seeds))
    tables.append("findings.md")

    comparison: list[dict[str, Any]] = []
    skipped: list[str] = []
    if opts.compare:
        chosen = select_runs(results.runs, opts.compare_runs)
        from fleetbid.core.dispatchers import DISPATCHERS
        from fleetbid.experiments.figures import comparison_figure

        phase("held-out episodes", len(chosen) * opts.eval_episodes * (len(DISPATCHERS) + 1))
        for run in chosen:
            run_dir = runs_dir / "runs" / run.run
            if not (run_dir / "policy.json").is_file():
                skipped.append(run.run)
                continue
            say(f"comparison: {run.run} on seed {opts.eval_seed}, {opts.eval_episodes} episodes")
            obj = compare_run(
                run_dir,
                run,
                opts.eval_episodes,
                opts.eval_seed,
                opts.bound_episodes,
                opts.bound_time_limit,
                on_episode=advance,
            )
            files = []
            for ext in FORMATS:
                p = comparison_figure(
                    f"{run.run}: held-out seed {opts.eval_seed}, {opts.eval_episodes} episodes "
                    "(95% CI)",
                    obj["results"],
                    figures_dir / f"{run.run}_compare.{ext}",
                    obj.get("offline"),
                )
                files.append(str(p.relative_to(out)))
            figures.append({"kind": "compare", "title": f"{run.run}: comparison", "files": files})
            comparison.extend(compare_rows(obj))
        if skipped:
            say(f"comparison: no policy file in {', '.join(skipped)} (skipped)")
        if comparison:
            _write_csv(out / "comparison.csv", COMPARE_COLUMNS, comparison)
            (out / "comparison.md").write_text(comparison_markdown(comparison, opts.eval_seed))
            tables += ["comparison.md", "comparison.csv"]

    manifest: dict[str, Any] = {
        "runs_dir": str(runs_dir),
        "source": results.source,
        "runs": [r.run for r in results.runs],
        "seeds": list(results.seeds),
        "alpha": opts.alpha,
        "figures": figures,
        "tables": tables,
        "compare": opts.compare,
        "eval_seed": opts.eval_seed if opts.compare else None,
        "eval_episodes": opts.eval_episodes if opts.compare else None,
        "compare_skipped": skipped,
        "not_done": results.failed,
        "table11": rows,
        "findings": [dataclasses.asdict(f) for f in found],
    }
    (out / "index.html").write_text(index_html(manifest, rows, comparison))
    manifest["index"] = "index.html"
    ready: dict[str, Any] = _json_ready(manifest)
    (out / "report.json").write_text(json.dumps(ready, indent=1, allow_nan=False) + "\n")
    return ready


def _json_ready(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _json_ready(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_ready(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


# ----------------------------------------------------------------------------- index.html


def _html_table(columns: Sequence[str], rows: Sequence[dict[str, Any]]) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(_num(r.get(c)))}</td>" for c in columns) + "</tr>"
        for r in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


SECTIONS = (
    ("K", "Each look-ahead K (report Figs 11–14)"),
    ("N", "Each queue length N (report Figs 15–18)"),
    ("A", "Agent count (report Fig 19)"),
    ("compare", "Held-out comparison"),
)


def index_html(
    manifest: dict[str, Any],
    table11: Sequence[dict[str, Any]],
    comparison: Sequence[dict[str, Any]],
) -> str:
    """One self-contained page: relative links only, no script, no external style or font."""
    e = html.escape
    parts = [
        "<!doctype html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        "<title>fleetbid report</title>",
        "<style>body{font-family:sans-serif;max-width:1200px;margin:1em auto;padding:0 1em}"
        "img{max-width:100%;height:auto;border:1px solid #ddd}"
        "table{border-collapse:collapse;font-size:0.85em;margin:0.5em 0}"
        "td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}"
        ".wide{overflow-x:auto}figure{margin:1em 0}</style>",
        "</head><body>",
        "<h1>fleetbid report</h1>",
        f"<p>Results: <code>{e(manifest['source'])}</code>; {len(manifest['runs'])} runs; "
        f"seeds {e(', '.join(map(str, manifest['seeds'])))}; EMA α = {manifest['alpha']:g} "
        "(report Eq. 13: EMA<sub>0</sub> = x<sub>0</sub>, EMA<sub>t</sub> = α·x<sub>t</sub> + "
        "(1 − α)·EMA<sub>t−1</sub>). Curves: mean over seeds of the per-seed EMA over the raw "
        "mean (faint); band: Student-t 95% interval over seeds where there are ≥ 2.</p>",
        "<h2>Table 11: progress of the reward</h2>",
        '<p><a href="table11.md">table11.md</a> · <a href="table11.csv">table11.csv</a></p>',
        f'<div class="wide">{_html_table(TABLE11_COLUMNS, table11)}</div>',
    ]
    parts.append('<h2>The report\'s findings</h2><p><a href="findings.md">findings.md</a></p><ul>')
    for f in manifest["findings"]:
        nums = "".join(f"<li>{e(n)}</li>" for n in f["numbers"])
        parts.append(
            f"<li><b>{e(f['claim'])}</b>: {e(f['verdict'])}. <i>{e(f['rule'])}.</i>"
            f"<ul>{nums}</ul></li>"
        )
    parts.append("</ul>")
    if manifest["not_done"]:
        items = "".join(
            f"<li><code>{e(name)}</code>: {e(why)}</li>"
            for name, why in manifest["not_done"].items()
        )
        parts.append(f"<p>Runs of sweep.json that have not finished:</p><ul>{items}</ul>")
    for kind, heading in SECTIONS:
        figs = [f for f in manifest["figures"] if f["kind"] == kind]
        if kind == "compare":
            if not manifest["compare"]:
                continue
            parts.append(f"<h2>{heading}</h2>")
            parts.append(
                f"<p>Held-out seed {manifest['eval_seed']}, {manifest['eval_episodes']} episodes "
                'per dispatcher. <a href="comparison.md">comparison.md</a> · '
                '<a href="comparison.csv">comparison.csv</a></p>'
                if comparison
                else "<p>No run has a policy file to compare.</p>"
            )
            if comparison:
                parts.append(f'<div class="wide">{_html_table(COMPARE_COLUMNS, comparison)}</div>')
        else:
            parts.append(f"<h2>{heading}</h2>")
        for f in figs:
            png = next(p for p in f["files"] if p.endswith(".png"))
            svg = next(p for p in f["files"] if p.endswith(".svg"))
            parts.append(
                f'<figure><a href="{e(svg)}"><img src="{e(png)}" alt="{e(f["title"])}"></a>'
                f'<figcaption>{e(f["title"])} (<a href="{e(svg)}">SVG</a>)</figcaption></figure>'
            )
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
