"""The ``fleetbid`` command line: one Typer app, each command a thin function over the library.

Exit status: 0 on success, 2 on bad usage or bad input (one line saying what and where),
1 on an internal failure (SPEC §8).
"""

from __future__ import annotations

import json
import sys
import traceback
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from fleetbid.contracts.errors import ConfigError
from fleetbid.sim.types import EnvConfig

app = typer.Typer(
    name="fleetbid",
    help="Auction-based dispatching of transport tasks to fleets of autonomous mobile robots.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
out = Console(width=None if sys.stdout.isatty() else 150)
err = Console(stderr=True, soft_wrap=True)

# ----------------------------------------------------------------------------- shared options

Agents = Annotated[int, typer.Option("--agents", "-A", help="Number of robots A.")]
Tasks = Annotated[int, typer.Option("--tasks", "-M", help="Tasks per episode M.")]
Lookahead = Annotated[int, typer.Option("--lookahead", "-K", help="Look-ahead K (1 = none).")]
Queue = Annotated[int, typer.Option("--queue", "-N", help="Individual queue length N.")]
Width = Annotated[int, typer.Option("--width", help="Grid width W.")]
Height = Annotated[int, typer.Option("--height", help="Grid height H.")]
Load = Annotated[float, typer.Option("--load", help="Offered load; arrivals λ = load·A/s̄.")]
MaxSteps = Annotated[
    int | None, typer.Option("--max-steps", help="Truncation step (default 100 + 4⌈M·s̄/A⌉).")
]
Scenario = Annotated[
    Path | None,
    typer.Option("--scenario", help="Scenario JSON file (SPEC §2) instead of the generator."),
]
Seed = Annotated[int, typer.Option("--seed", help="Seed; episode e of seed s is fixed by (s, e).")]
JsonFlag = Annotated[bool, typer.Option("--json", help="Print one JSON object as the last line.")]


def _config(
    agents: int,
    tasks: int,
    lookahead: int,
    queue: int,
    width: int,
    height: int,
    load: float,
    max_steps: int | None,
) -> EnvConfig:
    try:
        return EnvConfig(
            width=width,
            height=height,
            num_agents=agents,
            num_tasks=tasks,
            lookahead=lookahead,
            queue=queue,
            load=load,
            max_steps=max_steps,
        )
    except ConfigError as exc:
        flag = {
            "agents": "--agents",
            "tasks": "--tasks",
            "lookahead": "--lookahead",
            "queue": "--queue",
            "grid": "--width/--height",
            "load": "--load",
            "max_steps": "--max-steps",
        }.get(exc.field, exc.field)
        raise ConfigError(flag, exc.reason) from None


def _scenario(path: Path | None) -> Any:
    if path is None:
        return None
    from fleetbid.sim.generator import load_scenario

    return load_scenario(path)


def _progress() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=err,
        transient=True,
        disable=not err.is_terminal,
    )


def _fmt(value: float | None, ci: float | None = None, digits: int = 2) -> str:
    if value is None:
        return "—"
    text = f"{value:.{digits}f}"
    if ci is not None:
        text += f" ± {ci:.{digits}f}"
    return text


def _print_json(obj: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj, allow_nan=False) + "\n")
    sys.stdout.flush()


# ----------------------------------------------------------------------------- evaluate

TABLE_METRICS = (
    ("leadtime_mean", "lead time"),
    ("delay_mean", "delay"),
    ("late_rate", "late rate"),
    ("wait_mean", "wait"),
    ("norm_distance", "norm. dist."),
    ("reward", "reward"),
    ("makespan", "makespan"),
)


