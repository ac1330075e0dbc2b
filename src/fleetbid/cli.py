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

from fleetbid.sim.types import ConfigError, EnvConfig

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
            help="One dispatcher or a comma list: random, fifo, greedy, hungarian, auction.",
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

    names = parse_dispatchers(dispatcher)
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

    err.print(
        f"fleetbid evaluate: scenario={setup.name} dispatchers={','.join(names)} "
        f"episodes={episodes} seed={seed} K={setup.config.lookahead} N={setup.config.queue} "
        f"max_steps={setup.config.horizon}",
        highlight=False,
    )
    with _progress() as progress:
        bar = progress.add_task("episodes", total=len(names) * episodes)
        results = run_eval(setup, names, on_episode=lambda _n, _e: progress.advance(bar))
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
    cfg = _config(agents, tasks, 1, 0, width, height, load, None)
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


# ----------------------------------------------------------------------------- entry point


def _is_usage_error(exc: BaseException) -> bool:
    # Click's UsageError (Typer < 0.20) or Typer's vendored one, without a private import.
    return any(c.__name__ == "UsageError" for c in type(exc).__mro__)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; map bad input to exit 2 with one line and internal failures to exit 1."""
    args = sys.argv[1:] if argv is None else argv
    try:
        app(args=args, prog_name="fleetbid", standalone_mode=False)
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
