"""``fleetbid sweep``: train a grid of runs (SPEC §7), resumably, into one tidy results table.

A sweep folder ``DIR`` holds:

- ``sweep.json``: format and version, the grid, preset, seeds, fleetbid version, start and finish
  times and every run's status (``pending``, ``done``, or ``failed`` with the error text);
- ``runs/{name}/``: each run's ``fleetbid train`` folder
  (:func:`fleetbid.learn.runner.run_training`);
- ``results.parquet`` and ``results.csv``: one row per run × seed × episode, the columns of
  :data:`fleetbid.contracts.runs.RESULT_COLUMNS` (:mod:`.results`).

The grid is planned here; the work goes to a backend: :func:`run_local` (worker processes on
this machine, the default) or :func:`fleetbid.experiments.sweep_ray.run_ray` (one Ray task per
run). Both run :func:`fleetbid.experiments.train_task.train_run`, so a run's results do not
depend on the backend. The grid and its plan are :mod:`.grid`, the results table
:mod:`.results`, the folder's formats :mod:`fleetbid.contracts.runs`.

What is batched: the seeds of a run are trained side by side in one compiled program (the
trainer's seed ``vmap``), and so are the runs that differ only in N (``merge``, the default:
:func:`fleetbid.learn.runner.run_group`, one backend task per group; measured faster, see
``docs/sweeps.md``); different tasks go to different processes, one per core. With ``merge``
every run is trained in the batched program, even one alone, so a run's results do not depend
on which runs share its program.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from fleetbid.contracts.errors import ConfigError
from fleetbid.contracts.runs import (
    CHECKPOINT,
    CONFIG,
    GRID_KEYS,
    METRICS_CSV,
    RESULTS_CSV,
    RESULTS_PARQUET,
    SUMMARY,
    SWEEP_FILE,
    SWEEP_FORMAT,
    SWEEP_VERSION,
    SweepFileError,
    episodes_of,
    has_policy,
    seed_dir,
    write_json_atomic,
)
from fleetbid.contracts.runs import read_sweep as read_sweep_file
from fleetbid.experiments.grid import Plan, make_grid
from fleetbid.experiments.results import write_results
from fleetbid.experiments.train_task import train_run
from fleetbid.experiments.worker import setup_worker
from fleetbid.learn.config import PRESETS, DQNConfig, mergeable_key, parse_overrides, parse_seeds

FORMAT = SWEEP_FORMAT
VERSION = SWEEP_VERSION


def _now() -> str:
    return dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def read_sweep(out: Path) -> dict[str, Any] | None:
    """``DIR/sweep.json`` if there is one; ``ConfigError`` if it is of another format/version."""
    try:
        return read_sweep_file(out)
    except SweepFileError as exc:
        path = exc.path
        if exc.problem == "unreadable":
            raise ConfigError("--out", f"{path} cannot be read ({exc.detail})") from None
        if exc.problem == "not_sweep":
            raise ConfigError("--out", f"{path} is not a {FORMAT} file") from None
        raise ConfigError(
            "--out",
            f"{out} holds results of format {exc.fmt!r} version {exc.version!r}; this fleetbid "
            f"reads {FORMAT} version {VERSION} (use another --out)",
        ) from None


def run_state(folder: Path, cfg: Any) -> str:
    """``done`` (policy and every seed's metrics complete), ``partial`` (a checkpoint of this
    configuration to resume from), ``fresh`` (nothing usable) — or ``ConfigError`` when the
    folder holds a run of another configuration."""
    config_path = folder / CONFIG
    if not config_path.is_file():
        return "fresh"
    try:
        saved = json.loads(config_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return "fresh"
    planned = json.loads(json.dumps(cfg.to_json()))
    if saved != planned:
        diff = sorted(k for k in set(saved) | set(planned) if saved.get(k) != planned.get(k))
        shown = ", ".join(f"{k}={saved.get(k)!r} (now {planned.get(k)!r})" for k in diff[:3])
        raise ConfigError(
            "--out", f"{folder} holds a run of another configuration: {shown}; use another --out"
        )
    complete = all(
        episodes_of(seed_dir(folder, s) / METRICS_CSV) == list(range(cfg.episodes))
        for s in cfg.seeds
    )
    exported = has_policy(folder)
    if complete and exported and (folder / SUMMARY).is_file():
        return "done"
    if (folder / CHECKPOINT).is_file():
        return "partial"
    return "fresh"


# --------------------------------------------------------------------------- the sweep


Backend = Callable[[list[dict[str, Any]], Callable[[dict[str, Any]], None]], None]


def run_local(workers: int, max_retries: int = 1) -> Backend:
    """Worker processes on this machine (``spawn``: JAX does not survive ``fork``), one run each
    at a time; a worker that dies is replaced and its runs tried again up to ``max_retries``.

    Ctrl-C reaches the workers too (one process group): ``run_training`` then writes the
    checkpoint of its last chunk, which is where a later sweep resumes the run.
    """

    def backend(tasks: list[dict[str, Any]], on_result: Callable[[dict[str, Any]], None]) -> None:
        todo = list(tasks)
        attempts: dict[str, int] = {}
        ctx = multiprocessing.get_context("spawn")
        while todo:
            n = max(1, min(workers, len(todo)))
            pool = ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=setup_worker)
            futures: dict[Future[dict[str, Any]], dict[str, Any]] = {
                pool.submit(train_run, t): t for t in todo
            }
            todo = []
            try:
                pending = set(futures)
                while pending:
                    finished, pending = wait(pending, return_when="FIRST_COMPLETED")
                    for fut in finished:
                        task = futures[fut]
                        try:
                            on_result(fut.result())
                        except BrokenProcessPool as exc:
                            attempts[task["name"]] = attempts.get(task["name"], 0) + 1
                            if attempts[task["name"]] > max_retries:
                                on_result(_crashed(task, f"worker process died ({exc})"))
                            else:
                                todo.append(_resumable(task))
            except BaseException:
                pool.shutdown(wait=True, cancel_futures=True)
                raise
            pool.shutdown(wait=True)

    return backend


def _crashed(task: dict[str, Any], error: str) -> dict[str, Any]:
    return {"name": task["name"], "status": "failed", "error": error, "wall_s": 0.0}


def _resumable(task: dict[str, Any]) -> dict[str, Any]:
    """``task`` (a run or a group) with ``resume`` set where a checkpoint is now there."""
    if "members" in task:
        return {**task, "members": [_resumable(m) for m in task["members"]]}
    return {**task, "resume": (Path(task["out"]) / CHECKPOINT).is_file()}


def group_tasks(tasks: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Merge the run tasks that differ only in N into group tasks (a run alone stays a run
    task, marked ``batched``); longest first."""
    groups: dict[str, list[dict[str, Any]]] = {}
    out = []
    for t in tasks:
        key = mergeable_key(DQNConfig.from_json(t["config"]))
        groups.setdefault(key, []).append(t)
    for members in groups.values():
        if len(members) == 1:
            out.append({**members[0], "batched": True})
            continue
        members.sort(key=lambda m: m["config"]["queue"])
        stem = members[0]["name"].rsplit("_N", 1)[0]
        name = f"{stem}_N[{','.join(str(m['config']['queue']) for m in members)}]"
        out.append(
            {
                "name": name,
                "members": members,
                "device": members[0]["device"],
                "cost": sum(m["cost"] for m in members),  # (only orders the tasks)
            }
        )
    out.sort(key=lambda t: -t["cost"])
    return out


