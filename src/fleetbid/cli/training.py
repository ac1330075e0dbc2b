"""The training commands: ``train`` (one DQN run) and ``sweep`` (a grid of runs).

``train``'s options that set a :class:`~fleetbid.learn.config.DQNConfig` field take their type,
default and help from the field; the environment's options share their flags and help with the
other research commands (:mod:`fleetbid.cli.common`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from fleetbid.cli.common import (
    TABLE_METRICS,
    Agents,
    Height,
    JsonFlag,
    LayoutOpt,
    Load,
    Lookahead,
    Opt,
    Queue,
    Seed,
    Tasks,
    Width,
    alias_option,
    env_config,
    err,
    field_option,
    fmt,
    out,
    print_json,
)
from fleetbid.contracts.errors import ConfigError
from fleetbid.learn.config import DQNConfig

# ----------------------------------------------------------------------------- train


def _dqn(field: str, *flags: str, like: Any = None, **changes: Any) -> Opt:
    """The option of ``DQNConfig.field``; ``like``: an alias whose flags and help it takes."""
    if like is not None:
        shared = alias_option(field, like, None)
        changes = {"help": shared.help, **changes}
        flags = shared.flags
    return field_option(DQNConfig, field, *flags, **changes)


#: ``train``'s options that are ``DQNConfig`` fields, passed to ``make_config`` by name.
CONFIG_FIELDS = (
    "agents",
    "tasks",
    "lookahead",
    "queue",
    "width",
    "height",
    "layout",
    "load",
    "episodes",
)

TRAIN_OPTIONS: tuple[Opt, ...] = (
    _dqn("preset"),
    _dqn("agents", like=Agents),
    _dqn("tasks", like=Tasks),
    _dqn("lookahead", like=Lookahead),
    _dqn("queue", like=Queue),
    _dqn("width", like=Width),
    _dqn("height", like=Height),
    _dqn("layout", like=LayoutOpt),
    _dqn("load", like=Load),
    _dqn(
        "episodes",
        "--episodes",
        "-E",
        type=int | None,
        default=None,
    ),
    alias_option("seed", Seed, 0),
    Opt(
        "seeds", str | None, None, ("--seeds",), "Comma list of seeds trained side by side (vmap)."
    ),
    _dqn("network", type=str | None, default=None),
    Opt("device", str, "auto", ("--device",), "cpu, gpu, or auto (a GPU when JAX finds one)."),
    Opt("out_dir", Path, Path("runs/dqn"), ("--out",), "Run folder: logs, checkpoint, policy."),
    Opt(
        "resume",
        Path | None,
        None,
        ("--resume",),
        "Continue the run in this folder (only --episodes may change).",
    ),
    Opt("plot", Path | None, None, ("--plot",), "Write the learning curves (PNG) here."),
    Opt(
        "overrides",
        list[str] | None,
        None,
        ("--set",),
        "Override a config field, FIELD=VALUE (repeatable; docs/learning.md).",
    ),
    alias_option("as_json", JsonFlag, False),
)


def _train_flags(build: Any) -> Any:
    """Run ``build()``; a ``ConfigError`` on a config field names the ``--flag`` instead."""
    try:
        return build()
    except ConfigError as exc:
        field = exc.field if exc.field.startswith("-") else f"--{exc.field.replace('_', '-')}"
        raise ConfigError(field, exc.reason) from None


def train(**options: Any) -> None:
    """Train the DQN bidder (one network shared by all robots) and export its policy."""
    from fleetbid.contracts import runs
    from fleetbid.learn.config import load_config, make_config, parse_overrides, parse_seeds
    from fleetbid.learn.run_folder import load_checkpoint, summary_json
    from fleetbid.learn.runner import describe, run_training, select_device
    from fleetbid.learn.trainer import abstract_states

    resume: Path | None = options["resume"]
    episodes: int | None = options["episodes"]
    out_dir: Path = options["out_dir"]
    plot: Path | None = options["plot"]
    if resume is not None:
        cfg = load_config(resume, episodes)
        out_dir = resume
        done = load_checkpoint(resume / runs.CHECKPOINT, abstract_states(cfg)).episode
        if int(done[0]) > cfg.episodes:
            raise ConfigError("--episodes", f"{resume} already has {int(done[0])} episodes")
    else:
        seeds: str | None = options["seeds"]
        seed_list = (options["seed"],) if seeds is None else parse_seeds(seeds)
        env = {k: options[k] for k in CONFIG_FIELDS if k != "episodes"}
        env_config(**env, max_steps=None)  # flag names
        values: dict[str, Any] = {k: options[k] for k in CONFIG_FIELDS}
        values.update(seeds=seed_list, network=options["network"])
        values.update(parse_overrides(options["overrides"] or []))
        cfg = _train_flags(lambda: make_config(options["preset"], **values))
    used = select_device(options["device"])
    err.print(
        f"fleetbid train: scenario={cfg.run_name} preset={cfg.preset} network={cfg.network} "
        f"episodes={cfg.episodes} seeds={','.join(map(str, cfg.seeds))} device={used} "
        f"out={out_dir}" + (" (resumed)" if resume is not None else ""),
        highlight=False,
    )
    err.print(f"config: {describe(cfg)}", highlight=False)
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

        summary = run_training(
            cfg,
            out_dir,
            resume=resume is not None,
            on_chunk=on_chunk,
            log=lambda m: err.print(m, highlight=False),
        )
    if plot is not None:
        from fleetbid.learn.curves import learning_curve

        learning_curve(out_dir, plot, title=f"{cfg.run_name}, preset {cfg.preset}: learning curves")
    if options["as_json"]:
        print_json(summary_json(summary))
        return
    title = f"{cfg.run_name}: greedy validation, {cfg.val_episodes} episodes of seed {cfg.val_seed}"
    table = Table(title=title)
    table.add_column("seed", justify="right")
    for _key, label in TABLE_METRICS:
        table.add_column(label, justify="right")
    for v in summary["validation"]:
        table.add_row(str(v["seed"]), *[fmt(v[k]) for k, _ in TABLE_METRICS])
    out.print(table)
    out.print(
        "note: greedy validation = each seed's final network without exploration (ε = 0) on "
        f"{cfg.val_episodes} episodes of seed {cfg.val_seed}, kept apart from training; the best "
        "lead time picks the exported policy. delay < 0: done before the deadline (early).",
        highlight=False,
    )
    out.print(
        f"{summary['env_steps']} environment steps in {summary['wall_s']:.1f} s "
        f"({summary['env_steps_per_s']:.0f} steps/s); policy of seed {summary['policy_seed']}: "
        f"{out_dir / runs.POLICY_JSON}; TensorBoard: tensorboard --logdir {out_dir}"
    )
    if plot is not None:
        out.print(f"learning curves: {plot}")


# ----------------------------------------------------------------------------- sweep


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
    layout: LayoutOpt = None,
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
    from fleetbid.contracts import runs
    from fleetbid.experiments import sweep as sw

    lists = {"agents": agents, "tasks": tasks, "lookahead": lookahead, "queue": queue}
    result = sw.command(
        grid=grid,
        lists=lists,
        preset=preset,
        seeds=seeds,
        episodes=episodes,
        overrides=([f"layout={layout}"] if layout is not None else []) + (overrides or []),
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
        "results": str(out_dir / runs.RESULTS_PARQUET),
        "rows": result["results"]["rows"],
    }
    if as_json:
        print_json(summary)
    else:
        out.print(
            f"{summary['done']}/{summary['runs']} runs done ({summary['skipped']} skipped), "
            f"{len(failed)} failed; {summary['rows']} rows in {summary['results']} and .csv"
        )
    if failed:
        err.print(f"fleetbid sweep: {len(failed)} runs failed (see {out_dir / runs.SWEEP_FILE})")
        raise typer.Exit(1)
