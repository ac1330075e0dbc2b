"""The host-side runner of DQN training: instances, the compiled chunks, logs, checkpoints,
greedy validation and the exported policy (:func:`run_training`, :func:`run_group`).

The program it runs is :func:`fleetbid.learn.trainer.make_trainer`; what it writes is the run
folder of :mod:`fleetbid.contracts.runs` (through :mod:`fleetbid.learn.run_folder`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from fleetbid.contracts import runs
from fleetbid.contracts.errors import ConfigError
from fleetbid.core import policy as core_policy
from fleetbid.learn import networks as nets
from fleetbid.learn.config import DQNConfig, mergeable_key
from fleetbid.learn.export import export_policy
from fleetbid.learn.run_folder import (
    RunLogs,
    load_checkpoint,
    log_chunk,
    nan_mean,
    save_checkpoint,
    training_tail,
    write_config,
    write_summary,
)
from fleetbid.learn.shaping import observe
from fleetbid.learn.trainer import env_shape, index, init_states, make_trainer
from fleetbid.sim import env
from fleetbid.sim.generator import generate
from fleetbid.sim.metrics import METRICS

Array = jax.Array


def select_device(name: str) -> str:
    """Make ``cpu``, ``gpu`` or ``auto`` (a GPU when JAX finds one) JAX's default device."""
    if name not in ("cpu", "gpu", "auto"):
        raise ConfigError("--device", f"unknown device {name!r} (known: cpu, gpu, auto)")
    if name == "cpu":
        jax.config.update("jax_platforms", "cpu")  # before JAX starts: no GPU memory taken
        jax.config.update("jax_default_device", jax.devices("cpu")[0])  # after: still CPU
        return "cpu"
    try:
        gpus = jax.devices("gpu")
    except RuntimeError:
        gpus = []
    if not gpus:
        if name == "gpu":
            raise ConfigError("--device", "JAX finds no GPU here (install jax[cuda]); use cpu")
        return "cpu (no GPU found)"
    jax.config.update("jax_default_device", gpus[0])
    return f"gpu ({gpus[0].device_kind})"


def episode_instances(config: DQNConfig, seed: int, first: int, count: int) -> env.InstanceArrays:
    """Episodes ``first … first+count-1`` of ``seed`` as ``(count, E, …)`` arrays.

    Env ``i`` of episode ``e`` plays generator episode ``e·E + i``; with ``same_task_set`` every
    episode keeps the task set of generator episode 0 and draws fresh initial positions.
    """
    cfg = config.env_config()
    task_episode = 0 if config.same_task_set else None
    e_n = config.num_envs
    insts = [
        generate(cfg, seed, e * e_n + i, task_episode=task_episode)
        for e in range(first, first + count)
        for i in range(e_n)
    ]
    stacked = env.stack_instances(insts, env_shape(config))  # batch axis trailing
    return jax.tree_util.tree_map(
        lambda x: np.moveaxis(np.asarray(x), -1, 0).reshape((count, e_n, *x.shape[:-1])), stacked
    )


def seeds_instances(config: DQNConfig, first: int, count: int) -> env.InstanceArrays:
    per_seed = [episode_instances(config, s, first, count) for s in config.seeds]
    return jax.tree_util.tree_map(lambda *xs: jnp.asarray(np.stack(xs)), *per_seed)


@dataclasses.dataclass
class ChunkReport:
    """What the progress display gets after each chunk."""

    episode: int  # episodes done
    total: int
    reward: float  # mean episode reward of the chunk's last episode, over seeds
    epsilon: float
    leadtime: float


def greedy_policy(spec: nets.NetSpec, params: nets.Params, observation: str) -> env.Policy:
    """The ε = 0 bidder as an :data:`fleetbid.sim.env.Policy` (exact network evaluation)."""

    def policy(key: Array, v: env.View) -> Array:
        obs, ok = observe(v, observation)
        q = nets.q_exact(spec, params, obs)
        return core_policy.decode(jnp, q, ok, spec.decoding).astype(jnp.int32)

    return policy


