"""``fleetbid report``: figures, Table 11, index.html and bad input on a hand-made results table."""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from fleetbid.cli import main
from fleetbid.contracts.runs import METRIC_COLUMNS, RESULT_COLUMNS
from fleetbid.experiments.report_data import ema, seed_band
from support.robots import write_policy

AGENTS = (4, 10)
LOOKAHEADS = (1, 5)
QUEUES = (0, 1)
SEEDS = (0, 1)
EPISODES = 20
ALPHA = 0.3


def reward(a: int, k: int, n: int, seed: int, e: int) -> float:
    """A hand-made reward curve: rising with the episode, a seed offset, a zig-zag."""
    return 1000.0 * a + 50.0 * k - 200.0 * n + 8.0 * seed + 11.0 * e + (5.0 if e % 2 else -3.0)


def row(a: int, k: int, n: int, seed: int, e: int) -> dict[str, object]:
    values: dict[str, object] = {c: float(e + 1) for c in METRIC_COLUMNS}
    values.update(
        episode=e,
        reward=reward(a, k, n, seed, e),
        delay_mean=(math.nan if (a, k, n, seed, e) == (4, 1, 0, 0, 3) else 10.0 - 0.2 * e + k),
        leadtime_mean=30.0 - 0.3 * e + n,
        norm_distance=2.0 - 0.01 * e + 0.001 * seed,
    )
    name = f"{a}A20T_K{k}_N{n}"
    return {
        "run": name,
        "agents": a,
        "tasks": 20,
        "lookahead": k,
        "queue": n,
        "preset": "report",
        "seed": seed,
        **values,
    }


def all_rows() -> list[dict[str, object]]:
    return [
        row(a, k, n, s, e)
        for a in AGENTS
        for k in LOOKAHEADS
        for n in QUEUES
        for s in SEEDS
        for e in range(EPISODES)
    ]


def write_csv(path: Path, rows: list[dict[str, object]], columns=RESULT_COLUMNS) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in rows:
            w.writerow(["nan" if r[c] != r[c] else r[c] for c in columns])


def hand_ema(xs: list[float], alpha: float) -> list[float]:
    out = [xs[0]]
    for x in xs[1:]:
        out.append(alpha * x + (1 - alpha) * out[-1])
    return out


def run_report(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str]:
    code = main(["report", *args])
    return code, capsys.readouterr().err


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("sweep")
    sweep = {"format": "fleetbid-sweep", "version": 1, "preset": "report", "runs": []}
    sweep["runs"] = [{"name": "20A20T_K1_N0", "status": "error", "error": "boom"}]
    (root / "sweep.json").write_text(json.dumps(sweep))
    write_csv(root / "results.csv", all_rows())
    assert main(["report", str(root), "--alpha", str(ALPHA), "--no-compare"]) == 0
    return root / "report"


# ----------------------------------------------------------------------------- EMA (Eq. 13)


def test_ema__equals_eq13_by_hand():
    xs = [4.0, 8.0, 2.0, 10.0]
    # EMA_0 = x_0; EMA_t = α x_t + (1 − α) EMA_{t−1}, α = 0.25
    expected = [4.0, 0.25 * 8 + 0.75 * 4, 0.0, 0.0]
    expected[2] = 0.25 * 2 + 0.75 * expected[1]
    expected[3] = 0.25 * 10 + 0.75 * expected[2]
    assert ema(xs, 0.25).tolist() == pytest.approx([4.0, 5.0, 4.25, 5.6875])
    assert ema(xs, 0.25).tolist() == pytest.approx(expected)
    assert ema(xs, 1.0).tolist() == xs


def test_ema__nan_episode_keeps_the_previous_value():
    assert ema([math.nan, 2.0, math.nan, 6.0], 0.5).tolist()[1:] == [2.0, 2.0, 4.0]
    assert math.isnan(ema([math.nan, 2.0], 0.5)[0])


def test_seed_band__student_t_over_seeds():
    values = np.array([[1.0, 2.0], [3.0, np.nan]])
    mean, half = seed_band(values)
    assert mean.tolist() == [2.0, 2.0]
    # n = 2: t_{0.975, 1} = 12.706…, sd = √2, half = t · sd / √2
    assert half[0] == pytest.approx(12.7062047, rel=1e-6)
    assert math.isnan(half[1])  # one seed: no band


