"""The ``fleetbid`` command line: one Typer app, each command a thin function over the library.

Exit status: 0 on success, 2 on bad usage or bad input (one line saying what and where),
1 on an internal failure (SPEC §8).

The commands live in :mod:`.research` and :mod:`.training` (the simulator and the learner),
:mod:`.fleet`, :mod:`.tokens` and :mod:`.keys` (the running system), :mod:`.layout` (floor
layouts: check, convert, list); :mod:`.common` holds what they share.
None of them imports JAX or the research libraries before a command runs.
"""

from __future__ import annotations

import functools
import sys
import traceback
import types
from typing import Any

import typer
import typer.main
from rich.markup import escape

from fleetbid.cli import fleet, keys, layout, research, tokens, training
from fleetbid.cli.common import command
from fleetbid.cli.server_options import SERVER_OPTIONS
from fleetbid.contracts.errors import ConfigError

__all__ = ["app", "click_command", "entry", "main"]

app = typer.Typer(
    name="fleetbid",
    help="Auction-based dispatching of transport tasks to fleets of autonomous mobile robots.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# the order of ``fleetbid --help``
app.command()(research.evaluate)
command(app, training.TRAIN_OPTIONS)(training.train)
app.command()(research.bound)
app.command()(research.mapd)
app.command()(training.sweep)
app.command()(research.report)
app.command()(research.render)
command(app, SERVER_OPTIONS)(fleet.serve)
app.command()(fleet.robot)
command(app, fleet.DEMO_OPTIONS)(fleet.demo)
app.command("vda5050-sim")(fleet.vda5050_sim)
app.command()(fleet.loadtest)
app.add_typer(tokens.token_app, name="token")
app.add_typer(keys.keys_app, name="keys")
app.add_typer(layout.layout_app, name="layout")


def _polish(command: Any) -> None:
    """Make ``command`` and its subcommands' help read as written: Rich would take a unit in
    square brackets (``[s]``, ``[m/s]``) for markup and drop it, so every help text is escaped
    here, once; and a flag (``--json``) is shown without a ``<bool>`` value it does not take."""
    for attr in ("help", "short_help"):
        text = getattr(command, attr, None)
        if text:
            setattr(command, attr, escape(text))
    # ``--help`` is made on first use and cached: make it now (it reads only these names)
    help_option = command.get_help_option(types.SimpleNamespace(help_option_names=["--help"]))
    for param in [*command.params, *([help_option] if help_option is not None else [])]:
        if getattr(param, "help", None):
            param.help = escape(param.help)
        if getattr(param, "is_flag", False) and param.metavar is None:
            param.metavar = ""
    for sub in getattr(command, "commands", {}).values():
        _polish(sub)


@functools.cache
def click_command() -> Any:
    """The click command tree of :data:`app`, built once, its help texts escaped."""
    command = typer.main.get_command(app)
    _polish(command)
    return command


def _is_usage_error(exc: BaseException) -> bool:
    # Click's UsageError (Typer < 0.20) or Typer's vendored one, without a private import.
    return any(c.__name__ == "UsageError" for c in type(exc).__mro__)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; map bad input to exit 2 with one line and internal failures to exit 1."""
    args = sys.argv[1:] if argv is None else argv
    try:
        result = click_command().main(args=args, prog_name="fleetbid", standalone_mode=False)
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
            message = " ".join(str(exc.format_message()).split())  # type: ignore[attr-defined]
            sys.stderr.write(f"fleetbid: error: {message}\n")  # the one format of bad input
            return 2
        traceback.print_exc()
        sys.stderr.write(f"fleetbid: internal error: {exc}\n")
        return 1
    return 0


def entry() -> None:
    sys.exit(main())
