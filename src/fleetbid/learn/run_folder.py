"""The run folder of a training run on the training side: checkpoints, the per-seed logs
(``metrics.csv``, ``tasks.csv``, TensorBoard), ``config.json`` and ``summary.json``.

The names and columns of the folder are :mod:`fleetbid.contracts.runs` (the report, the sweep
and the dashboard read the same files); this module turns the trainer's arrays into them.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from fleetbid.contracts import runs
from fleetbid.contracts.errors import ConfigError
from fleetbid.contracts.runs import METRIC_COLUMNS as METRIC_COLUMNS  # re-exported
from fleetbid.contracts.runs import TASK_COLUMNS as TASK_COLUMNS
from fleetbid.learn.config import DQNConfig
from fleetbid.learn.tensorboard import ScalarWriter
from fleetbid.learn.trainer import EpisodeOut, TrainState, index
from fleetbid.sim import env
from fleetbid.sim.metrics import METRICS


def save_checkpoint(path: Path, ts: TrainState) -> None:
    """All seeds' training state (atomic: a temporary file, then a rename)."""
    leaves = jax.tree_util.tree_leaves(jax.device_get(ts))
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as f:
        arrays: dict[str, Any] = {f"leaf_{i:04d}": np.asarray(x) for i, x in enumerate(leaves)}
        np.savez(f, **arrays)
    os.replace(tmp, path)


def load_checkpoint(path: Path, like: TrainState) -> TrainState:
    """Read a checkpoint into the structure of ``like`` (arrays or :func:`abstract_states`);
    ``ConfigError`` if it is missing, corrupt or of another configuration."""
    where = "--resume"
    if not path.is_file():
        raise ConfigError(where, f"{path} is missing (no checkpoint to resume from)")
    leaves, treedef = jax.tree_util.tree_flatten(like)
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = [np.asarray(npz[f"leaf_{i:04d}"]) for i in range(len(leaves))]
            extra = len(npz.files) - len(leaves)
    except Exception as exc:  # zip, CRC, missing members: a corrupt or foreign file
        raise ConfigError(
            where, f"{path} is corrupt or not a fleetbid checkpoint ({exc})"
        ) from None
    if extra:
        raise ConfigError(where, f"{path} does not match this run's configuration")
    for i, (a, ref) in enumerate(zip(arrays, leaves, strict=True)):
        if a.shape != ref.shape or a.dtype != ref.dtype:
            raise ConfigError(
                where,
                f"{path}: array {i} is {a.dtype}{list(a.shape)}, expected "
                f"{ref.dtype}{list(ref.shape)} (checkpoint of another configuration?)",
            )
    return jax.tree_util.tree_unflatten(treedef, [jnp.asarray(a) for a in arrays])


def nan_mean(values: Sequence[float]) -> float:
    """The mean of the values that are not NaN; NaN if there are none."""
    arr = np.asarray(values, dtype=np.float64)
    arr = arr[~np.isnan(arr)]
    return float(arr.mean()) if arr.size else math.nan


def task_rows(final: env.EnvState, episode: int) -> list[list[int]]:
    """tasks.csv rows of one finished episode (report Tables 9–10)."""
    s = final
    rows = []
    for i in range(int(np.sum(s.inst.task_mask))):
        rows.append(
            [
                episode,
                int(s.inst.task_id[i]),
                *(int(v) for v in s.inst.task_start[i]),
                *(int(v) for v in s.inst.task_end[i]),
                int(s.inst.task_create[i]),
                int(s.inst.task_deadline[i]),
                int(s.inst.task_ability[i]),
                int(s.task_assign[i]),
                int(s.task_pickup[i]),
                int(s.task_complete[i]),
                int(s.task_agent[i]),
                *(int(v) for v in s.task_agent_pos[i]),
            ]
        )
    return rows


