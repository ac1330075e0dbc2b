"""``fleetbid sweep``: train a grid of runs (SPEC §7), resumably, into one tidy results table.

A sweep folder ``DIR`` holds:

- ``sweep.json``: format and version, the grid, preset, seeds, fleetbid version, start and finish
  times and every run's status (``pending``, ``done``, or ``failed`` with the error text);
- ``runs/{name}/``: each run's ``fleetbid train`` folder (:func:`fleetbid.learn.dqn.run_training`);
- ``results.parquet`` and ``results.csv``: one row per run × seed × episode, the columns of
  :data:`RESULT_KEYS` followed by :data:`fleetbid.learn.dqn.METRIC_COLUMNS`.

The grid is planned here; the work goes to a backend: :func:`run_local` (worker processes on
this machine, the default) or :func:`fleetbid.experiments.sweep_ray.run_ray` (one Ray task per
run). Both run :func:`train_run`, so a run's results do not depend on the backend.

What is batched: the seeds of a run are trained side by side in one compiled program (the
trainer's seed ``vmap``), and so are the runs that differ only in N (``merge``, the default:
:func:`fleetbid.learn.dqn.run_group`, one backend task per group; measured faster, see
``docs/sweeps.md``); different tasks go to different processes, one per core. With ``merge``
every run is trained in the batched program, even one alone, so a run's results do not depend
on which runs share its program.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime as dt
import json
import math
import multiprocessing
import os
import shutil
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from fleetbid.contracts.errors import ConfigError
from fleetbid.experiments.worker import setup_worker

FORMAT = "fleetbid-sweep"
VERSION = 1
SWEEP_FILE = "sweep.json"
RUNS_DIR = "runs"
RESULTS_PARQUET = "results.parquet"
RESULTS_CSV = "results.csv"
GRID_KEYS = ("agents", "tasks", "lookahead", "queue")
#: The first columns of the results table; the metric columns of ``dqn.METRIC_COLUMNS`` follow.
RESULT_KEYS = ("run", "agents", "tasks", "lookahead", "queue", "preset", "seed")
#: Columns of the results table stored as integers (the rest are float64).
INT_COLUMNS = frozenset(
    {"agents", "tasks", "lookahead", "queue", "seed", "episode", "updates", "transitions"}
    | {"env_steps"}
)
#: Fields of the run configuration the grid and the sweep's own flags set (not ``--set``).
PLANNED_FIELDS = frozenset({*GRID_KEYS, "preset", "seeds", "episodes"})


# --------------------------------------------------------------------------- the grid


@dataclasses.dataclass(frozen=True)
class Grid:
    """The values of each grid key; the runs are their product, in the order A, M, K, N."""

    agents: tuple[int, ...]
    tasks: tuple[int, ...]
    lookahead: tuple[int, ...]
    queue: tuple[int, ...]

    def runs(self) -> list[RunSpec]:
        return [
            RunSpec(a, m, k, n)
            for a in self.agents
            for m in self.tasks
            for k in self.lookahead
            for n in self.queue
        ]

    def to_json(self) -> dict[str, list[int]]:
        return {key: list(getattr(self, key)) for key in GRID_KEYS}


@dataclasses.dataclass(frozen=True)
class RunSpec:
    agents: int
    tasks: int
    lookahead: int
    queue: int

    @property
    def name(self) -> str:
        """The report's run name, ``{A}A{M}T_K{K}_N{N}`` (SPEC §7)."""
        return f"{self.agents}A{self.tasks}T_K{self.lookahead}_N{self.queue}"


#: The report's grid: A ∈ {4, 10, 20} × M ∈ {20, 1000} × K ∈ {1, 5, 10, 20} × N ∈ {0 … 4}.
REPORT_GRID = Grid(
    agents=(4, 10, 20), tasks=(20, 1000), lookahead=(1, 5, 10, 20), queue=(0, 1, 2, 3, 4)
)
#: Without ``--grid``: ``fleetbid train``'s defaults, one run (list flags replace keys).
DEFAULT_GRID = Grid(agents=(4,), tasks=(20,), lookahead=(5,), queue=(0,))


