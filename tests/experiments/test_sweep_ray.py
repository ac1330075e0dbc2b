"""``fleetbid sweep --backend ray`` against a real local Ray cluster started by ``ray start``.

The cluster runs on 127.0.0.1 with its own ports and temporary folder
(:class:`fleetbid.experiments.sweep_ray.LocalCluster`) and is stopped afterwards, with a check
that none of its processes is left. If Ray cannot start the test is skipped with the reason,
unless ``FLEETBID_REQUIRE_SERVICES`` is set: then it fails.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from fleetbid.cli import main
from fleetbid.experiments.sweep_ray import LocalCluster

REQUIRE = bool(os.environ.get("FLEETBID_REQUIRE_SERVICES"))
# 1 × 1 × 2 × 2 = 4 tiny runs in 2 Ray tasks (the runs that differ only in N share one)
TINY = ["--agents", "2", "--tasks", "6", "--lookahead", "1,2", "--queue", "0,1"]
RUNS = ["2A6T_K1_N0", "2A6T_K1_N1", "2A6T_K2_N0", "2A6T_K2_N1"]
TINY += ["--episodes", "4", "--set", "chunk=2", "--set", "val_episodes=0", "--seeds", "0,1"]


@pytest.fixture(scope="module")
def cluster() -> Iterator[LocalCluster]:
    c = LocalCluster(num_cpus=2)
    try:
        c.start()
    except (RuntimeError, OSError) as exc:
        if REQUIRE:
            pytest.fail(f"FLEETBID_REQUIRE_SERVICES is set but Ray did not start: {exc}")
        pytest.skip(f"Ray did not start: {exc}")
    with pytest.MonkeyPatch.context() as mp:  # the driver (this process) needs the token
        for name, value in c.client_env.items():
            mp.setenv(name, value)
        yield c
    c.stop()
    assert c.processes() == [], "the Ray cluster left processes behind"


def test_sweep_ray__same_results_as_local(cluster: LocalCluster, tmp_path: Path) -> None:
    on_ray, local = tmp_path / "ray", tmp_path / "local"
    argv = ["sweep", *TINY, "--backend", "ray", "--address", cluster.address, "--out", str(on_ray)]
    assert main(argv) == 0
    assert main(["sweep", *TINY, "--out", str(local)]) == 0
    meta = json.loads((on_ray / "sweep.json").read_text())
    assert meta["backend"] == "ray" and meta["address"] == cluster.address
    assert [(r["name"], r["status"]) for r in meta["runs"]] == [(n, "done") for n in RUNS]
    assert [r["group"] for r in meta["runs"]] == ["2A6T_K1_N[0,1]"] * 2 + ["2A6T_K2_N[0,1]"] * 2
    a, b = pq.read_table(on_ray / "results.parquet"), pq.read_table(local / "results.parquet")
    assert a.num_rows == b.num_rows == 4 * 2 * 4  # runs × seeds × episodes
    assert sorted(set(a.column("seed").to_pylist())) == [0, 1]
    assert a.column_names == b.column_names
    for col in a.column_names:  # bit for bit, every seed and metric (NaN: no loss yet)
        if col != "wall_time_s":
            x, y = a.column(col).to_numpy(), b.column(col).to_numpy()
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), col
    for run in RUNS:
        for f in ("policy.npz", "seed_1/metrics.csv", "seed_0/tasks.csv", "checkpoint.npz"):
            assert (on_ray / "runs" / run / f).is_file()
        policy = "runs/" + run + "/policy.npz"
        with np.load(on_ray / policy) as x, np.load(local / policy) as y:
            assert sorted(x.files) == sorted(y.files)
            assert all(np.array_equal(x[k], y[k]) for k in x.files)
    # a second sweep on the cluster finds everything finished
    assert main(argv) == 0
    meta = json.loads((on_ray / "sweep.json").read_text())
    assert all(r["skipped"] for r in meta["runs"])
