"""``make run`` keeps its promise (issue 21): the README's make-run paragraph states the budget
the Makefile runs (training batches, held-out and offline episodes), and the job ends by
printing where to look — the figures, the JSON and how to open the dashboard."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_recipe() -> str:
    text = (ROOT / "Makefile").read_text()
    start = text.index("\nrun: ")
    end = text.index("\n\n", start + 1)
    return text[start:end].replace("\\\n", " ")


def make_run_paragraph() -> str:
    """The README's make-run section: from "`make run` trains" to the next command."""
    readme = (ROOT / "README.md").read_text()
    start = readme.index("`make run` trains")
    return " ".join(readme[start : readme.index("A third command", start)].split())


def option(command: str, name: str) -> int:
    found = re.search(rf"{name} (\d+)", command)
    assert found, f"{name} not in {command!r}"
    return int(found.group(1))


def test_readme_states_the_budget_the_makefile_runs() -> None:
    recipe = run_recipe()
    train = recipe[recipe.index("fleetbid train") : recipe.index("fleetbid evaluate")]
    evaluate = recipe[recipe.index("fleetbid evaluate") :]
    text = make_run_paragraph()
    assert f"{option(train, '--episodes')} batches of 16 episodes" in text
    assert f"on {option(evaluate, '--episodes')} held-out episodes" in text
    assert f"on the first {option(evaluate, '--bound-episodes')} episodes" in text
    assert "load average" in text  # measured times, with the load they were measured under


def test_make_run_ends_with_what_to_look_at() -> None:
    recipe = run_recipe()
    pointers = "\n".join(line for line in recipe.splitlines() if "@echo" in line)
    for path in (
        "$(OUT)/learning_4A20T_K5_N0.png",
        "$(OUT)/compare_4A20T_K5_N0.png",
        "$(OUT)/compare_4A20T_K5_N0.json",
    ):
        assert path in recipe.split("@echo")[0]  # written by the job …
        assert path in pointers  # … and pointed at at the end
    assert "fleetbid demo" in pointers and "fleetbid serve --runs $(OUT)" in pointers
    assert "http://127.0.0.1:8000/" in pointers and "http://127.0.0.1:8000/training" in pointers
    assert recipe.rstrip().splitlines()[-1].lstrip().startswith("@echo")  # the very end