def _int_values(where: str, key: str, value: Any) -> tuple[int, ...]:
    items = value if isinstance(value, list) else [value]
    out = []
    for item in items:
        if isinstance(item, bool) or not isinstance(item, int):
            raise ConfigError(
                where, f"{key}: expected an integer or a list of integers, got {value!r}"
            )
        out.append(item)
    if not out:
        raise ConfigError(where, f"empty grid: {key} has no values")
    if len(set(out)) != len(out):
        raise ConfigError(where, f"{key}: a value is listed twice in {out}")
    return tuple(out)


def grid_from_mapping(data: Any, where: str) -> Grid:
    """A grid from ``{"agents": [4, 10], "tasks": 20, …}``; missing keys keep the defaults."""
    if not isinstance(data, dict) or not data:
        raise ConfigError(
            where, "empty grid: expected a mapping of agents, tasks, lookahead, queue"
        )
    unknown = sorted(str(k) for k in data if k not in GRID_KEYS)
    if unknown:
        raise ConfigError(where, f"unknown grid key {unknown[0]!r} (known: {', '.join(GRID_KEYS)})")
    values = {k: _int_values(where, k, v) for k, v in data.items()}
    return dataclasses.replace(DEFAULT_GRID, **values)


def load_grid(text: str) -> Grid:
    """``report`` or a YAML/JSON grid file (``--grid``)."""
    if text == "report":
        return REPORT_GRID
    path = Path(text)
    if path.suffix.lower() not in (".yaml", ".yml", ".json"):
        raise ConfigError("--grid", f"expected 'report' or a .yaml/.json file, got {text!r}")
    try:
        raw = path.read_text()
    except FileNotFoundError:
        raise ConfigError("--grid", f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError("--grid", f"{path}: cannot be read ({exc})") from None
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(raw)
        else:
            import yaml

            data = yaml.safe_load(raw)
    except Exception as exc:  # yaml.YAMLError, json.JSONDecodeError
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ConfigError(
            "--grid", f"{path}: not valid {path.suffix[1:].upper()} ({first})"
        ) from None
    return grid_from_mapping(data, f"--grid {path}")


def parse_list(flag: str, text: str) -> tuple[int, ...]:
    """``"4,10"`` → ``(4, 10)`` for a list flag such as ``--agents``."""
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ConfigError(flag, f"expected a comma list of integers, got {text!r}") from None
    return _int_values(flag, flag.lstrip("-"), values)


def make_grid(grid: str | None, lists: dict[str, str | None]) -> Grid:
    """``--grid`` (or the default single run) with the list flags replacing its keys."""
    base = DEFAULT_GRID if grid is None else load_grid(grid)
    values = {k: parse_list(f"--{k}", v) for k, v in lists.items() if v is not None}
    return dataclasses.replace(base, **values)


# --------------------------------------------------------------------------- the plan


@dataclasses.dataclass(frozen=True)
class Plan:
    """One sweep: the grid's runs and the settings every run shares."""

    grid: Grid
    preset: str
    seeds: tuple[int, ...]
    episodes: int | None  # None: the preset's (report: 1000 for 20 tasks, 50 for 1000)
    overrides: dict[str, Any]  # further DQNConfig fields (``--set``)
    out: Path
    grid_source: str = "flags"
    merge: bool = True  # runs that differ only in N train in one program

    def configs(self) -> list[tuple[RunSpec, Any]]:
        """Each run's :class:`~fleetbid.learn.dqn.DQNConfig` (bad values: ``ConfigError``)."""
        from fleetbid.learn import dqn

        planned = sorted(PLANNED_FIELDS & set(self.overrides))
        if planned:
            raise ConfigError("--set", f"{planned[0]} is set by the sweep's own flags, not --set")
        out = []
        for spec in self.grid.runs():
            # One seed: the trainer's greedy validation would pick nothing (it chooses the
            # exported seed) and `fleetbid report` evaluates on held-out episodes itself; for
            # the 1000-task runs it took longer than the training. `--set val_episodes=N`.
            values = {
                **({"val_episodes": 0} if len(self.seeds) == 1 else {}),
                **self.overrides,
                "episodes": self.episodes,
                "seeds": self.seeds,
            }
            values.update(dataclasses.asdict(spec))
            try:
                cfg = dqn.make_config(self.preset, **values)
            except ConfigError as exc:
                raise ConfigError(f"run {spec.name}", f"{exc.field}: {exc.reason}") from None
            out.append((spec, cfg))
        return out

    def run_dir(self, spec: RunSpec) -> Path:
        return self.out / RUNS_DIR / spec.name


def _now() -> str:
    return dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _write_json(path: Path, obj: dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1) + "\n")
    os.replace(tmp, path)


