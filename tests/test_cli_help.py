"""``fleetbid … --help`` shows every help text as written (units in square brackets kept,
flags without a value) and bad usage reads like every other bad input."""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

import pytest
import typer.main

from fleetbid.cli import app, main


def _commands(command: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    """Every leaf command of the click tree of ``app`` (fresh, as Typer builds it), by path."""
    subs = getattr(command, "commands", None)
    if not subs:
        yield path, command
        return
    for name, sub in subs.items():
        yield from _commands(sub, (*path, name))


COMMANDS = list(_commands(typer.main.get_command(app)))


def _help(capsys: pytest.CaptureFixture[str], path: tuple[str, ...]) -> str:
    assert main([*path, "--help"]) == 0
    text = capsys.readouterr().out
    return " ".join(text.replace("│", " ").split())  # the panel's frame and line breaks


def test_help__every_command_is_walked() -> None:
    names = {" ".join(path) for path, _ in COMMANDS}
    assert {"evaluate", "train", "bound", "serve", "robot", "demo", "token create"} <= names


@pytest.mark.parametrize("path", [path for path, _ in COMMANDS], ids=" ".join)
def test_help__every_option_keeps_its_bracketed_units(
    path: tuple[str, ...], capsys: pytest.CaptureFixture[str]
) -> None:
    command = dict(COMMANDS)[path]
    rendered = _help(capsys, path)
    for param in command.params:
        text = getattr(param, "help", None) or ""
        for bracket in re.findall(r"\[[^\]]*\]", text):
            flat = " ".join(bracket.split())
            assert flat in rendered, f"{' '.join(path)} {param.opts}: {flat!r} lost from --help"


@pytest.mark.parametrize(
    ("path", "needle"),
    [
        (("evaluate",), "Solver time limit per episode [s]."),
        (("bound",), "Solver time limit [s]."),
        (("serve",), "Robot speed [m/s] (TurtleBot3: 0.26)."),
        (("serve",), "Silence [s] after which a robot is offline."),
        (("robot",), "Cell size [m]."),
        (("robot",), "tcp://HOST[:PORT]"),
    ],
)
def test_help__units_in_brackets_are_shown(
    path: tuple[str, ...], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert needle in _help(capsys, path)


@pytest.mark.parametrize("path", [path for path, _ in COMMANDS], ids=" ".join)
def test_help__flags_take_no_value(
    path: tuple[str, ...], capsys: pytest.CaptureFixture[str]
) -> None:
    command = dict(COMMANDS)[path]
    rendered = _help(capsys, path)
    assert "<bool>" not in rendered
    flags = [p for p in command.params if getattr(p, "is_flag", False)]
    for p in flags:
        assert re.search(rf"{re.escape(p.opts[0])} +(?!<)", rendered), p.opts


def test_help__json_is_a_plain_flag(capsys: pytest.CaptureFixture[str]) -> None:
    rendered = _help(capsys, ("evaluate",))
    assert "--json Print one JSON object" in rendered
    assert "--help Show this message" in rendered


@pytest.mark.parametrize(
    "args",
    [
        ["evaluate", "--no-such-option"],
        ["evaluate", "--seed", "-1"],
        ["token", "create"],  # --role missing
        ["evaluate", "--json", "true"],
    ],
)
def test_cli__usage_errors_share_the_one_error_format(
    args: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(args) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fleetbid: error: "), lines