class RunLogs:
    """Per-seed TensorBoard writer, metrics.csv and tasks.csv of one run folder."""

    def __init__(self, out: Path, seeds: Sequence[int], keep_before: int | None) -> None:
        self.dirs = [runs.seed_dir(out, s) for s in seeds]
        self.writers: list[ScalarWriter] = []
        self.metrics: list[Any] = []
        self.tasks: list[Any] = []
        self._files: list[Any] = []
        for d in self.dirs:
            d.mkdir(parents=True, exist_ok=True)
            if keep_before is None:  # a fresh run: no events of an earlier run in the same folder
                for old in d.glob("events.out.tfevents.*"):
                    old.unlink()
            for name, cols in ((runs.METRICS_CSV, METRIC_COLUMNS), (runs.TASKS_CSV, TASK_COLUMNS)):
                path = d / name
                kept: list[list[str]] = []
                if keep_before is not None and path.is_file():
                    kept = [r for r in runs.data_rows(path) if int(r[0]) < keep_before]
                f = path.open("w", newline="")
                w = csv.writer(f)
                w.writerow(cols)
                w.writerows(kept)
                self._files.append(f)
                (self.metrics if name == runs.METRICS_CSV else self.tasks).append(w)
            self.writers.append(ScalarWriter(d))

    def write(
        self, seed_index: int, episode: int, row: dict[str, float], tasks: list[list[int]]
    ) -> None:
        self.metrics[seed_index].writerow([row.get(c, "") for c in METRIC_COLUMNS])
        self.tasks[seed_index].writerows(tasks)
        scalars = {f"charts/{m}": row[m] for m in METRICS}
        scalars["charts/epsilon"] = row["epsilon"]
        scalars["charts/wall_time_s"] = row["wall_time_s"]
        scalars["charts/env_steps"] = row["env_steps"]
        scalars["charts/transitions"] = row["transitions"]
        scalars["losses/td_loss"] = row["loss"]
        scalars["losses/q_values"] = row["q_mean"]
        self.writers[seed_index].add_scalars(scalars, episode)

    def flush(self) -> None:
        for f in self._files:
            f.flush()
        for w in self.writers:
            w.flush()

    def close(self) -> None:
        for f in self._files:
            f.close()
        for w in self.writers:
            w.close()


def log_chunk(
    logs: RunLogs,
    config: DQNConfig,
    outs: EpisodeOut,
    first: int,
    times: tuple[float, float],
) -> list[dict[str, float]]:
    """Write the chunk's episodes (``outs`` on the host, ``(S, C, …)``) to every seed's logs;
    returns each seed's row of the chunk's last episode. Wall times are spread over the chunk."""
    count = int(np.asarray(outs.epsilon).shape[1])
    t_start, t_end = times
    last = []
    for si in range(len(config.seeds)):
        for c in range(count):
            finals = index(index(outs.final, si), c)
            per = [env.metrics(index(finals, e)) for e in range(config.num_envs)]
            row: dict[str, float] = {m: nan_mean([p[m] for p in per]) for m in METRICS}
            row.update(
                episode=first + c,
                wall_time_s=t_start + (t_end - t_start) * (c + 1) / count,
                epsilon=float(outs.epsilon[si, c]),
                loss=float(outs.loss[si, c]),
                q_mean=float(outs.q_mean[si, c]),
                updates=int(outs.updates[si, c]),
                transitions=int(outs.transitions[si, c]),
                env_steps=int(outs.env_steps[si, c]),
            )
            logs.write(si, first + c, row, task_rows(index(finals, 0), first + c))
        last.append(row)
    logs.flush()
    return last


def write_config(out: Path, config: DQNConfig) -> None:
    """``out/config.json``: the run's configuration."""
    runs.write_json(out / runs.CONFIG, config.to_json())


def training_tail(dirs: Sequence[Path], tail: int) -> list[dict[str, float]]:
    """Each seed folder's means of the SPEC §4 metrics over its last ``tail`` episodes of
    ``metrics.csv`` (NaN episodes left out)."""
    out = []
    for d in dirs:
        cols = runs.read_columns(d / runs.METRICS_CSV)
        out.append({m: nan_mean([runs.number_or_nan(x) for x in cols[m][-tail:]]) for m in METRICS})
    return out


def write_summary(out: Path, summary: dict[str, Any]) -> None:
    """``out/summary.json`` (NaN kept: the summary of a run that completed no task has some)."""
    runs.write_json(out / runs.SUMMARY, summary, allow_nan=True)


def summary_json(summary: dict[str, Any]) -> dict[str, Any]:
    """The ``--json`` object of ``fleetbid train``: SPEC §8 keys plus the run's details.

    ``metrics`` are the greedy validation means of the exported policy (its seed),
    ``per_episode`` that seed's training episodes are in ``seed_S/metrics.csv``.
    """
    best = summary["policy_seed"]
    val = {v["seed"]: v for v in summary["validation"]}
    metrics = {m: val[best][m] for m in METRICS} if best in val else {}

    def clean(x: Any) -> Any:
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list):
            return [clean(v) for v in x]
        if isinstance(x, float) and not math.isfinite(x):
            return None
        return x

    return clean(
        {
            "scenario": summary["scenario"],
            "dispatcher": "dqn",
            "preset": summary["preset"],
            "episodes": summary["episodes"],
            "seed": summary["seeds"][0],
            "seeds": summary["seeds"],
            "metrics": metrics,
            **{k: v for k, v in summary.items() if k not in ("scenario", "preset", "episodes")},
        }
    )
