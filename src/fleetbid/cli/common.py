"""What the ``fleetbid`` commands share: consoles, option specs, JSON output, the env options.

An option is declared once, as an :class:`Opt` (or, for a hand-written command, an
``Annotated`` alias): its name, type and default come from the configuration field it sets
(:func:`field_option`), its help from the field's help text unless the command line words it
differently. :func:`command` registers a function whose signature is built from such specs.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import sys
import typing
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Annotated, Any

import typer
from pydantic import SecretStr
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from fleetbid.contracts.errors import ConfigError
from fleetbid.sim.types import EnvConfig

out = Console(width=None if sys.stdout.isatty() else 150)
err = Console(stderr=True, soft_wrap=True)

_MISSING: Any = object()

# ----------------------------------------------------------------------------- option specs


@dataclasses.dataclass(frozen=True)
class Opt:
    """One command-line option: the parameter ``name``, its ``type``, default and flags."""

    name: str
    type: Any
    default: Any
    flags: tuple[str, ...]
    help: str
    envvar: str | None = None
    min: int | float | None = None  # the smallest value the option takes (click's range)

    def info(self) -> Any:
        extra: dict[str, Any] = {}
        if self.envvar is not None:
            extra["envvar"] = self.envvar
        if self.min is not None:
            extra["min"] = self.min
        return typer.Option(*self.flags, help=self.help, **extra)

    def parameter(self) -> inspect.Parameter:
        return inspect.Parameter(
            self.name,
            inspect.Parameter.KEYWORD_ONLY,
            default=self.default,
            annotation=Annotated[self.type, self.info()],
        )


def alias_option(name: str, alias: Any, default: Any) -> Opt:
    """The :class:`Opt` of an ``Annotated[type, typer.Option(...)]`` alias."""
    type_, info = typing.get_args(alias)
    decls = tuple(d for d in (info.default, *(info.param_decls or ())) if isinstance(d, str))
    return Opt(name, type_, default, decls, str(info.help), info.envvar, info.min)


def _cli_type(annotation: Any) -> Any:
    """A configuration field's type as the command line reads it (secrets and literals: str)."""
    if typing.get_origin(annotation) is typing.Literal:
        return str
    args = typing.get_args(annotation)
    if args and type(None) in args:
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            return _cli_type(inner[0]) | None
    if annotation is SecretStr:
        return str
    return annotation


def field_spec(owner: type, field: str) -> tuple[Any, Any, str]:
    """``(type, default, help)`` of a dataclass field (help: ``metadata["help"]``) or a pydantic
    model field (help: its ``description``)."""
    model_fields = getattr(owner, "model_fields", None)
    if model_fields is not None:
        info = model_fields[field]
        return _cli_type(info.annotation), info.default, str(info.description or "")
    fields = {f.name: f for f in dataclasses.fields(owner)}
    hints = typing.get_type_hints(owner)
    f = fields[field]
    return _cli_type(hints[field]), f.default, str(f.metadata.get("help", ""))


def field_option(
    owner: type,
    field: str,
    *flags: str,
    name: str | None = None,
    help: str | None = None,
    type: Any = _MISSING,
    default: Any = _MISSING,
    envvar: str | None = None,
) -> Opt:
    """The option that sets ``owner.field``: type, default and help from the field unless given
    (``help`` where the command line words it differently from the field)."""
    type_, default_, help_ = field_spec(owner, field)
    return Opt(
        name or field,
        type_ if type is _MISSING else type,
        default_ if default is _MISSING else default,
        flags or (f"--{field.replace('_', '-')}",),
        help_ if help is None else help,
        envvar,
    )


def command(
    app: typer.Typer, options: Sequence[Opt], name: str | None = None
) -> Callable[[Callable[..., None]], Callable[..., None]]:
    """Register ``fn(**values)`` as a command whose options are ``options``, in this order."""

    def register(fn: Callable[..., None]) -> Callable[..., None]:
        names = [o.name for o in options]
        if len(set(names)) != len(names):
            raise ValueError(f"{fn.__name__}: an option is listed twice")
        fn.__signature__ = inspect.Signature(  # type: ignore[attr-defined]
            [o.parameter() for o in options], return_annotation=None
        )
        app.command(name)(fn)
        return fn

    return register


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
LayoutOpt = Annotated[
    str | None,
    typer.Option(
        "--layout",
        help=(
            "Floor layout (SPEC §10): grid:WxH, a shipped name (fleetbid layout list) or a "
            "file (.json, LIF .json, MovingAI .map); default the --width × --height grid."
        ),
    ),
]
TrafficOpt = Annotated[
    bool,
    typer.Option(
        "--traffic",
        help=(
            "Traffic on (SPEC §10): one robot per node and edge, moved by the PIBT planner "
            "(on the grid too, as the layout grid:WxH)."
        ),
    ),
]
Seed = Annotated[
    int, typer.Option("--seed", min=0, help="Seed; episode e of seed s is fixed by (s, e).")
]
JsonFlag = Annotated[bool, typer.Option("--json", help="Print one JSON object as the last line.")]