def validate(config: DQNConfig, spec: nets.NetSpec, params: Any) -> list[dict[str, float]]:
    """Greedy §4 means of each seed's network on ``val_episodes`` fresh episodes of val_seed."""
    cfg = config.env_config()
    inst, p = env.generate_batch(cfg, config.val_seed, config.val_episodes, shape=env_shape(config))
    inst, p = env.to_leading(inst), env.to_leading(p)
    # a layout's tables are shared by the batch (no batch axis): not mapped
    p_axes = dataclasses.replace(p, lookahead=0, queue=0, max_steps=0, floor=None)  # type: ignore[arg-type]

    def one(params: nets.Params) -> env.EnvState:
        pol = greedy_policy(spec, params, config.observation)
        state = jax.vmap(env.reset, in_axes=(0, p_axes))(inst, p)
        keys = jax.random.split(jax.random.PRNGKey(0), config.val_episodes)
        return jax.vmap(lambda s, k: env.run_episode(pol, s, k))(state, keys)

    finals = jax.device_get(jax.jit(jax.vmap(one))(params))
    out = []
    for i in range(len(config.seeds)):
        seed_finals = index(finals, i)
        per = [env.metrics(index(seed_finals, e)) for e in range(config.val_episodes)]
        out.append({m: nan_mean([e[m] for e in per]) for m in METRICS})
    return out


def describe(config: DQNConfig) -> str:
    """The configuration, one ``key=value`` per field, as printed at the start of a run."""
    return " ".join(f"{k}={v}" for k, v in config.to_json().items())