def read_sweep(out: Path) -> dict[str, Any] | None:
    """``DIR/sweep.json`` if there is one; ``ConfigError`` if it is of another format/version."""
    path = out / SWEEP_FILE
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError("--out", f"{path} cannot be read ({exc})") from None
    if not isinstance(data, dict):
        raise ConfigError("--out", f"{path} is not a {FORMAT} file")
    fmt, version = data.get("format"), data.get("version")
    if fmt != FORMAT or version != VERSION:
        raise ConfigError(
            "--out",
            f"{out} holds results of format {fmt!r} version {version!r}; this fleetbid reads "
            f"{FORMAT} version {VERSION} (use another --out)",
        )
    return data


def _csv_episodes(path: Path) -> list[int]:
    try:
        with path.open(newline="") as f:
            rows = list(csv.reader(f))[1:]
        return [int(r[0]) for r in rows if r]
    except (OSError, ValueError, IndexError):
        return []


def run_state(folder: Path, cfg: Any) -> str:
    """``done`` (policy and every seed's metrics complete), ``partial`` (a checkpoint of this
    configuration to resume from), ``fresh`` (nothing usable) — or ``ConfigError`` when the
    folder holds a run of another configuration."""
    from fleetbid.learn import dqn

    config_path = folder / dqn.CONFIG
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
        _csv_episodes(folder / f"seed_{s}" / "metrics.csv") == list(range(cfg.episodes))
        for s in cfg.seeds
    )
    exported = all((folder / name).is_file() for name in ("policy.json", "policy.npz"))
    if complete and exported and (folder / dqn.SUMMARY).is_file():
        return "done"
    if (folder / dqn.CHECKPOINT).is_file():
        return "partial"
    return "fresh"


# --------------------------------------------------------------------------- one run


_DEVICE: str | None = None


