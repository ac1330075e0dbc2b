"""The research commands over the simulator: ``evaluate``, ``bound``, ``report``, ``render``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from fleetbid.cli.common import (
    ENV,
    TABLE_METRICS,
    Agents,
    Height,
    JsonFlag,
    LayoutOpt,
    Load,
    Lookahead,
    MaxSteps,
    Queue,
    Scenario,
    Seed,
    Tasks,
    TrafficOpt,
    Width,
    env_config,
    err,
    fmt,
    load_scenario,
    out,
    print_json,
    progress_bar,
    warn_scenario_overrides,
)
from fleetbid.contracts.errors import ConfigError

#: The dispatchers that draw random numbers: only they differ between episodes of a scenario.
STOCHASTIC = frozenset({"random"})


def evaluate(
    ctx: typer.Context,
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
    agents: Agents = ENV.num_agents,
    tasks: Tasks = ENV.num_tasks,
    lookahead: Lookahead = ENV.lookahead,
    queue: Queue = ENV.queue,
    width: Width = ENV.width,
    height: Height = ENV.height,
    layout: LayoutOpt = None,
    traffic: TrafficOpt = False,
    load: Load = ENV.load,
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
    cfg = env_config(
        agents, tasks, lookahead, queue, width, height, load, max_steps, layout, traffic
    )
    if bound_episodes < 0:
        raise ConfigError("--bound-episodes", f"must be >= 0, got {bound_episodes}")
    if bound_time_limit <= 0:
        raise ConfigError("--bound-time-limit", f"must be > 0, got {bound_time_limit}")
    try:
        setup = make_setup(cfg, episodes, seed, load_scenario(scenario))
    except ConfigError as exc:
        flag = {"episodes": "--episodes", "traffic": "--traffic"}.get(exc.field, exc.field)
        raise ConfigError(flag, exc.reason) from None
    if scenario is not None:
        warn_scenario_overrides(ctx)
        fixed = [n for n in names if n not in STOCHASTIC]
        if episodes > 1 and fixed:
            err.print(
                f"fleetbid evaluate: note: {setup.name} is one fixed episode and "
                f"{', '.join(fixed)} {'decides' if len(fixed) == 1 else 'decide'} "
                f"deterministically: each of the {episodes} episodes repeats the first "
                "(± 0.00), so --episodes 1 is enough",
                highlight=False,
            )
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
    with progress_bar() as progress:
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
        print_json(obj)
        return

    table = Table(title=f"{setup.name} — {episodes} episodes, seed {seed}, mean ± 95% CI")
    table.add_column("dispatcher", style="bold")
    shown = list(TABLE_METRICS)
    if per and "conflicts" in per[0]["metrics"]:  # traffic on: SPEC §10's two metrics
        shown += [("wait_steps_mean", "traffic waits"), ("conflicts", "conflicts")]
    for _key, label in shown:
        table.add_column(label, justify="right")
    table.add_column("truncated", justify="right")
    for r in per:
        table.add_row(
            r["dispatcher"],
            *[fmt(r["metrics"][k], r["ci95"][k]) for k, _ in shown],
            fmt(r["metrics"]["truncated"]),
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
                name, fmt(m["norm_distance"]), "", fmt(m["leadtime_mean"]), fmt(m["late_rate"])
            )
        up, lo = offline["upper"], offline["lower"]
        ot.add_row(
            "offline solver (upper bound)",
            fmt(up["norm_distance"]),
            fmt(up["travel"], digits=1),
            fmt(up["leadtime_mean"]),
            fmt(up["late_rate"]),
        )
        ot.add_row("lower bound", fmt(lo["norm_distance"]), fmt(lo["travel"], digits=1), "", "")
        out.print(ot)
    from fleetbid.experiments.report_tables import comparison_notes

    notes = comparison_notes(offline=offline is not None, dqn="dqn" in names)
    out.print("\n".join(f"note: {n}" for n in notes), highlight=False)
    if plot is not None:
        out.print(f"figure: {plot}")
    if save is not None:
        out.print(f"results: {save}")


# ----------------------------------------------------------------------------- bound


def bound(
    ctx: typer.Context,
    agents: Agents = ENV.num_agents,
    tasks: Tasks = ENV.num_tasks,
    width: Width = ENV.width,
    height: Height = ENV.height,
    layout: LayoutOpt = None,
    load: Load = ENV.load,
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
    cfg = env_config(agents, tasks, 1, 0, width, height, load, None, layout)
    floor = cfg.floor
    cfg = cfg.with_(
        name=f"{agents}A{tasks}T" if floor is None else f"{floor.map_id}_{agents}A{tasks}T"
    )
    inst = load_scenario(scenario)
    if inst is None:
        inst = generate(cfg, seed, episode)
    else:  # the seed and the episode only pick a generated episode
        warn_scenario_overrides(
            ctx, ("agents", "tasks", "width", "height", "layout", "load", "seed", "episode")
        )
    err.print(
        f"fleetbid bound: scenario={inst.name} seed={seed} episode={episode} "
        f"time_limit={time_limit}s",
        highlight=False,
    )
    summary = bound_summary(inst, time_limit)
    obj = {"scenario": inst.name, "seed": seed, "episode": episode, **summary}
    if as_json:
        print_json(json.loads(json.dumps(obj, default=float)))
        return
    table = Table(title=f"Offline reference — {inst.name}, seed {seed}, episode {episode}")
    table.add_column("")
    table.add_column("value", justify="right")
    for section in ("upper", "lower"):
        for key, value in summary.get(section, {}).items():
            if isinstance(value, int | float):
                table.add_row(f"{section}.{key}", fmt(float(value)))
    for key in ("gap", "travel_gap"):
        if key in summary and isinstance(summary[key], int | float):
            table.add_row(key, fmt(float(summary[key]), digits=3))
    out.print(table)


# ----------------------------------------------------------------------------- mapd


def mapd(
    agents: Annotated[int, typer.Option("--agents", "-A", help="Robots.")] = 50,
    tasks: Annotated[int, typer.Option("--tasks", "-M", help="Tasks of the stream.")] = 500,
    task_frequency: Annotated[
        float,
        typer.Option(
            "--task-frequency", help="Tasks appearing per step (below 1: one with that chance)."
        ),
    ] = 1.0,
    dispatcher: Annotated[
        str, typer.Option("--dispatcher", "-d", help="random, fifo, greedy, hungarian, auction.")
    ] = "hungarian",
    lookahead: Annotated[int, typer.Option("--lookahead", "-K", help="Look-ahead K.")] = 50,
    queue: Queue = 0,
    layout: Annotated[
        str, typer.Option("--layout", help="The floor (default the MAPD warehouse).")
    ] = "mapd-warehouse",
    seeds: Annotated[int, typer.Option("--seeds", help="Seeds 0 … S-1, one episode each.")] = 10,
    max_steps: Annotated[int, typer.Option("--max-steps", help="Truncation step.")] = 3000,
    as_json: JsonFlag = False,
) -> None:
    """The MAPD benchmark of the PIBT paper with traffic on: service time, throughput,
    makespan and planning time per step (docs/traffic.md)."""
    from fleetbid.core.floor import floor_of
    from fleetbid.core.layout import LayoutError
    from fleetbid.experiments.evaluate import parse_dispatchers
    from fleetbid.experiments.mapd import MapdSetup, run_mapd

    (name,) = parse_dispatchers(dispatcher) if "," not in dispatcher else (None,)
    if name is None or name == "dqn":
        raise ConfigError("--dispatcher", "mapd takes one classical dispatcher")
    checks = [
        ("--agents", agents >= 1, f"must be >= 1, got {agents}"),
        ("--tasks", tasks >= 1, f"must be >= 1, got {tasks}"),
        ("--task-frequency", task_frequency > 0, f"must be > 0, got {task_frequency}"),
        ("--lookahead", lookahead >= 1, f"K must be >= 1, got {lookahead}"),
        ("--queue", queue >= 0, f"N must be >= 0, got {queue}"),
        ("--seeds", seeds >= 1, f"must be >= 1, got {seeds}"),
        ("--max-steps", max_steps >= 1, f"must be >= 1, got {max_steps}"),
    ]
    for flag, ok, reason in checks:
        if not ok:
            raise ConfigError(flag, reason)
    try:
        floor = floor_of(layout)
    except LayoutError as exc:
        raise ConfigError(f"--layout: {exc.field}", exc.reason) from None
    if agents > floor.num_nodes:
        raise ConfigError(
            "--agents",
            f"{agents} robots do not fit on the {floor.num_nodes} nodes of {layout!r} "
            "(with traffic on each node holds one robot)",
        )
    err.print(
        f"fleetbid mapd: layout={layout} agents={agents} tasks={tasks} "
        f"task_frequency={task_frequency} dispatcher={name} K={lookahead} N={queue} "
        f"seeds=0..{seeds - 1} max_steps={max_steps}",
        highlight=False,
    )
    runs = []
    for seed in range(seeds):
        setup = MapdSetup(
            floor,
            agents=agents,
            tasks=tasks,
            task_frequency=task_frequency,
            dispatcher=name,
            lookahead=lookahead,
            queue=queue,
            max_steps=max_steps,
            seed=seed,
        )
        try:
            runs.append(run_mapd(setup))
        except ConfigError as exc:
            raise ConfigError(f"--{exc.field.replace('_', '-')}", exc.reason) from None
    service = [r["service_time"] for r in runs]
    obj = {
        "runs": runs,
        "service_time_mean": float(sum(service) / len(service)),
        "completed_all": all(r["completed"] == tasks for r in runs),
        "conflicts": sum(r["conflicts"] for r in runs),
    }
    if as_json:
        print_json(json.loads(json.dumps(obj, default=float)))
        return
    table = Table(title=f"MAPD on {layout}: {agents} robots, {tasks} tasks, {name}")
    for col in ("seed", "service", "throughput/1k", "makespan", "done", "conflicts", "plan p99 ms"):
        table.add_column(col, justify="right")
    for r in runs:
        table.add_row(
            str(r["config"]["seed"]),
            fmt(r["service_time"]),
            fmt(r["throughput"]),
            fmt(float(r["makespan"]), digits=0),
            str(r["completed"]),
            str(r["conflicts"]),
            fmt(r["plan_ms"]["p99"]),
        )
    out.print(table)
    out.print(f"mean service time {obj['service_time_mean']:.2f} steps over {seeds} seeds")


# ----------------------------------------------------------------------------- report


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
        int, typer.Option("--eval-seed", min=0, help="Held-out seed (not a training seed).")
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
    with progress_bar() as progress:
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
        print_json(manifest)
        return
    folder = out_dir if out_dir is not None else runs_dir / "report"
    files = sum(len(f["files"]) for f in manifest["figures"])
    out.print(
        f"{len(manifest['runs'])} runs, seeds {','.join(map(str, manifest['seeds']))}: "
        f"{files} figure files, tables {', '.join(manifest['tables'])}; "
        f"open {folder / 'index.html'}"
    )


# ----------------------------------------------------------------------------- render


def render(
    ctx: typer.Context,
    dispatcher: Annotated[
        str, typer.Option("--dispatcher", "-d", help="Classical dispatcher.")
    ] = "hungarian",
    agents: Agents = ENV.num_agents,
    tasks: Tasks = ENV.num_tasks,
    lookahead: Lookahead = ENV.lookahead,
    queue: Queue = ENV.queue,
    width: Width = ENV.width,
    height: Height = ENV.height,
    layout: LayoutOpt = None,
    load: Load = ENV.load,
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
    cfg = env_config(agents, tasks, lookahead, queue, width, height, load, max_steps, layout)
    inst = load_scenario(scenario)
    if inst is None:
        inst = generate(cfg, seed, episode)
    else:
        warn_scenario_overrides(ctx)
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
