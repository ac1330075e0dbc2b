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
}


def _settings(**values: Any) -> Any:
    from pydantic import ValidationError

    from fleetbid.service.settings import Settings

    values = {k: v for k, v in values.items() if v is not None}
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
) -> None:
    """Run the fleet-manager server: REST API, auctioneer, ZeroMQ brokers, database."""
    from fleetbid.service.fleet import Fleet
    from fleetbid.service.server import serve as run_server

    settings = _settings(
        db=db,
        host=host,
        port=port,
        lookahead=lookahead,
        queue=queue,
        dispatcher=dispatcher,
        policy=policy,
        tick_s=tick,
        bid_window_s=bid_window,
        heartbeat_timeout_s=heartbeat_timeout,
        map=map_file,
        speed=speed,
        step_s=step_seconds,
        command_port=command_port,
        task_port=task_port,
        bidding_port=bidding_port,
    )
    from fleetbid.service.db.session import normalize_url

    normalize_url(settings.db)  # a bad --db or --policy fails here, with one line
    Fleet._bidder(settings)
    err.print(
        f"fleetbid serve: API http://{host}:{port}/api (OpenAPI /docs), "
        f"command broker tcp://{host}:{command_port}, K={lookahead} N={queue}",
        highlight=False,
    )
    run_server(settings)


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
) -> None:
    """Run one robot agent: Controller, Receiver, Bid Generator and Driver."""
    from fleetbid.robot.controller import RobotConfig, run_robot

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
    )
    from fleetbid.robot.bid_generator import load_bidder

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
) -> None:
    """Server on SQLite + N robot agents + a SPEC §2 task generator, with a live metrics line."""
    import tempfile

    from fleetbid.service.demo import run_demo

    if db is None:
        db = f"sqlite:///{Path(tempfile.mkdtemp(prefix='fleetbid-demo-')) / 'fleetbid.db'}"
    settings = _settings(
        db=db,
        host=host,
        port=port,
        lookahead=lookahead,
        queue=queue,
        dispatcher=dispatcher,
        policy=policy,
        tick_s=tick,
        bid_window_s=bid_window,
        heartbeat_timeout_s=heartbeat_timeout,
        map=map_file,
        speed=speed,
        step_s=step_seconds,
        command_port=command_port,
        task_port=task_port,
        bidding_port=bidding_port,
    )
    run_demo(settings, robots, tasks_per_minute, seed, speed)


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
