"""The shipped examples run as examples/README.md says: each scenario file loads, names a
layout fleetbid ships, and every dispatcher completes its tasks on it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fleetbid.cli import main
from fleetbid.core.layout import shipped_names
from fleetbid.sim.generator import load_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SCENARIOS = sorted(EXAMPLES.glob("*.json"))


def test_examples__there_are_some_and_the_readme_names_each():
    readme = (EXAMPLES / "README.md").read_text()
    assert SCENARIOS
    for path in SCENARIOS:
        assert f"`{path.name}`" in readme, path.name


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.name)
def test_example_scenario__every_dispatcher_completes_it(path, capsys):
    data = json.loads(path.read_text())
    assert data["layout"] in shipped_names()
    inst = load_scenario(path)
    assert inst.floor is not None and inst.floor.map_id == data["layout"]
    code = main(
        ["evaluate", "--scenario", str(path), "--episodes", "1",
         "-d", "hungarian,greedy,fifo,auction", "--json"]
    )  # fmt: skip
    assert code == 0
    obj = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for res in obj["results"]:
        assert res["metrics"]["completed"] == inst.num_tasks, res["dispatcher"]
        assert res["metrics"]["truncated"] == 0