def run_sweep(
    plan: Plan,
    backend: Backend,
    backend_info: dict[str, Any],
    log: Callable[[str], None] = print,
    progress: Callable[[int, int, str], None] | None = None,
    device: str = "cpu",
) -> dict[str, Any]:
    """Plan, skip finished runs, train the rest on ``backend``, write ``sweep.json`` as runs
    finish and the results table at the end. Returns the final ``sweep.json`` object.

    ``progress(done, total, message)`` is called after each finished run (skipped ones count
    as finished at the start).
    """
    from fleetbid.contracts.version import __version__

    configs = plan.configs()
    old = read_sweep(plan.out)
    plan.out.mkdir(parents=True, exist_ok=True)
    states = {spec.name: run_state(plan.run_dir(spec), cfg) for spec, cfg in configs}
    old_runs = {r.get("name"): r for r in (old or {}).get("runs", []) if isinstance(r, dict)}
    runs: dict[str, dict[str, Any]] = {}
    for spec, cfg in configs:
        entry: dict[str, Any] = {
            "name": spec.name,
            **dataclasses.asdict(spec),
            "episodes": cfg.episodes,
            "status": "done" if states[spec.name] == "done" else "pending",
            "error": None,
            "wall_s": old_runs.get(spec.name, {}).get("wall_s"),
            "skipped": states[spec.name] == "done",
            "resumed_from": None,
        }
        runs[spec.name] = entry
    sweep: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "fleetbid_version": __version__,
        "grid": plan.grid.to_json(),
        "grid_source": plan.grid_source,
        "runs_count": len(configs),
        "preset": plan.preset,
        "seeds": list(plan.seeds),
        "episodes": plan.episodes,
        "overrides": dict(plan.overrides),
        **backend_info,
        "merge": plan.merge,
        "started": _now(),
        "finished": None,
        "first_started": (old or {}).get("first_started") or (old or {}).get("started") or _now(),
        "runs": list(runs.values()),
        "results": None,
    }
    path = plan.out / SWEEP_FILE
    write_json_atomic(path, sweep)

    first_cfg = configs[0][1]
    common = {k: v for k, v in first_cfg.to_json().items() if k not in (*GRID_KEYS, "episodes")}
    log(
        f"fleetbid sweep: {len(configs)} runs ({plan.grid_source}: "
        + " × ".join(f"{k} {list(getattr(plan.grid, k))}" for k in GRID_KEYS)
        + f") preset={plan.preset} seeds={','.join(map(str, plan.seeds))} out={plan.out} "
        + " ".join(f"{k}={v}" for k, v in backend_info.items())
    )
    log("config (every run): " + " ".join(f"{k}={v}" for k, v in common.items()))
    skipped = [n for n, s in states.items() if s == "done"]
    if skipped:
        log(f"{len(skipped)} finished runs skipped: {', '.join(skipped)}")
    tasks: list[dict[str, Any]] = []
    for spec, cfg in configs:
        if states[spec.name] == "done":
            continue
        tasks.append(
            {
                "name": spec.name,
                "config": cfg.to_json(),
                "out": str(plan.run_dir(spec)),
                "resume": states[spec.name] == "partial",
                "device": device,
                "cost": _cost(cfg),
            }
        )
    # longest first: the last runs to start are the short ones, so the workers finish together
    tasks.sort(key=lambda t: -t["cost"])
    total = len(configs)
    finished = len(skipped)
    if progress is not None:
        progress(finished, total, "")

    if plan.merge:
        tasks = group_tasks(tasks)
    group_of = {t["name"]: [m["name"] for m in t["members"]] for t in tasks if "members" in t}

    def on_result(res: dict[str, Any]) -> None:
        if "members" in res:
            for member in res["members"]:
                on_run({**member, "group": res["name"]})
        elif res["name"] in group_of:  # the whole group failed (its worker died)
            for name in group_of[res["name"]]:
                on_run({**res, "name": name})
        else:
            on_run(res)

    def on_run(res: dict[str, Any]) -> None:
        nonlocal finished
        entry = runs[res["name"]]
        entry.update(status=res["status"], error=res.get("error"), wall_s=res.get("wall_s"))
        entry["resumed_from"] = res.get("resumed_from")
        entry["group"] = res.get("group")  # the runs trained in one program with this one
        finished += 1
        write_json_atomic(path, sweep)
        how = f"resumed from episode {res['resumed_from']}, " if res.get("resumed_from") else ""
        if res["status"] == "done":
            message = f"run {res['name']}: done ({how}{res.get('wall_s', 0):.1f} s)"
        else:
            message = f"run {res['name']}: FAILED: {res.get('error')}"
        if progress is None or res["status"] != "done":
            log(message)
        if progress is not None:
            progress(finished, total, message)

    for t in tasks:
        for m in t.get("members") or [t]:
            group = f" (one program: {t['name']})" if "members" in t else ""
            log(
                f"run {m['name']}: episodes={m['config']['episodes']} "
                f"seeds={','.join(map(str, plan.seeds))}"
                + (" (resume)" if m["resume"] else "")
                + group
            )
    if tasks:
        backend(tasks, on_result)
    table = write_results(plan.out, configs)
    sweep["finished"] = _now()
    sweep["results"] = {"parquet": RESULTS_PARQUET, "csv": RESULTS_CSV, "rows": table.num_rows}
    write_json_atomic(path, sweep)
    return sweep