def run_training(
    config: DQNConfig,
    out: Path,
    resume: bool = False,
    on_chunk: Callable[[ChunkReport], None] | None = None,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Train (or continue) the run in ``out``; write logs, checkpoint, policy; return a summary.

    A ``KeyboardInterrupt`` writes the checkpoint of the last finished chunk before it is
    re-raised, so ``resume=True`` continues the run exactly.
    """
    return run_group([config], [out], resume=resume, on_chunk=on_chunk, log=log)[0]


def _members(tree: Any, lo: int, hi: int) -> Any:
    return jax.tree_util.tree_map(lambda x: x[lo:hi], tree)


def _concat(trees: Sequence[Any]) -> Any:
    if len(trees) == 1:
        return trees[0]
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *trees)


def run_group(
    configs: Sequence[DQNConfig],
    outs: Sequence[Path],
    resume: bool = False,
    on_chunk: Callable[[ChunkReport], None] | None = None,
    log: Callable[[str], None] = print,
    batched: bool | None = None,
) -> list[dict[str, Any]]:
    """Train runs that differ only in N (:func:`mergeable_key`) in one compiled program, each
    into its own folder exactly as :func:`run_training` does (logs, checkpoint, policy,
    summary); returns their summaries.

    The program's members are every run's seeds; queues are padded to the largest N. With
    ``resume`` every run continues from its checkpoint (all at the same episode). ``batched``
    (default: more than one member) runs even a single member in the batched program, whose
    result does not depend on the other members (see :meth:`Trainer.make_run`).
    """
    if not configs or len(configs) != len(outs):
        raise ValueError("run_group needs one output folder per configuration")
    keys = {mergeable_key(c) for c in configs}
    if len(keys) > 1:
        raise ValueError("run_group trains runs that differ only in N (queue) together")
    first_config = configs[0]
    queue_max = max(c.queue for c in configs)
    trainer = make_trainer(first_config, queue_max)
    sizes = [len(c.seeds) for c in configs]
    bounds_m = [(sum(sizes[:i]), sum(sizes[: i + 1])) for i in range(len(configs))]
    members = sum(sizes)
    for config, out in zip(configs, outs, strict=True):
        out.mkdir(parents=True, exist_ok=True)
        write_config(out, config)
    states = [init_states(c, trainer) for c in configs]
    if resume:
        states = [
            load_checkpoint(o / runs.CHECKPOINT, t) for o, t in zip(outs, states, strict=True)
        ]
    starts = {int(np.asarray(t.episode)[0]) for t in states}
    if len(starts) > 1:
        raise ConfigError("--resume", f"the runs of one group are at different episodes {starts}")
    start = starts.pop()
    episodes = first_config.episodes
    if start > episodes:
        raise ConfigError("--episodes", f"the run in {outs[0]} already has {start} episodes")
    queues = jnp.asarray(np.repeat([c.queue for c in configs], sizes).astype(np.int32))
    batched = members > 1 if batched is None else batched
    run = jax.jit(trainer.make_run(members, batched=batched))
    logs = [
        RunLogs(o, c.seeds, keep_before=start if resume else None)
        for c, o in zip(configs, outs, strict=True)
    ]
    t0 = time.perf_counter()
    steps_total = [0] * len(configs)
    log(f"training from episode {start} to {episodes}")
    chunk = first_config.chunk
    bounds = [(first, min(chunk, episodes - first)) for first in range(start, episodes, chunk)]
    done_ts = _concat(states)

    def instances(first: int, count: int) -> env.InstanceArrays:
        return _concat([seeds_instances(c, first, count) for c in configs])

    def checkpoint() -> None:
        for out, (lo, hi) in zip(outs, bounds_m, strict=True):
            save_checkpoint(out / runs.CHECKPOINT, _members(done_ts, lo, hi))

    try:
        insts = instances(*bounds[0]) if bounds else None
        for i, (first, count) in enumerate(bounds):
            t_start = time.perf_counter() - t0
            new_ts, chunk_out = run(done_ts, insts, queues)  # dispatched: the host goes on
            insts = instances(*bounds[i + 1]) if i + 1 < len(bounds) else None
            chunk_out = jax.device_get(chunk_out)
            times = (t_start, time.perf_counter() - t0)
            last = []
            for r, (lo, hi) in enumerate(bounds_m):
                part = _members(chunk_out, lo, hi)
                last += log_chunk(logs[r], configs[r], part, first, times)
                steps_total[r] += int(np.asarray(part.env_steps).sum())
            done_ts = new_ts
            if (i + 1) % first_config.checkpoint_every == 0 or i + 1 == len(bounds):
                checkpoint()
            if on_chunk is not None:
                on_chunk(
                    ChunkReport(
                        episode=first + count,
                        total=episodes,
                        reward=nan_mean([r["reward"] for r in last]),
                        epsilon=nan_mean([r["epsilon"] for r in last]),
                        leadtime=nan_mean([r["leadtime_mean"] for r in last]),
                    )
                )
    except KeyboardInterrupt:
        checkpoint()
        for lg in logs:
            lg.close()
        done = int(np.asarray(done_ts.episode)[0])
        for out in outs:
            log(
                f"interrupted: checkpoint at episode {done} in {out / runs.CHECKPOINT}; "
                f"continue with: fleetbid train --resume {out}"
            )
        raise
    for lg in logs:
        lg.close()
    wall = time.perf_counter() - t0
    spec = trainer.spec
    names = [c.run_name for c in configs]
    summaries = []
    for r, (config, out) in enumerate(zip(configs, outs, strict=True)):
        lo, hi = bounds_m[r]
        member_params = _members(done_ts.params, lo, hi)
        params = jax.device_get(member_params)
        val = validate(config, spec, member_params) if config.val_episodes > 0 else []
        best = int(np.argmin([v["leadtime_mean"] for v in val])) if val else 0
        for si, s in enumerate(config.seeds):
            export_policy(
                runs.seed_dir(out, s),
                spec,
                jax.tree_util.tree_map(lambda x, i=si: np.asarray(x[i]), params),
                config,
            )
        export_policy(
            out, spec, jax.tree_util.tree_map(lambda x, b=best: np.asarray(x[b]), params), config
        )
        tail = max(1, config.episodes // 10)
        training = training_tail(logs[r].dirs, tail)
        summary = {
            "scenario": config.run_name,
            "preset": config.preset,
            "network": config.network,
            "episodes": config.episodes,
            "seeds": list(config.seeds),
            "out": str(out),
            "wall_s": wall,
            "env_steps": steps_total[r],
            "env_steps_per_s": steps_total[r] / wall if wall > 0 else math.nan,
            "validation": [{"seed": s, **v} for s, v in zip(config.seeds, val, strict=False)],
            "training_last_10pct": [
                {"seed": s, **v} for s, v in zip(config.seeds, training, strict=True)
            ],
            "policy_seed": config.seeds[best],
            "trained_with": names,  # the runs of the one program (wall_s is the program's)
            "batched": batched,
        }
        write_summary(out, summary)
        summaries.append(summary)
    return summaries
