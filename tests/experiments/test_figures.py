"""The pictures and tables a reader sees first (issue 21): the comparison figure of ``fleetbid
evaluate --plot`` (axes near the data, the offline lines' episode count, a legend off the bars,
the project's palette), integer episode ticks in the report's figures, and the notes under the
comparison tables (Markdown and ``fleetbid evaluate``)."""

from __future__ import annotations

from typing import Any

import matplotlib

matplotlib.use("Agg")
import numpy as np
import pytest
from matplotlib.colors import to_hex
from matplotlib.patches import Rectangle
from matplotlib.ticker import MaxNLocator

from fleetbid.cli import main
from fleetbid.contracts.palette import dispatcher_color, series_color
from fleetbid.contracts.runs import METRIC_COLUMNS
from fleetbid.experiments import report_figures
from fleetbid.experiments.figures import COMPARISON_METRICS, build_comparison, comparison_figure
from fleetbid.experiments.report_data import RunData
from fleetbid.experiments.report_tables import (
    COMPARISON_NOTES,
    compare_rows,
    comparison_markdown,
)

NAMES = ("dqn", "hungarian", "greedy", "fifo", "auction", "random")


def result(name: str, i: int) -> dict[str, Any]:
    """A §8 result object with rewards far above 0 (about 5600, as on 4A20T_K5_N0)."""
    metrics = {
        "leadtime_mean": 16.0 + i,
        "delay_mean": -20.0 + i,
        "late_rate": 0.05 + 0.01 * i,
        "norm_distance": 1.3 + 0.02 * i,
        "reward": 5650.0 - 15.0 * i,
    }
    ci = {k: 0.01 * abs(v) for k, v in metrics.items()}
    return {"dispatcher": name, "episodes": 100, "seed": 1000, "metrics": metrics, "ci95": ci}


RESULTS = [result(n, i) for i, n in enumerate(NAMES)]
OFFLINE = {
    "episodes": 10,
    "upper": {"norm_distance": 1.2, "leadtime_mean": 12.0},
    "lower": {"norm_distance": 1.05},
}


def axes_by_metric(fig: Any) -> dict[str, Any]:
    return {key: ax for ax, (key, _) in zip(fig.axes, COMPARISON_METRICS, strict=True)}


def bars(ax: Any) -> list[Rectangle]:
    return [p for p in ax.patches if isinstance(p, Rectangle)]


def test_comparison__reward_and_distance_axes_start_near_the_data() -> None:
    fig = build_comparison("t", RESULTS, OFFLINE)
    ax = axes_by_metric(fig)
    low, high = ax["reward"].get_ylim()
    rewards = [r["metrics"]["reward"] for r in RESULTS]
    assert low > 0 and low > 0.9 * min(rewards)  # not from 0: the differences show
    assert low < min(r["metrics"]["reward"] - r["ci95"]["reward"] for r in RESULTS)
    assert high > max(r["metrics"]["reward"] + r["ci95"]["reward"] for r in RESULTS)
    d_low, _ = ax["norm_distance"].get_ylim()
    assert 0 < d_low < OFFLINE["lower"]["norm_distance"]  # the lower-bound line stays inside
    assert ax["late_rate"].get_ylim()[0] == 0.0  # a rate keeps its natural zero


def test_comparison__offline_lines_say_their_episodes_and_the_legend_is_off_the_bars() -> None:
    fig = build_comparison("t", RESULTS, OFFLINE)
    assert not any(ax.get_legend() for ax in fig.axes)  # no legend inside a panel
    (legend,) = fig.legends
    labels = [t.get_text() for t in legend.get_texts()]
    assert labels == ["lower bound, first 10 episodes", "offline solver, first 10 episodes"]
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    box = legend.get_window_extent(renderer)
    for ax in fig.axes:
        assert not box.overlaps(ax.get_window_extent(renderer)), ax.get_title()
        for bar in bars(ax):
            assert not box.overlaps(bar.get_window_extent(renderer))


def test_comparison__without_offline_reference_no_legend(tmp_path) -> None:
    fig = build_comparison("t", RESULTS, None)
    assert not fig.legends and not any(ax.get_legend() for ax in fig.axes)
    path = comparison_figure("t", RESULTS, tmp_path / "c.png", OFFLINE)
    assert path.stat().st_size > 1000


def test_comparison__bars_take_the_palette_colour_of_their_dispatcher() -> None:
    shuffled = [RESULTS[i] for i in (3, 0, 5, 1, 4, 2)]  # order must not change colours
    for results in (RESULTS, shuffled):
        fig = build_comparison("t", results, OFFLINE)
        for ax in fig.axes:
            got = [to_hex(b.get_facecolor()) for b in bars(ax)]
            assert got == [dispatcher_color(r["dispatcher"]) for r in results]
    assert dispatcher_color("dqn (fleetbid)") == dispatcher_color("dqn")
    assert len({dispatcher_color(n) for n in NAMES}) == len(NAMES)


