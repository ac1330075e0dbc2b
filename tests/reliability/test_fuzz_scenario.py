"""Fuzzed scenario files for ``fleetbid evaluate --scenario FILE`` (issue 8, bad input).

Whatever the file holds (random bytes, random JSON, a valid scenario with one field replaced
by something random, deep nesting, huge integers), the command either runs (exit 0) or exits 2
with exactly one line on stderr; it never prints a traceback and never exits 1.
"""

from __future__ import annotations

import contextlib
import io
import json
import tempfile
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fleetbid.cli import main
from support.reliability import any_json

VALID: dict[str, Any] = {
    "grid": [4, 4],
    "agents": [{"pos": [0, 0], "ability": 0}, {"pos": [3, 3], "ability": 1}],
    "tasks": [
        {"id": 1, "start": [0, 1], "end": [2, 2], "create": 0, "deadline": 30},
        {"id": 2, "start": [3, 0], "end": [1, 3], "create": 1, "deadline": 40, "ability": 1},
    ],
}

json_values = any_json(max_text=20, max_leaves=12)

# Paths into VALID whose value the fuzzer replaces.
PATHS: list[tuple[Any, ...]] = [
    ("grid",),
    ("grid", 0),
    ("grid", 1),
    ("agents",),
    ("agents", 0),
    ("agents", 0, "pos"),
    ("agents", 0, "pos", 1),
    ("agents", 1, "ability"),
    ("tasks",),
    ("tasks", 0),
    ("tasks", 0, "id"),
    ("tasks", 0, "start"),
    ("tasks", 1, "end"),
    ("tasks", 0, "create"),
    ("tasks", 1, "deadline"),
    ("tasks", 1, "ability"),
]


def _mutate(path: tuple[Any, ...], value: Any) -> bytes:
    data = json.loads(json.dumps(VALID))
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return json.dumps(data, allow_nan=True).encode()


def _deep(depth: int, opener: str) -> bytes:
    closer = "]" if opener == "[" else "}"
    if opener == "{":
        return ('{"a":' * depth + "1" + closer * depth).encode()
    return (opener * depth + closer * depth).encode()


files = st.one_of(
    st.binary(max_size=200),
    json_values.map(lambda v: json.dumps(v, allow_nan=True).encode()),
    st.builds(_mutate, st.sampled_from(PATHS), json_values),
    st.builds(_deep, st.integers(min_value=500, max_value=200_000), st.sampled_from("[{")),
    st.text(max_size=200).map(lambda s: s.encode("utf-16")),
)

DIR = Path(tempfile.mkdtemp(prefix="fleetbid-fuzz-scenario-"))


def run_evaluate(content: bytes) -> tuple[int, str]:
    path = DIR / "fuzzed.json"
    path.write_bytes(content)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(
            [
                "evaluate",
                "--dispatcher",
                "greedy",
                "--scenario",
                str(path),
                "--episodes",
                "1",
                "--seed",
                "0",
            ]
        )
    return rc, err.getvalue()


def check(content: bytes) -> None:
    rc, err = run_evaluate(content)
    assert "Traceback" not in err, err
    assert rc in (0, 2), f"exit {rc}: {err}"
    if rc == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("fleetbid: error: "), err
        assert len(lines[0]) < 400, lines[0]


def test_scenario_known_bad_inputs() -> None:
    """The cases the fuzzer found first, kept as plain examples."""
    for content in (
        b"\xff\xfe\x00garbage",  # not UTF-8
        _deep(100_000, "["),  # deeper than the JSON decoder's recursion limit
        _mutate(("tasks", 0, "id"), 10**30),  # overflows int64
        _mutate(("tasks", 1, "deadline"), 2**63),
        b"",
    ):
        rc, err = run_evaluate(content)
        assert rc == 2, err
        check(content)


@settings(
    max_examples=120,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(files)
def test_scenario_fuzz_exits_2_with_one_line(content: bytes) -> None:
    check(content)