def _start_episode(cfg: Any, out: Path, resume: bool) -> int:
    """The episode a run continues from: its checkpoint's, or 0 (the folder is cleared) when
    there is none or it is corrupt or foreign."""
    from fleetbid.learn import dqn

    if resume:
        try:
            like = dqn.abstract_states(cfg)
            return int(dqn.load_checkpoint(out / dqn.CHECKPOINT, like).episode[0])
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
    runs that differ only in N, trained in one program (:func:`fleetbid.learn.dqn.run_group`;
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
        from fleetbid.learn import dqn

        if _DEVICE is None:
            _DEVICE = dqn.select_device(task.get("device", "cpu"))
        configs = [dqn.DQNConfig.from_json(m["config"]) for m in members]
        by_start: dict[int, list[int]] = {}
        for i, (m, cfg) in enumerate(zip(members, configs, strict=True)):
            start = _start_episode(cfg, Path(m["out"]), bool(m.get("resume")))
            results[i]["resumed_from"] = start if start > 0 else None
            by_start.setdefault(start, []).append(i)
        for start, idx in sorted(by_start.items()):
            t1 = time.perf_counter()
            try:
                dqn.run_group(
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
    from fleetbid.learn import dqn

    if "members" in task:
        return {**task, "members": [_resumable(m) for m in task["members"]]}
    return {**task, "resume": (Path(task["out"]) / dqn.CHECKPOINT).is_file()}


def group_tasks(tasks: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Merge the run tasks that differ only in N into group tasks (a run alone stays a run
    task, marked ``batched``); longest first."""
    from fleetbid.learn import dqn

    groups: dict[str, list[dict[str, Any]]] = {}
    out = []
    for t in tasks:
        key = dqn.mergeable_key(dqn.DQNConfig.from_json(t["config"]))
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
    from fleetbid import __version__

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
    _write_json(path, sweep)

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
    tasks = []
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
        _write_json(path, sweep)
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
    _write_json(path, sweep)
    return sweep


def _cost(cfg: Any) -> float:
    """A rough relative cost of a run (environment steps × agents), to order the work."""
    return float(cfg.episodes * cfg.tasks * (1 + cfg.agents * cfg.lookahead / 20) / cfg.agents)


# --------------------------------------------------------------------------- the results table


def result_columns() -> tuple[str, ...]:
    from fleetbid.learn import dqn

    return (*RESULT_KEYS, *dqn.METRIC_COLUMNS)


def _number(text: str, integer: bool) -> float | int:
    if integer:
        return int(float(text))
    return float(text) if text not in ("", None) else math.nan


def results_rows(out: Path, configs: Iterable[tuple[RunSpec, Any]]) -> list[dict[str, Any]]:
    """The table's rows: every finished run × seed × episode, in grid order."""
    from fleetbid.learn import dqn

    rows: list[dict[str, Any]] = []
    for spec, cfg in configs:
        folder = out / RUNS_DIR / spec.name
        for seed in cfg.seeds:
            path = folder / f"seed_{seed}" / "metrics.csv"
            if _csv_episodes(path) != list(range(cfg.episodes)):
                continue  # not finished (failed or interrupted): not in the table
            with path.open(newline="") as f:
                for rec in csv.DictReader(f):
                    row: dict[str, Any] = {
                        "run": spec.name,
                        **dataclasses.asdict(spec),
                        "preset": cfg.preset,
                        "seed": seed,
                    }
                    for col in dqn.METRIC_COLUMNS:
                        row[col] = _number(rec.get(col, ""), col in INT_COLUMNS)
                    rows.append(row)
    return rows


def write_results(out: Path, configs: Sequence[tuple[RunSpec, Any]]) -> Any:
    """Write ``results.parquet`` and ``results.csv`` (atomically); returns the Arrow table."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = result_columns()
    rows = results_rows(out, configs)
    types = {c: pa.int64() if c in INT_COLUMNS else pa.float64() for c in columns}
    types["run"] = types["preset"] = pa.string()
    schema = pa.schema([(c, types[c]) for c in columns])
    table = pa.table({c: pa.array([r[c] for r in rows], type=types[c]) for c in columns}, schema)
    tmp = out / (RESULTS_PARQUET + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, out / RESULTS_PARQUET)
    tmp = out / (RESULTS_CSV + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in rows:
            w.writerow([r[c] for c in columns])
    os.replace(tmp, out / RESULTS_CSV)
    return table


def same_results(a: Any, b: Any, ignore: Sequence[str] = ("wall_time_s",)) -> bool:
    """Two results tables (Arrow) hold the same values, NaN equal to NaN, the ``ignore``
    columns (the wall times: they differ between any two runs) aside."""
    import numpy as np

    if a.column_names != b.column_names or a.num_rows != b.num_rows:
        return False
    for col in a.column_names:
        if col not in ignore:
            x, y = a.column(col).to_numpy(), b.column(col).to_numpy()
            if not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
                return False
    return True


def read_results(out: Path) -> Any:
    """``DIR/results.parquet`` as an Arrow table."""
    import pyarrow.parquet as pq

    return pq.read_table(out / RESULTS_PARQUET)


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

    from fleetbid.learn import dqn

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
        seeds=dqn.parse_seeds(seeds),
        episodes=episodes,
        overrides=dqn.parse_overrides(list(overrides)),
        out=out,
        grid_source=grid if grid is not None else "flags",
        merge=merge,
    )
    if preset not in dqn.PRESETS:
        raise ConfigError(
            "--preset", f"unknown preset {preset!r} (known: {', '.join(dqn.PRESETS)})"
        )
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
