"""One task of a sweep, what every backend runs in its own process: train (or resume) a run,
or a group of runs that differ only in N, and report how it went.

The learner is imported inside :func:`train_run`, after the worker's set-up
(:mod:`fleetbid.experiments.worker`) has fixed XLA's flags.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path
from typing import Any

from fleetbid.contracts.errors import ConfigError
from fleetbid.contracts.runs import CHECKPOINT

_DEVICE: str | None = None


def _start_episode(cfg: Any, out: Path, resume: bool) -> int:
    """The episode a run continues from: its checkpoint's, or 0 (the folder is cleared) when
    there is none or it is corrupt or foreign."""
    from fleetbid.learn.run_folder import load_checkpoint
    from fleetbid.learn.trainer import abstract_states

    if resume:
        try:
            like = abstract_states(cfg)
            return int(load_checkpoint(out / CHECKPOINT, like).episode[0])
        except ConfigError:  # a corrupt or foreign checkpoint: train this run again
            pass
    if out.is_dir():
        shutil.rmtree(out)
    return 0


def train_run(task: dict[str, Any]) -> dict[str, Any]:
    """Train (or resume) one run, or one group of runs; what every backend runs, in its own
    process.

    ``task``: ``name``, ``config`` (``DQNConfig.to_json()``), ``out`` (the run folder),
    ``resume`` (whether a checkpoint of this configuration is there), ``device`` and ``batched``
    (train in the batched program even alone). Returns ``{"name", "status": "done" | "failed",
    "error", "wall_s", "resumed_from", "pid"}``; an exception of the training is returned as a
    failed status, not raised. A group task has ``members`` (run tasks) instead of a config:
    runs that differ only in N, trained in one program (:func:`fleetbid.learn.runner.run_group`;
    members resumed from different episodes in one program each); its result has one result
    per member under ``members``.
    """
    global _DEVICE
    t0 = time.perf_counter()
    members = task.get("members") or [task]
    results: list[dict[str, Any]] = []
    for m in members:
        results.append({"name": m["name"], "status": "failed", "error": None})
        results[-1].update(wall_s=0.0, resumed_from=None, pid=os.getpid())
    try:
        from fleetbid.learn.config import DQNConfig
        from fleetbid.learn.runner import run_group, select_device

        if _DEVICE is None:
            _DEVICE = select_device(task.get("device", "cpu"))
        configs = [DQNConfig.from_json(m["config"]) for m in members]
        by_start: dict[int, list[int]] = {}
        for i, (m, cfg) in enumerate(zip(members, configs, strict=True)):
            start = _start_episode(cfg, Path(m["out"]), bool(m.get("resume")))
            results[i]["resumed_from"] = start if start > 0 else None
            by_start.setdefault(start, []).append(i)
        for start, idx in sorted(by_start.items()):
            t1 = time.perf_counter()
            try:
                run_group(
                    [configs[i] for i in idx],
                    [Path(members[i]["out"]) for i in idx],
                    resume=start > 0,
                    log=lambda _m: None,
                    batched=bool(task.get("batched")) or None,
                )
                for i in idx:
                    results[i]["status"] = "done"
            except Exception as exc:
                for i in idx:
                    results[i]["error"] = f"{type(exc).__name__}: {exc}"
            for i in idx:
                results[i]["wall_s"] = round(time.perf_counter() - t1, 3)
    except Exception as exc:
        for r in results:
            r["error"] = r["error"] or f"{type(exc).__name__}: {exc}"
    if "members" not in task:
        results[0]["wall_s"] = round(time.perf_counter() - t0, 3)
        return results[0]
    return {
        "name": task["name"],
        "status": "done" if all(r["status"] == "done" for r in results) else "failed",
        "error": next((r["error"] for r in results if r["error"]), None),
        "wall_s": round(time.perf_counter() - t0, 3),
        "pid": os.getpid(),
        "members": results,
    }