# ----------------------------------------------------------------------------- the report


def test_report__every_figure_in_png_and_svg(report_dir: Path):
    figs = report_dir / "figures"
    by_k = {f"{a}A20T_N{n}_by_K" for a in AGENTS for n in QUEUES}
    by_n = {f"{a}A20T_K{k}_by_N" for a in AGENTS for k in LOOKAHEADS}
    by_a = {f"20T_N{n}_by_agents" for n in QUEUES}
    stems = by_k | by_n | by_a
    assert len(stems) == 10
    files = sorted(p.name for p in figs.iterdir())
    assert files == sorted(f"{s}.{ext}" for s in stems for ext in ("png", "svg"))
    for p in figs.iterdir():
        assert p.stat().st_size > 1000
    assert (figs / "4A20T_N0_by_K.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (figs / "4A20T_N0_by_K.svg").read_text().lstrip().startswith("<?xml")


def test_report__index_links_every_figure_and_table_relative(report_dir: Path):
    page = (report_dir / "index.html").read_text()
    links = set(re.findall(r'(?:src|href)="([^"]+)"', page))
    produced = {str(p.relative_to(report_dir)) for p in (report_dir / "figures").iterdir()}
    assert produced <= links
    assert {"table11.md", "table11.csv"} <= links
    for link in links:
        assert not re.match(r"[a-z]+:|/", link), link  # relative, no external asset
        assert (report_dir / link).is_file(), link
    assert "<script" not in page
    assert "<code>20A20T_K1_N0</code>: error: boom" in page  # sweep.json's unfinished runs


def test_report__table11_equals_hand_computation(report_dir: Path):
    with (report_dir / "table11.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(AGENTS) * len(LOOKAHEADS) * len(QUEUES)
    for r in rows:
        a, k, n = int(r["agents"]), int(r["lookahead"]), int(r["queue"])
        curves = [hand_ema([reward(a, k, n, s, e) for e in range(EPISODES)], ALPHA) for s in SEEDS]
        initial = sum(c[0] for c in curves) / len(SEEDS)
        final = sum(c[-1] for c in curves) / len(SEEDS)
        assert float(r["initial"]) == pytest.approx(initial, rel=1e-12)
        assert float(r["final"]) == pytest.approx(final, rel=1e-12)
        assert float(r["increase_pct"]) == pytest.approx(100 * (final - initial) / abs(initial))
        # two seeds: t_{0.975, 1} · |a − b| / 2, the seeds' finals a, b
        half = 12.7062047 * abs(curves[0][-1] - curves[1][-1]) / 2
        assert float(r["final_ci95"]) == pytest.approx(half, rel=1e-6)
        assert r["run"] == f"{a}A20T_K{k}_N{n}" and int(r["seeds"]) == 2
    # one spot value by hand: 4A20T_K1_N0, initial = mean of x_0 = 4050 − 3 (+ 8) over seeds
    first = next(r for r in rows if r["run"] == "4A20T_K1_N0")
    assert float(first["initial"]) == pytest.approx((4047.0 + 4055.0) / 2)
    md = (report_dir / "table11.md").read_text()
    assert "| K1 | 4051 |" in md and "4A20T_N0 initial" in md and "10A20T_N0 initial" in md


def test_report__findings_by_their_rules(report_dir: Path):
    manifest = json.loads((report_dir / "report.json").read_text())
    verdicts = {f["key"]: f["verdict"] for f in manifest["findings"]}
    # the hand-made rewards rise linearly, K5 sits 50 above K1, N1 200 below N0
    assert verdicts == {
        "k5_best": "reproduces",
        "k1_peaks": "does not reproduce",
        "k20_least": "not in this grid",
        "n0_best": "reproduces",
        "n4_collapses": "not in this grid",
        "agents_same": "reproduces",
    }
    assert "findings.md" in (report_dir / "index.html").read_text()


def test_report__parquet_and_run_folders_give_the_same_table(tmp_path, report_dir, capsys):
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    two = [(4, 1, 0), (4, 5, 0)]  # two runs keep the figures few
    rows = [r for r in all_rows() if (r["agents"], r["lookahead"], r["queue"]) in two]
    pq_dir = tmp_path / "pq"
    pq_dir.mkdir()
    table = pa.table({c: [r[c] for r in rows] for c in RESULT_COLUMNS})
    pq.write_table(table, pq_dir / "results.parquet")
    # the same results as train folders only (config.json + seed_S/metrics.csv)
    folders = tmp_path / "folders"
    for a, k, n in two:
        run = folders / "runs" / f"{a}A20T_K{k}_N{n}"
        cfg = {"preset": "report", "agents": a, "tasks": 20, "lookahead": k, "queue": n}
        run.mkdir(parents=True)
        (run / "config.json").write_text(json.dumps(cfg))
        for s in SEEDS:
            (run / f"seed_{s}").mkdir()
            write_csv(
                run / f"seed_{s}" / "metrics.csv",
                [row(a, k, n, s, e) for e in range(EPISODES)],
                METRIC_COLUMNS,
            )
    for d in (pq_dir, folders):
        assert main(["report", str(d), "--alpha", str(ALPHA), "--no-compare", "--json"]) == 0
        last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert last["source"].endswith("results.parquet" if d == pq_dir else "runs")
        assert len(last["figures"]) == 4 and last["runs"] == ["4A20T_K1_N0", "4A20T_K5_N0"]
    expected = {r["run"]: r for r in csv.DictReader((report_dir / "table11.csv").open())}
    for d in (pq_dir, folders):
        got = list(csv.DictReader((d / "report" / "table11.csv").open()))
        assert sorted(r["run"] for r in got) == ["4A20T_K1_N0", "4A20T_K5_N0"]
        for r in got:
            assert r == expected[r["run"]]


# ----------------------------------------------------------------------------- bad input


def _one_line_exit_2(capsys, *args: str) -> str:
    code, err = run_report(capsys, *args)
    lines = [ln for ln in err.splitlines() if not ln.startswith("fleetbid report:")]
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("fleetbid: error:"), err
    return lines[0]


def test_report__bad_input_exits_2_with_one_line(tmp_path, capsys):
    assert "does not exist" in _one_line_exit_2(capsys, str(tmp_path / "nope"))
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "no results" in _one_line_exit_2(capsys, str(empty))
    header_only = tmp_path / "header_only"
    header_only.mkdir()
    write_csv(header_only / "results.csv", [])
    assert "has no results" in _one_line_exit_2(capsys, str(header_only))
    old = tmp_path / "old"
    old.mkdir()
    write_csv(old / "results.csv", all_rows()[:5], RESULT_COLUMNS[:-3])
    assert "not a results table of this fleetbid version" in _one_line_exit_2(capsys, str(old))
    versioned = tmp_path / "versioned"
    versioned.mkdir()
    write_csv(versioned / "results.csv", all_rows()[:5])
    (versioned / "sweep.json").write_text(json.dumps({"format": "fleetbid-sweep", "version": 9}))
    assert "version 9 is not fleetbid-sweep version 1" in _one_line_exit_2(capsys, str(versioned))
    (versioned / "sweep.json").write_text("{")
    assert "sweep.json: cannot read" in _one_line_exit_2(capsys, str(versioned))
    (versioned / "sweep.json").unlink()
    for alpha in ("0", "1.5", "-0.1", "nan"):
        line = _one_line_exit_2(capsys, str(versioned), "--alpha", alpha)
        assert "--alpha: must lie in (0, 1]" in line
    assert "--eval-seed" in _one_line_exit_2(capsys, str(versioned), "--eval-seed", "0")


# ----------------------------------------------------------------------------- comparison


def test_report__held_out_comparison_with_a_tiny_policy(tmp_path, capsys):
    from fleetbid.learn.config import DQNConfig

    root = tmp_path / "sweep"
    run = root / "runs" / "2A5T_K5_N0"
    run.mkdir(parents=True)
    cfg = DQNConfig(agents=2, tasks=5, lookahead=5, queue=0, episodes=EPISODES, seeds=(0,))
    (run / "config.json").write_text(json.dumps(cfg.to_json()))
    write_policy(run, lookahead=5, zero_biases=True)
    rows = [row(2, 5, 0, 0, e) | {"run": "2A5T_K5_N0", "tasks": 5} for e in range(EPISODES)]
    write_csv(root / "results.csv", rows)
    code, err = run_report(
        capsys, str(root), "--eval-episodes", "3", "--bound-episodes", "1", "--eval-seed", "1000"
    )
    assert code == 0, err
    out = root / "report"
    with (out / "comparison.csv").open(newline="") as f:
        table = list(csv.DictReader(f))
    names = [r["dispatcher"] for r in table]
    assert names == [
        "dqn (report)",
        "auction",
        "fifo",
        "greedy",
        "hungarian",
        "random",
        "offline solver (upper bound)",
        "lower bound",
    ]
    assert all(r["seed"] == "1000" for r in table)
    assert [r["episodes"] for r in table] == ["3"] * 6 + ["1", "1"]
    for r in table[:6]:
        assert float(r["reward_ci95"]) >= 0 and math.isfinite(float(r["reward"]))
    # the offline solver's distance is no worse than its lower bound
    assert float(table[6]["norm_distance"]) >= float(table[7]["norm_distance"]) - 1e-9
    page = (out / "index.html").read_text()
    for ext in ("png", "svg"):
        assert (out / "figures" / f"2A5T_K5_N0_compare.{ext}").stat().st_size > 1000
        assert f"figures/2A5T_K5_N0_compare.{ext}" in page
    assert "comparison.md" in page and "dqn (report)" in (out / "comparison.md").read_text()


# ----------------------------------------------------------------------------- findings' rules


def _hand_run(a: int, k: int, n: int, curve: list[float]) -> object:
    """One seed's hand-made reward curve as a RunData (α = 1 below: the EMA is the curve)."""
    from fleetbid.experiments.report_data import RunData

    values = {c: np.ones((1, len(curve))) for c in METRIC_COLUMNS}
    values["reward"] = np.asarray([curve], dtype=np.float64)
    return RunData(
        run=f"{a}A20T_K{k}_N{n}",
        agents=a,
        tasks=20,
        lookahead=k,
        queue=n,
        preset="report",
        seeds=(0,),
        episodes=np.arange(len(curve), dtype=np.float64),
        values=values,
    )


def _bump(start: float, peak: float, end: float, at: int = 5, episodes: int = 20) -> list[float]:
    """``start``, a straight rise to ``peak`` at episode ``at``, a straight fall to ``end``."""
    up = np.linspace(start, peak, at + 1)
    down = np.linspace(peak, end, episodes - at)[1:]
    return [float(v) for v in np.concatenate([up, down])]


def test_findings__a_flat_curve_neither_improves_nor_collapses():
    from fleetbid.experiments.report_findings import findings

    # issue 21: initial 5552, peak 5552, final 5550 read as "K1 improves, peaks, deteriorates"
    flat = [
        _hand_run(4, 1, 0, _bump(5552.1, 5552.4, 5550.0)),
        _hand_run(4, 5, 0, _bump(5552.1, 5552.3, 5552.2)),
        _hand_run(4, 20, 0, _bump(5552.1, 5552.2, 5549.0)),  # the least "growth", by 0.02 pt
        _hand_run(4, 5, 4, _bump(5552.1, 5552.4, 5551.9)),
    ]
    verdicts = {f.key: f.verdict for f in findings(flat, alpha=1.0)}
    assert verdicts["k1_peaks"] == "does not reproduce"
    assert verdicts["k20_least"] == "does not reproduce"
    assert verdicts["n4_collapses"] == "does not reproduce"
    text = {f.key: f for f in findings(flat, alpha=1.0)}
    assert "within the margin" in text["k20_least"].numbers[0]
    assert "1%" in text["k1_peaks"].rule and "1%" in text["n4_collapses"].rule

    # the same rules on curves that do move: a real rise and fall passes each of them
    moving = [
        _hand_run(4, 1, 0, _bump(5000.0, 5600.0, 5300.0)),
        _hand_run(4, 5, 0, _bump(5000.0, 5400.0, 5400.0, at=19)),
        _hand_run(4, 20, 0, _bump(5000.0, 5100.0, 5100.0, at=19)),
        _hand_run(4, 5, 4, _bump(5000.0, 5200.0, 4800.0)),
    ]
    verdicts = {f.key: f.verdict for f in findings(moving, alpha=1.0)}
    assert verdicts["k1_peaks"] == "reproduces"
    assert verdicts["k20_least"] == "reproduces"
    assert verdicts["n4_collapses"] == "reproduces"