def _cost(cfg: Any) -> float:
    """A rough relative cost of a run (environment steps × agents), to order the work."""
    return float(cfg.episodes * cfg.tasks * (1 + cfg.agents * cfg.lookahead / 20) / cfg.agents)


# --------------------------------------------------------------------------- the command


def command(
    *,
    grid: str | None,
    lists: dict[str, str | None],
    preset: str,
    seeds: str,
    episodes: int | None,
    overrides: Sequence[str],
    out: Path,
    backend: str,
    address: str,
    workers: int,
    max_retries: int,
    device: str,
    console: Any,
    merge: bool = True,
) -> dict[str, Any]:
    """``fleetbid sweep``: parse the flags, run the sweep with a Rich progress bar on
    ``console`` (plain lines when it is not a terminal), return ``sweep.json``'s object."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    if backend not in ("local", "ray"):
        raise ConfigError("--backend", f"unknown backend {backend!r} (known: local, ray)")
    if workers < 1:
        raise ConfigError("--workers", f"must be >= 1, got {workers}")
    if max_retries < 0:
        raise ConfigError("--max-retries", f"must be >= 0, got {max_retries}")
    if device not in ("cpu", "gpu", "auto"):
        raise ConfigError("--device", f"unknown device {device!r} (known: cpu, gpu, auto)")
    if episodes is not None and episodes < 1:
        raise ConfigError("--episodes", f"must be >= 1, got {episodes}")
    plan = Plan(
        grid=make_grid(grid, lists),
        preset=preset,
        seeds=parse_seeds(seeds),
        episodes=episodes,
        overrides=parse_overrides(list(overrides)),
        out=out,
        grid_source=grid if grid is not None else "flags",
        merge=merge,
    )
    if preset not in PRESETS:
        raise ConfigError("--preset", f"unknown preset {preset!r} (known: {', '.join(PRESETS)})")
    plan.configs()  # every run's configuration is valid before anything starts
    read_sweep(out)  # another format: exit 2 before connecting anywhere
    if backend == "ray":
        from fleetbid.experiments.sweep_ray import run_ray

        run = run_ray(address, max_retries=max_retries)
        info: dict[str, Any] = {"backend": "ray", "address": address}
    else:
        run = run_local(workers, max_retries=max_retries)
        info = {"backend": "local", "workers": workers}
    bar = Progress(
        TextColumn("[bold]sweep"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("runs  {task.fields[last]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=True,
        disable=not console.is_terminal,
    )

    def log(message: str) -> None:
        (bar.console if console.is_terminal else console).print(message, highlight=False)

    with bar:
        task = bar.add_task("sweep", total=len(plan.grid.runs()), last="")

        def progress(done: int, total: int, message: str) -> None:
            bar.update(task, completed=done, total=total, last=message)
            if message and not console.is_terminal:
                console.print(f"[{done}/{total}] {message}", highlight=False)

        return run_sweep(plan, run, info, log=log, progress=progress, device=device)