#: The environment options' defaults: the report's 4A20T_K5_N0 of ``EnvConfig``.
ENV = EnvConfig()

#: The flag of each ``EnvConfig`` check's field.
ENV_FLAGS = {
    "agents": "--agents",
    "tasks": "--tasks",
    "lookahead": "--lookahead",
    "queue": "--queue",
    "grid": "--width/--height",
    "load": "--load",
    "max_steps": "--max-steps",
    "layout": "--layout",
    "speed": "--speed",
    "traffic": "--traffic",
}


def env_config(
    agents: int,
    tasks: int,
    lookahead: int,
    queue: int,
    width: int,
    height: int,
    load: float,
    max_steps: int | None,
    layout: str | None = None,
    traffic: bool = False,
) -> EnvConfig:
    """The environment of the research commands; a bad value names its ``--flag`` (a bad
    layout: ``--layout`` and the element, e.g. ``--layout: edge 'a'→'b': …``)."""
    from fleetbid.core.layout import LayoutError

    try:
        cfg = EnvConfig(
            width=width,
            height=height,
            num_agents=agents,
            num_tasks=tasks,
            lookahead=lookahead,
            queue=queue,
            load=load,
            max_steps=max_steps,
            layout=layout,
            traffic=traffic,
        )
    except ConfigError as exc:
        raise ConfigError(ENV_FLAGS.get(exc.field, exc.field), exc.reason) from None
    try:
        floor = cfg.floor  # loads and checks the layout now, not mid-run
    except LayoutError as exc:
        raise ConfigError(f"--layout: {exc.field}", exc.reason) from None
    if cfg.traffic and floor is not None and cfg.num_agents > floor.num_nodes:
        raise ConfigError(
            "--agents",
            f"{cfg.num_agents} robots do not fit on the {floor.num_nodes} nodes of "
            f"{floor.source!r} (with traffic on each node holds one robot)",
        )
    return cfg


#: The options a ``--scenario`` file overrides (its grid, robots and tasks are fixed).
SCENARIO_FIXES = ("agents", "tasks", "width", "height", "layout", "load")


def warn_scenario_overrides(ctx: typer.Context, names: Sequence[str] = SCENARIO_FIXES) -> None:
    """With ``--scenario``: one line on stderr naming the options given (on the command line
    or in the environment) that the scenario file overrides, and so are ignored."""
    given = []
    for param in ctx.command.params:
        source = ctx.get_parameter_source(param.name) if param.name in names else None
        if source is not None and source.name in ("COMMANDLINE", "ENVIRONMENT"):
            given.append(param.opts[0])
    if given:
        err.print(
            f"fleetbid {ctx.info_name}: warning: ignoring {', '.join(given)}: "
            "the --scenario file fixes the episode (its grid, robots and tasks)",
            highlight=False,
        )


def load_scenario(path: Path | None) -> Any:
    if path is None:
        return None
    from fleetbid.sim.generator import load_scenario as load

    return load(path)


# ----------------------------------------------------------------------------- output


def progress_bar() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=err,
        transient=True,
        disable=not err.is_terminal,
    )


def fmt(value: float | None, ci: float | None = None, digits: int = 2) -> str:
    if value is None:
        return "—"
    text = f"{value:.{digits}f}"
    if ci is not None:
        text += f" ± {ci:.{digits}f}"
    return text


def print_json(obj: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj, allow_nan=False) + "\n")
    sys.stdout.flush()


TABLE_METRICS = (
    ("leadtime_mean", "lead time"),
    ("delay_mean", "delay"),
    ("late_rate", "late rate"),
    ("wait_mean", "wait"),
    ("norm_distance", "norm. dist."),
    ("reward", "reward"),
    ("makespan", "makespan"),
)