# ----------------------------------------------------------------------------- report figures


def run_data(k: int, episodes: int = 7) -> RunData:
    """Few episodes: matplotlib's default locator would put ticks at 0.5, 1.5, …"""
    rng = np.random.default_rng(k)
    values = {c: rng.normal(size=(2, episodes)) for c in METRIC_COLUMNS}
    return RunData(
        run=f"4A20T_K{k}_N0",
        agents=4,
        tasks=20,
        lookahead=k,
        queue=0,
        preset="fleetbid",
        seeds=(0, 1),
        episodes=np.arange(episodes, dtype=np.float64),
        values=values,
    )


@pytest.fixture
def captured(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    figures: list[Any] = []
    monkeypatch.setattr(report_figures, "_save", lambda fig, _folder, _stem: figures.append(fig))
    return figures


def test_report_figures__episode_axes_have_integer_ticks(captured: list[Any], tmp_path) -> None:
    runs = [run_data(1), run_data(5)]
    report_figures.metrics_figure(runs, "K", "t", tmp_path, "m", 0.3)
    report_figures.agents_figure(runs, "t", tmp_path, "a", 0.3)
    metrics, agents = captured
    episode_axes = list(metrics.axes) + list(agents.axes[:-1])
    assert len(episode_axes) == 5
    for ax in episode_axes:
        locator = ax.xaxis.get_major_locator()
        assert isinstance(locator, MaxNLocator) and locator._integer
        ticks = [t for t in ax.get_xticks() if ax.get_xlim()[0] <= t <= ax.get_xlim()[1]]
        assert ticks and all(float(t).is_integer() for t in ticks), ticks


def test_report_figures__a_k_has_one_colour_in_every_figure(captured: list[Any], tmp_path) -> None:
    report_figures.metrics_figure([run_data(1), run_data(5)], "K", "t", tmp_path, "a", 0.3)
    report_figures.metrics_figure([run_data(3), run_data(5)], "K", "t", tmp_path, "b", 0.3)
    report_figures.agents_figure([run_data(5), run_data(3)], "t", tmp_path, "c", 0.3)

    def colour_of(fig: Any, label: str) -> str:
        (line,) = [ln for ln in fig.axes[0].get_lines() if ln.get_label() == label]
        return to_hex(line.get_color())

    assert {colour_of(fig, "K5") for fig in captured} == {series_color(5)}
    assert colour_of(captured[1], "K3") == colour_of(captured[2], "K3") == series_color(3)


# ----------------------------------------------------------------------------- table notes


def test_comparison_markdown__notes_explain_delay_offline_and_greedy_validation() -> None:
    obj = {"run": "4A20T_K5_N0", "seed": 1000, "results": RESULTS, "offline": None}
    obj["offline"] = OFFLINE | {"upper": OFFLINE["upper"], "lower": OFFLINE["lower"]}
    text = comparison_markdown(compare_rows(obj), 1000)
    notes = text[text.index("Notes:") :]
    assert "negative means early" in notes
    assert "full information" in notes and "knows every task" in notes and "in advance" in notes
    assert "greedy validation" in notes and "ε = 0" in notes
    without = comparison_markdown(compare_rows(obj | {"offline": None}), 1000)
    assert COMPARISON_NOTES["offline"] not in without and "negative means early" in without


def test_evaluate__table_notes_under_the_cli_tables(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["evaluate", "-d", "greedy,hungarian", "--agents", "2", "--tasks", "5", "-E", "2"]
    assert main([*args, "--bound-episodes", "1", "--bound-time-limit", "0.5"]) == 0
    out = " ".join(capsys.readouterr().out.split())  # rich wraps long lines
    assert "Offline reference on episodes 0…0" in out
    assert "note: delay = completion step − deadline" in out and "negative means early" in out
    assert "full information: it knows every task" in out
    assert "greedy validation" not in out  # no dqn row, no note about it
    assert main(args) == 0
    plain = " ".join(capsys.readouterr().out.split())
    assert "negative means early" in plain and "full information" not in plain


def test_train__table_note_explains_greedy_validation(
    tmp_path, capsys: pytest.CaptureFixture[str]
) -> None:
    tiny = ["--agents", "3", "--tasks", "8", "--lookahead", "2", "--episodes", "2"]
    assert main(["train", *tiny, "--out", str(tmp_path / "run"), "--device", "cpu"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "greedy validation," in out  # the table's title …
    assert "note: greedy validation = each seed's final network without exploration (ε = 0)" in out
    assert "delay < 0: done before the deadline (early)" in out