@app.command()
def evaluate(
    dispatcher: Annotated[
        str,
        typer.Option(
            "--dispatcher",
            "-d",
            help=(
                "One dispatcher or a comma list: random, fifo, greedy, hungarian, auction, "
                "dqn (needs --policy; added to the list when --policy is given)."
            ),
        ),
    ] = "hungarian,greedy,fifo,auction,random",
    agents: Agents = 4,
    tasks: Tasks = 20,
    lookahead: Lookahead = 5,
    queue: Queue = 0,
    width: Width = 10,
    height: Height = 10,
    load: Load = 0.8,
    max_steps: MaxSteps = None,
    scenario: Scenario = None,
    episodes: Annotated[
        int, typer.Option("--episodes", "-E", help="Episodes per dispatcher.")
    ] = 100,
    seed: Seed = 1,
    bound_episodes: Annotated[
        int,
        typer.Option(
            "--bound-episodes",
            help="Also solve the offline reference (OR-Tools) on the first B episodes (0 = off).",
        ),
    ] = 0,
    bound_time_limit: Annotated[
        float, typer.Option("--bound-time-limit", help="Solver time limit per episode [s].")
    ] = 1.0,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Write a comparison figure (PNG) here.")
    ] = None,
    save: Annotated[Path | None, typer.Option("--save", help="Also write the JSON here.")] = None,
    policy: Annotated[
        Path | None,
        typer.Option("--policy", help="Trained DQN (a fleetbid train --out folder) for 'dqn'."),
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """Evaluate dispatchers side by side on the same seeds (common random numbers)."""
    from fleetbid.experiments.evaluate import (
        evaluate as run_eval,
    )
    from fleetbid.experiments.evaluate import (
        make_setup,
        offline_comparison,
        parse_dispatchers,
        results_json,
    )

    names = parse_dispatchers(dispatcher, policy)
    cfg = _config(agents, tasks, lookahead, queue, width, height, load, max_steps)
    if bound_episodes < 0:
        raise ConfigError("--bound-episodes", f"must be >= 0, got {bound_episodes}")
    if bound_time_limit <= 0:
        raise ConfigError("--bound-time-limit", f"must be > 0, got {bound_time_limit}")
    try:
        setup = make_setup(cfg, episodes, seed, _scenario(scenario))
    except ConfigError as exc:
        raise ConfigError(
            "--episodes" if exc.field == "episodes" else exc.field, exc.reason
        ) from None
    bidder = None
    if policy is not None:
        from fleetbid.core.policy import load_policy

        bidder = load_policy(policy, lookahead=setup.config.lookahead, grid=setup.config.grid)
        if "dqn" not in names:
            names.insert(0, "dqn")

    err.print(
        f"fleetbid evaluate: scenario={setup.name} dispatchers={','.join(names)} "
        f"episodes={episodes} seed={seed} K={setup.config.lookahead} N={setup.config.queue} "
        f"max_steps={setup.config.horizon}",
        highlight=False,
    )
    with _progress() as progress:
        bar = progress.add_task("episodes", total=len(names) * episodes)
        results = run_eval(
            setup, names, on_episode=lambda _n, _e: progress.advance(bar), policy=bidder
        )
        offline = None
        if bound_episodes:
            bbar = progress.add_task("offline bound", total=min(bound_episodes, episodes))
            offline = offline_comparison(
                setup,
                results,
                bound_episodes,
                bound_time_limit,
                on_episode=lambda _e: progress.advance(bbar),
            )
    obj = results_json(setup, results, offline)
    if save is not None:
        save.parent.mkdir(parents=True, exist_ok=True)
        save.write_text(json.dumps(obj, indent=1, allow_nan=False) + "\n")
    per = obj.get("results", [obj])
    if plot is not None:
        from fleetbid.experiments.figures import comparison_figure

        comparison_figure(
            f"{setup.name}: {episodes} episodes, seed {seed} (95% CI)",
            per,
            plot,
            obj.get("offline"),
        )
    if as_json:
        _print_json(obj)
        return

    table = Table(title=f"{setup.name} — {episodes} episodes, seed {seed}, mean ± 95% CI")
    table.add_column("dispatcher", style="bold")
    for _key, label in TABLE_METRICS:
        table.add_column(label, justify="right")
    table.add_column("truncated", justify="right")
    for r in per:
        table.add_row(
            r["dispatcher"],
            *[_fmt(r["metrics"][k], r["ci95"][k]) for k, _ in TABLE_METRICS],
            _fmt(r["metrics"]["truncated"]),
        )
    out.print(table)
    if offline is not None:
        ot = Table(
            title=(
                f"Offline reference on episodes 0…{offline['episodes'] - 1} "
                f"(full information, {offline['time_limit_s']} s per episode)"
            )
        )
        ot.add_column("")
        for col in ("norm. dist.", "travel", "lead time", "late rate"):
            ot.add_column(col, justify="right")
        for name, m in offline["dispatchers_same_episodes"].items():
            ot.add_row(
                name, _fmt(m["norm_distance"]), "", _fmt(m["leadtime_mean"]), _fmt(m["late_rate"])
            )
        up, lo = offline["upper"], offline["lower"]
        ot.add_row(
            "offline solver (upper bound)",
            _fmt(up["norm_distance"]),
            _fmt(up["travel"], digits=1),
            _fmt(up["leadtime_mean"]),
            _fmt(up["late_rate"]),
        )
        ot.add_row("lower bound", _fmt(lo["norm_distance"]), _fmt(lo["travel"], digits=1), "", "")
        out.print(ot)
    if plot is not None:
        out.print(f"figure: {plot}")
    if save is not None:
        out.print(f"results: {save}")


# ----------------------------------------------------------------------------- train


def _train_flags(build: Any) -> Any:
    """Run ``build()``; a ``ConfigError`` on a config field names the ``--flag`` instead."""
    try:
        return build()
    except ConfigError as exc:
        field = exc.field if exc.field.startswith("-") else f"--{exc.field.replace('_', '-')}"
        raise ConfigError(field, exc.reason) from None


@app.command()
def train(
    preset: Annotated[
        str, typer.Option("--preset", help="report (SPEC §6, faithful) or fleetbid (improved).")
    ] = "report",
    agents: Agents = 4,
    tasks: Tasks = 20,
    lookahead: Lookahead = 5,
    queue: Queue = 0,
    width: Width = 10,
    height: Height = 10,
    load: Load = 0.8,
    episodes: Annotated[
        int | None,
        typer.Option(
            "--episodes",
            "-E",
            help="Episodes (default: the preset's; report: 1000 for 20 tasks, 50 for 1000).",
        ),
    ] = None,
    seed: Seed = 0,
    seeds: Annotated[
        str | None,
        typer.Option("--seeds", help="Comma list of seeds trained side by side (vmap)."),
    ] = None,
    network: Annotated[
        str | None, typer.Option("--network", help="mlp (default) or cnn (the report's CNN).")
    ] = None,
    device: Annotated[
        str, typer.Option("--device", help="cpu, gpu, or auto (a GPU when JAX finds one).")
    ] = "auto",
    out_dir: Annotated[
        Path, typer.Option("--out", help="Run folder: logs, checkpoint, policy.")
    ] = Path("runs/dqn"),
    resume: Annotated[
        Path | None,
        typer.Option(
            "--resume", help="Continue the run in this folder (only --episodes may change)."
        ),
    ] = None,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Write the learning curves (PNG) here.")
    ] = None,
    overrides: Annotated[
        list[str] | None,
        typer.Option(
            "--set", help="Override a config field, FIELD=VALUE (repeatable; docs/learning.md)."
        ),
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """Train the DQN bidder (one network shared by all robots) and export its policy."""
    from fleetbid.learn import dqn

    if resume is not None:
        cfg = dqn.load_config(resume, episodes)
        out_dir = resume
        done = dqn.load_checkpoint(resume / dqn.CHECKPOINT, dqn.abstract_states(cfg)).episode
        if int(done[0]) > cfg.episodes:
            raise ConfigError("--episodes", f"{resume} already has {int(done[0])} episodes")
    else:
        seed_list = (seed,) if seeds is None else dqn.parse_seeds(seeds)
        _config(agents, tasks, lookahead, queue, width, height, load, None)  # flag names
        values: dict[str, Any] = {
            "agents": agents,
            "tasks": tasks,
            "lookahead": lookahead,
            "queue": queue,
            "width": width,
            "height": height,
            "load": load,
            "episodes": episodes,
            "seeds": seed_list,
            "network": network,
        }
        values.update(dqn.parse_overrides(overrides or []))
        cfg = _train_flags(lambda: dqn.make_config(preset, **values))
    used = dqn.select_device(device)
    err.print(
        f"fleetbid train: scenario={cfg.run_name} preset={cfg.preset} network={cfg.network} "
        f"episodes={cfg.episodes} seeds={','.join(map(str, cfg.seeds))} device={used} "
        f"out={out_dir}" + (" (resumed)" if resume is not None else ""),
        highlight=False,
    )
    err.print(f"config: {dqn.describe(cfg)}", highlight=False)
    progress = Progress(
        TextColumn("[bold]training"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("episodes  reward {task.fields[reward]}  ε {task.fields[eps]}"),
        TimeElapsedColumn(),
        console=err,
        transient=True,
        disable=not err.is_terminal,
    )
    with progress:
        bar = progress.add_task("train", total=cfg.episodes, reward="—", eps="—")

        def on_chunk(r: Any) -> None:
            progress.update(
                bar, completed=r.episode, reward=f"{r.reward:.0f}", eps=f"{r.epsilon:.3f}"
            )
            if not err.is_terminal:
                err.print(
                    f"episode {r.episode}/{r.total} reward {r.reward:.1f} ε {r.epsilon:.3f} "
                    f"lead time {r.leadtime:.2f}",
                    highlight=False,
                )

        summary = dqn.run_training(
            cfg,
            out_dir,
            resume=resume is not None,
            on_chunk=on_chunk,
            log=lambda m: err.print(m, highlight=False),
        )
    if plot is not None:
        from fleetbid.learn.curves import learning_curve

        learning_curve(out_dir, plot, title=f"{cfg.run_name}, preset {cfg.preset}: learning curves")
    if as_json:
        _print_json(dqn.summary_json(summary))
        return
    title = f"{cfg.run_name}: greedy validation, {cfg.val_episodes} episodes of seed {cfg.val_seed}"
    table = Table(title=title)
    table.add_column("seed", justify="right")
    for _key, label in TABLE_METRICS:
        table.add_column(label, justify="right")
    for v in summary["validation"]:
        table.add_row(str(v["seed"]), *[_fmt(v[k]) for k, _ in TABLE_METRICS])
    out.print(table)
    out.print(
        f"{summary['env_steps']} environment steps in {summary['wall_s']:.1f} s "
        f"({summary['env_steps_per_s']:.0f} steps/s); policy of seed {summary['policy_seed']}: "
        f"{out_dir / 'policy.json'}; TensorBoard: tensorboard --logdir {out_dir}"
    )
    if plot is not None:
        out.print(f"learning curves: {plot}")


# ----------------------------------------------------------------------------- bound


@app.command()
def bound(
    agents: Agents = 4,
    tasks: Tasks = 20,
    width: Width = 10,
    height: Height = 10,
    load: Load = 0.8,
    scenario: Scenario = None,
    seed: Seed = 1,
    episode: Annotated[int, typer.Option("--episode", help="Episode index e.")] = 0,
    time_limit: Annotated[float, typer.Option("--time-limit", help="Solver time limit [s].")] = 5.0,
    as_json: JsonFlag = False,
) -> None:
    """Offline reference of one episode: the solver's best schedule and a provable lower bound."""
    from fleetbid.experiments.bound import bound_summary
    from fleetbid.sim.generator import generate

    if time_limit <= 0:
        raise ConfigError("--time-limit", f"must be > 0, got {time_limit}")
    if episode < 0:
        raise ConfigError("--episode", f"must be >= 0, got {episode}")
    cfg = _config(agents, tasks, 1, 0, width, height, load, None).with_(name=f"{agents}A{tasks}T")
    inst = _scenario(scenario)
    if inst is None:
        inst = generate(cfg, seed, episode)
    err.print(
        f"fleetbid bound: scenario={inst.name} seed={seed} episode={episode} "
        f"time_limit={time_limit}s",
        highlight=False,
    )
    summary = bound_summary(inst, time_limit)
    obj = {"scenario": inst.name, "seed": seed, "episode": episode, **summary}
    if as_json:
        _print_json(json.loads(json.dumps(obj, default=float)))
        return
    table = Table(title=f"Offline reference — {inst.name}, seed {seed}, episode {episode}")
    table.add_column("")
    table.add_column("value", justify="right")
    for section in ("upper", "lower"):
        for key, value in summary.get(section, {}).items():
            if isinstance(value, int | float):
                table.add_row(f"{section}.{key}", _fmt(float(value)))
    for key in ("gap", "travel_gap"):
        if key in summary and isinstance(summary[key], int | float):
            table.add_row(key, _fmt(float(summary[key]), digits=3))
    out.print(table)


# ----------------------------------------------------------------------------- sweep


@app.command()
def sweep(
    grid: Annotated[
        str | None,
        typer.Option("--grid", help="report (the report's 120 runs) or a YAML/JSON grid file."),
    ] = None,
    agents: Annotated[
        str | None, typer.Option("--agents", "-A", help="Comma list of A: 4,10.")
    ] = None,
    tasks: Annotated[
        str | None, typer.Option("--tasks", "-M", help="Comma list of M: 20,1000.")
    ] = None,
    lookahead: Annotated[
        str | None, typer.Option("--lookahead", "-K", help="Comma list of K: 1,5.")
    ] = None,
    queue: Annotated[
        str | None, typer.Option("--queue", "-N", help="Comma list of N: 0,2.")
    ] = None,
    preset: Annotated[str, typer.Option("--preset", help="report or fleetbid.")] = "report",
    seeds: Annotated[str, typer.Option("--seeds", help="Seeds of every run (vmap).")] = "0",
    episodes: Annotated[
        int | None, typer.Option("--episodes", "-E", help="Episodes per run (default: preset's).")
    ] = None,
    overrides: Annotated[
        list[str] | None, typer.Option("--set", help="Override a config field, FIELD=VALUE.")
    ] = None,
    out_dir: Annotated[Path, typer.Option("--out", help="Sweep folder.")] = Path("runs/sweep"),
    backend: Annotated[str, typer.Option("--backend", help="local or ray.")] = "local",
    address: Annotated[str, typer.Option("--address", help="Ray: auto or HOST:PORT.")] = "auto",
    workers: Annotated[int, typer.Option("--workers", help="Local worker processes.")] = 2,
    max_retries: Annotated[
        int, typer.Option("--max-retries", help="Retries of a run whose worker dies.")
    ] = 2,
    device: Annotated[str, typer.Option("--device", help="cpu, gpu or auto.")] = "cpu",
    merge: Annotated[
        bool,
        typer.Option(
            "--merge/--no-merge",
            help="Train the runs that differ only in N in one compiled program (faster).",
        ),
    ] = True,
    as_json: JsonFlag = False,
) -> None:
    """Train a grid of runs (SPEC §7), resumably, into DIR/runs/ and DIR/results.parquet."""
    from fleetbid.experiments import sweep as sw

    lists = {"agents": agents, "tasks": tasks, "lookahead": lookahead, "queue": queue}
    result = sw.command(
        grid=grid,
        lists=lists,
        preset=preset,
        seeds=seeds,
        episodes=episodes,
        overrides=overrides or [],
        out=out_dir,
        backend=backend,
        address=address,
        workers=workers,
        max_retries=max_retries,
        device=device,
        console=err,
        merge=merge,
    )
    failed = [r for r in result["runs"] if r["status"] != "done"]
    summary = {
        "sweep": str(out_dir),
        "runs": len(result["runs"]),
        "done": len(result["runs"]) - len(failed),
        "skipped": sum(bool(r["skipped"]) for r in result["runs"]),
        "failed": [{"run": r["name"], "error": r["error"]} for r in failed],
        "results": str(out_dir / sw.RESULTS_PARQUET),
        "rows": result["results"]["rows"],
    }
    if as_json:
        _print_json(summary)
    else:
        out.print(
            f"{summary['done']}/{summary['runs']} runs done ({summary['skipped']} skipped), "
            f"{len(failed)} failed; {summary['rows']} rows in {summary['results']} and .csv"
        )
    if failed:
        err.print(f"fleetbid sweep: {len(failed)} runs failed (see {out_dir / sw.SWEEP_FILE})")
        raise typer.Exit(1)


# ----------------------------------------------------------------------------- report


@app.command()
def report(
    runs_dir: Annotated[Path, typer.Argument(help="A fleetbid sweep folder (RUNS_DIR).")],
    out_dir: Annotated[
        Path | None, typer.Option("--out", help="Report folder (default RUNS_DIR/report).")
    ] = None,
    alpha: Annotated[
        float, typer.Option("--alpha", help="EMA smoothing factor α in (0, 1] (report Eq. 13).")
    ] = 0.05,
    compare: Annotated[
        bool,
        typer.Option(
            "--compare/--no-compare",
            help="Evaluate each run's policy against every dispatcher on held-out episodes.",
        ),
    ] = True,
    eval_episodes: Annotated[
        int, typer.Option("--eval-episodes", help="Held-out episodes per dispatcher and run.")
    ] = 20,
    eval_seed: Annotated[
        int, typer.Option("--eval-seed", help="Held-out seed (not a training seed).")
    ] = 1000,
    bound_episodes: Annotated[
        int, typer.Option("--bound-episodes", help="Offline reference on the first B (0 = off).")
    ] = 2,
    compare_runs: Annotated[
        str | None,
        typer.Option("--compare-runs", help="Compare only these runs (comma list, * patterns)."),
    ] = None,
    as_json: JsonFlag = False,
) -> None:
    """Figures (PNG, SVG), Table 11 and the held-out comparison of a sweep, and an index.html."""
    from fleetbid.experiments.report import ReportOptions, write_report

    opts = ReportOptions(
        alpha=alpha,
        compare=compare,
        eval_episodes=eval_episodes,
        eval_seed=eval_seed,
        bound_episodes=bound_episodes,
        compare_runs=compare_runs,
    )
    err.print(f"fleetbid report: {runs_dir} alpha={alpha} compare={compare}", highlight=False)
    with _progress() as progress:
        bar = progress.add_task("report", total=None)
        manifest = write_report(
            runs_dir,
            out_dir,
            opts,
            log=lambda m: err.print(m, highlight=False),
            on_phase=lambda name, total: progress.reset(bar, total=total, description=name),
            on_advance=lambda: progress.advance(bar),
        )
    if as_json:
        _print_json(manifest)
        return
    folder = out_dir if out_dir is not None else runs_dir / "report"
    files = sum(len(f["files"]) for f in manifest["figures"])
    out.print(
        f"{len(manifest['runs'])} runs, seeds {','.join(map(str, manifest['seeds']))}: "
        f"{files} figure files, tables {', '.join(manifest['tables'])}; "
        f"open {folder / 'index.html'}"
    )


# ----------------------------------------------------------------------------- render


@app.command()
def render(
    dispatcher: Annotated[
        str, typer.Option("--dispatcher", "-d", help="Classical dispatcher.")
    ] = "hungarian",
    agents: Agents = 4,
    tasks: Tasks = 20,
    lookahead: Lookahead = 5,
    queue: Queue = 0,
    width: Width = 10,
    height: Height = 10,
    load: Load = 0.8,
    max_steps: MaxSteps = None,
    scenario: Scenario = None,
    seed: Seed = 1,
    episode: Annotated[int, typer.Option("--episode", help="Episode index e.")] = 0,
    out_path: Annotated[
        Path, typer.Option("--out", help="GIF path; the final frame is written beside it as PNG.")
    ] = Path("out/episode.gif"),
    fps: Annotated[int, typer.Option("--fps", help="Frames per second of the GIF.")] = 4,
) -> None:
    """Write an animated GIF (and the final frame as PNG) of one episode."""
    from fleetbid.experiments.evaluate import parse_dispatchers
    from fleetbid.sim.generator import generate, scenario_config
    from fleetbid.sim.viewer import render_episode

    (name,) = parse_dispatchers(dispatcher) if "," not in dispatcher else (None,)
    if name is None:
        raise ConfigError("--dispatcher", "render takes one dispatcher")
    if fps < 1:
        raise ConfigError("--fps", f"must be >= 1, got {fps}")
    if episode < 0:
        raise ConfigError("--episode", f"must be >= 0, got {episode}")
    cfg = _config(agents, tasks, lookahead, queue, width, height, load, max_steps)
    inst = _scenario(scenario)
    if inst is None:
        inst = generate(cfg, seed, episode)
    else:
        cfg = scenario_config(inst, lookahead, queue, max_steps)
    if out_path.suffix.lower() != ".gif":
        raise ConfigError("--out", f"expected a .gif path, got {out_path}")
    err.print(
        f"fleetbid render: scenario={inst.name} dispatcher={name} seed={seed} episode={episode}",
        highlight=False,
    )
    info = render_episode(
        inst,
        cfg.lookahead,
        cfg.queue,
        cfg.horizon,
        name,
        seed,
        out_path,
        out_path.with_suffix(".png"),
        fps=fps,
        episode=episode,
    )
    out.print(f"gif: {info['gif']}  png: {info['png']}  frames: {info['frames']}")


# ----------------------------------------------------------------------------- serve, robot, demo

DbUrl = Annotated[
    str | None,
    typer.Option(
        "--db",
        envvar="FLEETBID_DB",
        help="Database URL: sqlite:///file.db (default), mysql://…, postgresql://….",
    ),
]
Host = Annotated[str, typer.Option("--host", help="Address of the API and the brokers.")]
Port = Annotated[int, typer.Option("--port", help="REST API port.")]
Dispatcher = Annotated[
    str,
    typer.Option(
        "--dispatcher", "-d", help="Server-side bids for robots that cannot bid (a SPEC §5 rule)."
    ),
]
PolicyDir = Annotated[
    Path | None,
    typer.Option("--policy", help="Exported DQN policy folder (policy.json + policy.npz)."),
]
RunsDir = Annotated[
    Path | None,
    typer.Option(
        "--runs", help="Folder of training runs (fleetbid train --out) for the dashboard."
    ),
]
Tick = Annotated[float, typer.Option("--tick", help="Seconds between auction rounds.")]
BidWindow = Annotated[float, typer.Option("--bid-window", help="Seconds a round waits for bids.")]
HeartbeatTimeout = Annotated[
    float, typer.Option("--heartbeat-timeout", help="Silence [s] after which a robot is offline.")
]
MapFile = Annotated[
    Path | None,
    typer.Option("--map", help="Map JSON (grid, cell_size, stations); default 10 x 10."),
]
StepSeconds = Annotated[
    float | None,
    typer.Option("--step-seconds", help="Seconds per clock step (default cell size / speed)."),
]
CommandPort = Annotated[
    int, typer.Option("--command-port", help="Command broker port (robots connect here).")
]
TaskPort = Annotated[int, typer.Option("--task-port", help="Task broker port (announcements).")]
BiddingPort = Annotated[int, typer.Option("--bidding-port", help="Bidding broker port (bids).")]
Speed = Annotated[float, typer.Option("--speed", help="Robot speed [m/s] (TurtleBot3: 0.26).")]
Mqtt = Annotated[
    str | None,
    typer.Option("--mqtt", help="VDA 5050 master control: MQTT broker mqtt://HOST:PORT."),
]
MqttUser = Annotated[str | None, typer.Option("--mqtt-user", help="MQTT user name.")]
MqttPassword = Annotated[
    str | None,
    typer.Option("--mqtt-password", envvar="FLEETBID_MQTT_PASSWORD", help="MQTT password."),
]
MqttTls = Annotated[bool, typer.Option("--mqtt-tls", help="Connect to the broker over TLS.")]
VdaInterface = Annotated[
    str, typer.Option("--vda5050-interface", help="VDA 5050 interfaceName of the topics.")
]
VdaStateTimeout = Annotated[
    float,
    typer.Option(
        "--vda5050-state-timeout", help="State silence [s] after which a vehicle is not used."
    ),
]
VdaAbility = Annotated[
    int, typer.Option("--vda5050-ability", help="Ability level of VDA 5050 vehicles (0-2).")
]
MqttCa = Annotated[
    Path | None,
    typer.Option("--mqtt-ca", help="CA certificate(s) of the MQTT broker's TLS (default: system)."),
]
AuthMode = Annotated[
    str,
    typer.Option("--auth", help="off (default, loopback only) or tokens (fleetbid token create)."),
]
Insecure = Annotated[
    bool, typer.Option("--insecure", help="Allow a non-loopback --host with --auth off.")
]
SslKeyfile = Annotated[
    Path | None, typer.Option("--ssl-keyfile", help="TLS private key: serve the API over HTTPS.")
]
SslCertfile = Annotated[
    Path | None, typer.Option("--ssl-certfile", help="TLS certificate chain of the API.")
]
TaskRate = Annotated[
    float,
    typer.Option("--task-rate", help="Task creations per second per token/client (0 = no limit)."),
]
TaskBurst = Annotated[int, typer.Option("--task-burst", help="Burst of --task-rate.")]
ConfigFile = Annotated[
    Path | None,
    typer.Option(
        "--config",
        envvar="FLEETBID_CONFIG",
        help="Settings file of FLEETBID_NAME=value lines (secrets: FLEETBID_TOKEN_PEPPER, …).",
    ),
]

SETTINGS_FLAGS = {
    "db": "--db",
    "host": "--host",
    "port": "--port",
    "lookahead": "--lookahead",
    "queue": "--queue",
    "dispatcher": "--dispatcher",
    "policy": "--policy",
    "tick_s": "--tick",
    "bid_window_s": "--bid-window",
    "heartbeat_timeout_s": "--heartbeat-timeout",
    "map": "--map",
    "step_s": "--step-seconds",
    "speed": "--speed",
    "command_port": "--command-port",
    "task_port": "--task-port",
    "bidding_port": "--bidding-port",
    "mqtt": "--mqtt",
    "vda5050_interface": "--vda5050-interface",
    "vda5050_state_timeout_s": "--vda5050-state-timeout",
    "vda5050_ability": "--vda5050-ability",
    "mqtt_ca": "--mqtt-ca",
    "auth": "--auth",
    "insecure": "--insecure",
    "ssl_keyfile": "--ssl-keyfile",
    "ssl_certfile": "--ssl-certfile",
    "task_rate": "--task-rate",
    "task_burst": "--task-burst",
    "token_pepper": "FLEETBID_TOKEN_PEPPER",
}


#: ``serve``/``demo`` parameter name → settings field (the options both commands share).
SERVER_OPTIONS = {
    "db": "db",
    "host": "host",
    "port": "port",
    "lookahead": "lookahead",
    "queue": "queue",
    "dispatcher": "dispatcher",
    "policy": "policy",
    "tick": "tick_s",
    "bid_window": "bid_window_s",
    "heartbeat_timeout": "heartbeat_timeout_s",
    "map_file": "map",
    "speed": "speed",
    "step_seconds": "step_s",
    "command_port": "command_port",
    "task_port": "task_port",
    "bidding_port": "bidding_port",
    "runs": "runs",
    "mqtt": "mqtt",
    "mqtt_user": "mqtt_user",
    "mqtt_password": "mqtt_password",
    "mqtt_tls": "mqtt_tls",
    "vda5050_interface": "vda5050_interface",
    "vda5050_state_timeout": "vda5050_state_timeout_s",
    "vda5050_ability": "vda5050_ability",
    "mqtt_ca": "mqtt_ca",
    "auth": "auth",
    "insecure": "insecure",
    "ssl_keyfile": "ssl_keyfile",
    "ssl_certfile": "ssl_certfile",
    "task_rate": "task_rate",
    "task_burst": "task_burst",
    "config": "_env_file",  # pydantic-settings' dotenv file: below the environment
}


def _server_options(params: dict[str, Any]) -> dict[str, Any]:
    """The settings values of a ``serve``/``demo`` call, from its parameters."""
    return {field: params[name] for name, field in SERVER_OPTIONS.items()}


def _settings(**values: Any) -> Any:
    from pydantic import ValidationError

    from fleetbid.service.settings import Settings

    values = {k: v for k, v in values.items() if v is not None}
    config = values.get("_env_file")
    if config is not None and not Path(config).is_file():
        raise ConfigError("--config", f"no such file {str(config)!r}")
    try:
        return Settings(**values)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = str(first["loc"][0]) if first["loc"] else ""
        msg = str(first["msg"]).removeprefix("Value error, ")
        if not field and ":" in msg:
            field, msg = (part.strip() for part in msg.split(":", 1))
        raise ConfigError(SETTINGS_FLAGS.get(field, field or "settings"), msg) from None


@app.command()
def serve(
    db: DbUrl = None,
    host: Host = "127.0.0.1",
    port: Port = 8000,
    lookahead: Lookahead = 5,
    queue: Queue = 0,
    dispatcher: Dispatcher = "hungarian",
    policy: PolicyDir = None,
    tick: Tick = 0.5,
    bid_window: BidWindow = 0.2,
    heartbeat_timeout: HeartbeatTimeout = 5.0,
    map_file: MapFile = None,
    speed: Speed = 0.26,
    step_seconds: StepSeconds = None,
    command_port: CommandPort = 5555,
    task_port: TaskPort = 5556,
    bidding_port: BiddingPort = 5557,
    runs: RunsDir = None,
    mqtt: Mqtt = None,
    mqtt_user: MqttUser = None,
    mqtt_password: MqttPassword = None,
    mqtt_tls: MqttTls = False,
    vda5050_interface: VdaInterface = "uagv",
    vda5050_state_timeout: VdaStateTimeout = 35.0,
    vda5050_ability: VdaAbility = 0,
    mqtt_ca: MqttCa = None,
    auth: AuthMode = "off",
    insecure: Insecure = False,
    ssl_keyfile: SslKeyfile = None,
    ssl_certfile: SslCertfile = None,
    task_rate: TaskRate = 0.0,
    task_burst: TaskBurst = 20,
    config: ConfigFile = None,
) -> None:
    """Run the fleet-manager server: REST API, auctioneer, ZeroMQ brokers, database."""
    from fleetbid.service.fleet import Fleet
    from fleetbid.service.server import serve as run_server

    settings = _settings(**_server_options(locals()))
    from fleetbid.service.db.session import normalize_url

    normalize_url(settings.db)  # a bad --db or --policy fails here, with one line
    Fleet._bidder(settings)
    if settings.mqtt:
        from fleetbid.contracts.mqtt import parse_mqtt_url

        parse_mqtt_url(settings.mqtt)  # and a bad --mqtt
    web = f"{'https' if settings.ssl_certfile else 'http'}://{host}:{port}"
    err.print(
        f"fleetbid serve: dashboard {web}/  API {web}/api "
        "(OpenAPI /docs), "
        f"command broker tcp://{host}:{command_port}, K={lookahead} N={queue}, "
        f"auth {settings.auth}",
        highlight=False,
    )
    run_server(settings)


token_app = typer.Typer(
    help="API and robot tokens (--auth tokens): create (printed once), list, revoke.",
    no_args_is_help=True,
)
app.add_typer(token_app, name="token")


def _token_db(db: str | None, config: Path | None) -> Any:
    """Settings (database, pepper) and a migrated engine for the token commands."""
    from fleetbid.service.db.session import make_engine, normalize_url, upgrade

    settings = _settings(db=db, _env_file=config)
    normalize_url(settings.db)
    engine = make_engine(settings.db)
    try:
        upgrade(engine)
    except Exception as exc:
        engine.dispose()
        raise ConfigError("--db", f"cannot use the database ({str(exc).splitlines()[0]})") from None
    return settings, engine


@token_app.command("create")
def token_create(
    role: Annotated[str, typer.Option("--role", help="viewer, operator, admin or robot.")],
    name: Annotated[str, typer.Option("--name", help="A label (default: the role).")] = "",
    robot_id: Annotated[
        str | None, typer.Option("--robot", help="The robot id of a robot token.")
    ] = None,
    db: DbUrl = None,
    config: ConfigFile = None,
) -> None:
    """Issue a token and print it (only now: the database keeps its hash)."""
    import time

    from sqlalchemy.orm import Session

    from fleetbid.service.auth import create_token
    from fleetbid.service.settings import secret

    settings, engine = _token_db(db, config)
    try:
        with Session(engine) as s:
            try:
                row, token = create_token(
                    s, role, name, robot_id, secret(settings.token_pepper), time.time()
                )
            except ValueError as exc:
                field, _, msg = str(exc).partition(": ")
                raise ConfigError(f"--{field}", msg) from None
            s.commit()
            err.print(
                f"fleetbid token: created token {row.id} ({row.role}"
                + (f" of robot {row.robot_id}" if row.robot_id else "")
                + "); it is shown only this once:",
                highlight=False,
            )
    finally:
        engine.dispose()
    sys.stdout.write(token + "\n")


@token_app.command("list")
def token_list(db: DbUrl = None, config: ConfigFile = None, as_json: JsonFlag = False) -> None:
    """The tokens: id, name, role, robot, first characters, created, revoked."""
    from datetime import UTC, datetime

    from sqlalchemy.orm import Session

    from fleetbid.service.auth import list_tokens

    def iso(ts: float | None) -> str | None:
        return None if ts is None else datetime.fromtimestamp(ts, tz=UTC).isoformat()

    _, engine = _token_db(db, config)
    try:
        with Session(engine) as s:
            rows = [
                {
                    "id": r.id,
                    "name": r.name,
                    "role": r.role,
                    "robot": r.robot_id,
                    "hint": r.hint + "…",
                    "created": iso(r.created_at),
                    "revoked": iso(r.revoked_at),
                }
                for r in list_tokens(s)
            ]
    finally:
        engine.dispose()
    if as_json:
        _print_json({"tokens": rows})
        return
    table = Table(title="tokens")
    for col in ("id", "name", "role", "robot", "hint", "created", "revoked"):
        table.add_column(col)
    for r in rows:
        table.add_row(
            *[str(r[c] or "") for c in ("id", "name", "role", "robot", "hint")],
            str(r["created"]),
            str(r["revoked"] or ""),
        )
    out.print(table)


@token_app.command("revoke")
def token_revoke(
    token_id: Annotated[int, typer.Argument(help="The token's id (fleetbid token list).")],
    db: DbUrl = None,
    config: ConfigFile = None,
) -> None:
    """Revoke a token: the API refuses it at once, the brokers within 5 s."""
    import time

    from sqlalchemy.orm import Session

    from fleetbid.service.auth import revoke_token

    if not 1 <= token_id < 2**31:
        raise ConfigError("TOKEN_ID", f"no token {token_id}")
    _, engine = _token_db(db, config)
    try:
        with Session(engine) as s:
            row = revoke_token(s, token_id, time.time())
            if row is None:
                raise ConfigError("TOKEN_ID", f"no token {token_id}")
            s.commit()
            err.print(f"fleetbid token: revoked token {row.id} ({row.name})", highlight=False)
    finally:
        engine.dispose()


@app.command()
def robot(
    robot_id: Annotated[str, typer.Option("--id", help="Robot id (unique in the fleet).")],
    server: Annotated[
        str, typer.Option("--server", help="The server's Command broker, tcp://HOST[:PORT].")
    ] = "tcp://127.0.0.1:5555",
    name: Annotated[str, typer.Option("--name", help="Display name.")] = "",
    ability: Annotated[int, typer.Option("--ability", help="Ability level 0, 1 or 2.")] = 0,
    position: Annotated[
        str, typer.Option("--position", help="Start cell X,Y of the simulated robot.")
    ] = "0,0",
    policy: PolicyDir = None,
    bidder: Annotated[
        str, typer.Option("--bidder", help="Bid rule when no --policy (a SPEC §5 name).")
    ] = "auction",
    server_bids: Annotated[
        bool, typer.Option("--server-bids", help="Do not bid on board; the server bids for it.")
    ] = False,
    driver: Annotated[str, typer.Option("--driver", help="Motion backend (sim).")] = "sim",
    speed: Speed = 0.26,
    cell_size: Annotated[float, typer.Option("--cell-size", help="Cell size [m].")] = 1.0,
    heartbeat: Annotated[float, typer.Option("--heartbeat", help="Heartbeat period [s].")] = 1.0,
    seed: Seed = 0,
    token_file: Annotated[
        Path | None,
        typer.Option(
            "--token-file",
            help="File holding the robot's token (else env FLEETBID_ROBOT_TOKEN); --auth tokens.",
        ),
    ] = None,
) -> None:
    """Run one robot agent: Controller, Receiver, Bid Generator and Driver."""
    import os

    from fleetbid.robot.controller import RobotConfig, run_robot

    token = os.environ.get("FLEETBID_ROBOT_TOKEN") or None
    if token_file is not None:
        try:
            token = token_file.read_text().strip()
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError("--token-file", f"cannot read {token_file} ({exc})") from None
        if not token:
            raise ConfigError("--token-file", f"{token_file} is empty")

    try:
        px, py = (float(v) for v in position.split(","))
    except ValueError:
        raise ConfigError("--position", f"expected X,Y, got {position!r}") from None
    cfg = RobotConfig(
        id=robot_id,
        server=server,
        name=name,
        ability=ability,
        position=(px, py),
        policy=policy,
        bidder=bidder,
        server_bids=server_bids,
        driver=driver,
        speed=speed,
        cell_size=cell_size,
        heartbeat_s=heartbeat,
        seed=seed,
        token=token,
    )
    from fleetbid.core.bidders import load_bidder

    load_bidder(cfg.bidder, cfg.policy)  # a bad --policy or --bidder fails here, with one line
    err.print(f"fleetbid robot: {robot_id} -> {cfg.server} (seed {seed})", highlight=False)
    run_robot(cfg)


@app.command()
def demo(
    robots: Annotated[int, typer.Option("--robots", help="Simulated robot agents.")] = 4,
    tasks_per_minute: Annotated[
        float | None,
        typer.Option(
            "--tasks-per-minute", help="Task arrivals (default: SPEC §2 load 0.8; 0 = off)."
        ),
    ] = None,
    seed: Seed = 1,
    db: DbUrl = None,
    host: Host = "127.0.0.1",
    port: Port = 8000,
    lookahead: Lookahead = 5,
    queue: Queue = 0,
    dispatcher: Dispatcher = "hungarian",
    policy: PolicyDir = None,
    tick: Tick = 0.5,
    bid_window: BidWindow = 0.2,
    heartbeat_timeout: HeartbeatTimeout = 5.0,
    map_file: MapFile = None,
    speed: Speed = 0.26,
    step_seconds: StepSeconds = None,
    command_port: CommandPort = 5555,
    task_port: TaskPort = 5556,
    bidding_port: BiddingPort = 5557,
    runs: RunsDir = None,
    vda5050: Annotated[
        int,
        typer.Option("--vda5050", help="Simulated VDA 5050 vehicles (needs --mqtt or a broker)."),
    ] = 0,
    mqtt: Mqtt = None,
    mqtt_user: MqttUser = None,
    mqtt_password: MqttPassword = None,
    mqtt_tls: MqttTls = False,
    vda5050_interface: VdaInterface = "uagv",
    vda5050_state_timeout: VdaStateTimeout = 35.0,
    vda5050_ability: VdaAbility = 0,
    mqtt_ca: MqttCa = None,
    auth: AuthMode = "off",
    insecure: Insecure = False,
    ssl_keyfile: SslKeyfile = None,
    ssl_certfile: SslCertfile = None,
    task_rate: TaskRate = 0.0,
    task_burst: TaskBurst = 20,
    config: ConfigFile = None,
) -> None:
    """Server on SQLite + N robot agents + a SPEC §2 task generator, with a live metrics line."""
    import tempfile

    from fleetbid.service.demo import run_demo

    if db is None:
        db = f"sqlite:///{Path(tempfile.mkdtemp(prefix='fleetbid-demo-')) / 'fleetbid.db'}"
    options = _server_options(locals())
    options["mqtt"] = mqtt or ("mqtt://127.0.0.1:1883" if vda5050 else None)
    settings = _settings(**options)
    run_demo(settings, robots, tasks_per_minute, seed, speed, vda5050=vda5050)


@app.command("vda5050-sim")
def vda5050_sim(
    serial: Annotated[str, typer.Option("--serial", help="serialNumber of the vehicle.")],
    manufacturer: Annotated[
        str, typer.Option("--manufacturer", help="manufacturer of the vehicle.")
    ] = "fleetbid",
    mqtt: Annotated[
        str, typer.Option("--mqtt", help="MQTT broker mqtt://HOST:PORT.")
    ] = "mqtt://127.0.0.1:1883",
    mqtt_user: MqttUser = None,
    mqtt_password: MqttPassword = None,
    mqtt_tls: MqttTls = False,
    interface: Annotated[
        str, typer.Option("--interface", help="VDA 5050 interfaceName of the topics.")
    ] = "uagv",
    map_file: MapFile = None,
    position: Annotated[str, typer.Option("--position", help="Start cell X,Y.")] = "0,0",
    speed: Annotated[float, typer.Option("--speed", help="Speed [m/s].")] = 1.0,
    action_seconds: Annotated[
        float, typer.Option("--action-seconds", help="Duration of pick and drop [s].")
    ] = 1.0,
    state_interval: Annotated[
        float, typer.Option("--state-interval", help="Seconds between periodic states.")
    ] = 1.0,
    visualization_interval: Annotated[
        float, typer.Option("--visualization-interval", help="Seconds between visualizations.")
    ] = 1.0,
    count: Annotated[
        int, typer.Option("--count", help="Vehicles in this process (serials S-1 … S-N).")
    ] = 1,
    fail_action: Annotated[
        str | None, typer.Option("--fail-action", help="Fault: the first pick/drop/any fails.")
    ] = None,
    fatal_after: Annotated[
        float | None, typer.Option("--fatal-after", help="Fault: a FATAL error after S seconds.")
    ] = None,
    disconnect_after: Annotated[
        float | None,
        typer.Option("--disconnect-after", help="Fault: drop the connection after S seconds."),
    ] = None,
    reconnect_after: Annotated[
        float | None,
        typer.Option("--reconnect-after", help="With --disconnect-after: reconnect after S s."),
    ] = None,
) -> None:
    """A simulated VDA 5050 vehicle (or --count of them) that follows released orders."""
    import logging

    from fleetbid.contracts.mqtt import parse_mqtt_url
    from fleetbid.robot.vda5050_sim import SimConfig, run_sim

    parse_mqtt_url(mqtt)
    try:
        px, py = (int(v) for v in position.split(","))
    except ValueError:
        raise ConfigError("--position", f"expected X,Y cells, got {position!r}") from None
    if fail_action not in (None, "pick", "drop", "any"):
        raise ConfigError("--fail-action", f"expected pick, drop or any, got {fail_action!r}")
    if count < 1:
        raise ConfigError("--count", f"must be >= 1, got {count}")
    for flag, value in (("--speed", speed), ("--state-interval", state_interval)):
        if value <= 0:
            raise ConfigError(flag, f"must be > 0, got {value}")
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s %(message)s")
    cfg = SimConfig(
        serial=serial,
        manufacturer=manufacturer,
        mqtt=mqtt,
        user=mqtt_user,
        password=mqtt_password,
        tls=mqtt_tls,
        interface=interface,
        map=map_file,
        position=(px, py),
        speed=speed,
        action_s=action_seconds,
        state_s=state_interval,
        visualization_s=visualization_interval,
        count=count,
        fail_action=fail_action,
        fatal_after=fatal_after,
        disconnect_after=disconnect_after,
        reconnect_after=reconnect_after,
    )
    from fleetbid.robot.vda5050_sim import make_vehicles

    make_vehicles(cfg)  # a bad --map or --position fails here, with one line
    err.print(
        f"fleetbid vda5050-sim: {manufacturer}/{serial} x{count} -> {mqtt} "
        f"({interface}/v2/{manufacturer}/{serial}/…)",
        highlight=False,
    )
    run_sim(cfg)


# ----------------------------------------------------------------------------- entry point


@app.command()
def loadtest(
    url: Annotated[str, typer.Option("--url", help="The server's REST API.")] = (
        "http://127.0.0.1:8000"
    ),
    server: Annotated[
        str | None, typer.Option("--server", help="Command broker (default: from /api/health).")
    ] = None,
    robots: Annotated[int, typer.Option("--robots", help="Simulated robots (one process).")] = 100,
    rate: Annotated[float, typer.Option("--tasks-per-second", help="Tasks posted per s.")] = 10.0,
    duration: Annotated[float, typer.Option("--duration", help="Seconds of load.")] = 30.0,
    hz: Annotated[float, typer.Option("--hz", help="State reports per robot per s.")] = 1.0,
    cell_s: Annotated[float, typer.Option("--cell-seconds", help="Simulated s per cell.")] = 0.25,
    bidders: Annotated[str, typer.Option("--bidders", help="robot (on board) or server.")] = (
        "robot"
    ),
    drain: Annotated[float, typer.Option("--drain", help="Seconds to finish held tasks.")] = 60.0,
    db: Annotated[
        str | None, typer.Option("--db", help="The server's database: check the invariants.")
    ] = None,
    token: Annotated[str | None, typer.Option("--token", help="API token, if needed.")] = None,
    seed: Seed = 0,
    as_json: JsonFlag = False,
) -> None:
    """Drive a running server with N simulated robots and a task stream; report the figures."""
    from fleetbid.service.loadtest import LoadConfig, render, run

    cfg = LoadConfig(
        url, server, robots, rate, duration, hz, cell_s, bidders, drain, db, token, seed
    )
    result = run(cfg, log=lambda line: err.print(line, highlight=False))
    out.print(render(result))
    if as_json:
        _print_json(result)
    if not result["ok"]:
        raise typer.Exit(1)


def _is_usage_error(exc: BaseException) -> bool:
    # Click's UsageError (Typer < 0.20) or Typer's vendored one, without a private import.
    return any(c.__name__ == "UsageError" for c in type(exc).__mro__)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; map bad input to exit 2 with one line and internal failures to exit 1."""
    args = sys.argv[1:] if argv is None else argv
    try:
        result = app(args=args, prog_name="fleetbid", standalone_mode=False)
        if result == 130:  # Typer turns Ctrl-C into Exit(130) and returns its code here
            sys.stderr.write("fleetbid: interrupted\n")
            return 130
        if isinstance(result, int) and not isinstance(result, bool) and result:
            return result  # a command's typer.Exit(code), returned here in this mode
    except typer.Exit as exc:
        return int(exc.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        sys.stderr.write("fleetbid: interrupted\n")
        return 130
    except ConfigError as exc:
        sys.stderr.write(f"fleetbid: error: {exc}\n")
        return 2
    except Exception as exc:
        if _is_usage_error(exc):
            if type(exc).__name__ == "NoArgsIsHelpError":
                ctx = getattr(exc, "ctx", None)
                sys.stdout.write((ctx.get_help() if ctx else "") + "\n")
                return 0
            ctx = getattr(exc, "ctx", None)
            name = getattr(ctx, "command_path", None) or "fleetbid"
            message = " ".join(str(exc.format_message()).split())  # type: ignore[attr-defined]
            sys.stderr.write(f"{name}: error: {message}\n")
            return 2
        traceback.print_exc()
        sys.stderr.write(f"fleetbid: internal error: {exc}\n")
        return 1
    return 0


def entry() -> None:
    sys.exit(main())
