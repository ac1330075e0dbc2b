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

import dataclasses
import html
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fleetbid.contracts.errors import ConfigError
from fleetbid.contracts.runs import POLICY_JSON, RUNS_DIR
from fleetbid.experiments.report_data import check_alpha, load_results
from fleetbid.experiments.report_figures import (
    FORMATS,
    agents_figure,
    figure_plan,
    metrics_figure,
)
from fleetbid.experiments.report_findings import findings, findings_markdown
from fleetbid.experiments.report_tables import (
    COMPARE_COLUMNS,
    TABLE11_COLUMNS,
    compare_rows,
    compare_run,
    comparison_markdown,
    num,
    select_runs,
    table11_markdown,
    table11_rows,
    write_table_csv,
)

HELD_OUT_SEED = 1000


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
    write_table_csv(out / "table11.csv", TABLE11_COLUMNS, rows)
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
            run_dir = runs_dir / RUNS_DIR / run.run
            if not (run_dir / POLICY_JSON).is_file():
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
            write_table_csv(out / "comparison.csv", COMPARE_COLUMNS, comparison)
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
        "<tr>" + "".join(f"<td>{html.escape(num(r.get(c)))}</td>" for c in columns) + "</tr>"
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
