"""Training benchmarks: the report preset's wall time, and training throughput against a
conventional loop (the PettingZoo adapter stepped from Python with a PyTorch DQN).

    python bench/bench_train.py                       # everything (the CNN's 1000 episodes
                                                      # alone take about half an hour on 2 cores)
    python bench/bench_train.py --parts mlp,throughput  # a few minutes
    python bench/bench_train.py --quick               # shorter runs, same measurements

Writes ``bench/results/train.json``. The PyTorch loop needs the ``bench`` extra
(``pip install -e '.[bench]'``: torch 2.13.0, the CPU build); without it that part is skipped.

What is compared, on the report preset (4A20T_K5_N0, the §6 features, MLP 15 → 64 → 64 → 11,
replay 1000, minibatch 64, one Adam step per environment step, ε-greedy per (agent, slot)):

- ``jax``: :mod:`fleetbid.learn.dqn`, one compiled program per chunk of episodes; steady-state
  environment steps per second after compilation, for 1 seed and for several seeds at once;
- ``torch``: the same learner written the conventional way, as the report's Keras loop works: the
  PettingZoo ``ParallelEnv`` (over the reference simulator) stepped from Python, the network
  in PyTorch, one forward pass for the bids and one gradient step per environment step.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, write_result
from fleetbid.learn import dqn


def report_wall_time(network: str, episodes: int) -> dict[str, Any]:
    """``fleetbid train --preset report`` as a user runs it: compile, train, validate, export."""
    cfg = dqn.make_config("report", network=network, episodes=episodes)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        summary = dqn.run_training(cfg, Path(out), log=lambda _m: None)
        wall = time.perf_counter() - t0
    return {
        "network": network,
        "episodes": episodes,
        "wall_s": round(wall, 2),
        "train_loop_s": round(summary["wall_s"], 2),
        "env_steps": summary["env_steps"],
        "steps_per_s_incl_compile": round(summary["env_steps"] / summary["wall_s"], 1),
    }


def jax_throughput(seeds: int, episodes: int) -> dict[str, Any]:
    """Steady-state environment steps per second of the compiled trainer (after compiling).

    ``learning_starts`` is lowered to 64 so that every measured step makes its gradient step.
    """
    chunk = 10
    cfg = dqn.make_config(
        "report", seeds=tuple(range(seeds)), chunk=chunk, learning_starts=64, val_episodes=0
    )
    trainer = dqn.make_trainer(cfg)
    run = jax.jit(trainer.make_run(seeds))
    ts = dqn.init_states(cfg, trainer)
    insts = dqn.seeds_instances(cfg, 0, chunk)
    t0 = time.perf_counter()
    compiled = run.lower(ts, insts).compile()
    compile_s = time.perf_counter() - t0
    ts, out = compiled(ts, insts)  # warm-up chunk (fills the memory past learning_starts)
    jax.block_until_ready(out)
    steps, updates, elapsed, best = 0, 0, 0.0, 0.0
    for first in range(chunk, chunk + episodes, chunk):
        insts = dqn.seeds_instances(cfg, first, chunk)
        t0 = time.perf_counter()
        ts, out = compiled(ts, insts)
        jax.block_until_ready(out)
        dt = time.perf_counter() - t0
        n = int(np.asarray(out.env_steps).sum())
        steps, updates, elapsed = (
            steps + n,
            updates + int(np.asarray(out.updates).sum()),
            elapsed + dt,
        )
        best = max(best, n / dt)
    return {
        "seeds": seeds,
        "env_steps": steps,
        "updates_per_env_step": round(updates / steps, 3),
        "seconds": round(elapsed, 3),
        "steps_per_s": round(steps / elapsed, 1),
        "best_chunk_steps_per_s": round(best, 1),
        "compile_s": round(compile_s, 2),
    }


def torch_throughput(steps: int, threads: int, per_decision: bool = False) -> dict[str, Any] | None:
    """The conventional loop: PettingZoo from Python, PyTorch DQN, one update per env step.

    The bids come from one forward pass over all (agent, slot) pairs of the round, or, with
    ``per_decision``, from one forward pass per (agent, slot) as report Algorithm 3 (and its
    Keras ``predict`` per decision) does.
    """
    try:
        import torch
    except ImportError:
        return None
    torch.set_num_threads(threads)
    from fleetbid import make_env
    from fleetbid.core.auction import NUM_LEVELS
    from fleetbid.core.observation import NUM_FEATURES

    cfg = dqn.make_config("report")
    torch.manual_seed(0)
    rng = np.random.default_rng(0)

    def mlp() -> Any:
        return torch.nn.Sequential(
            torch.nn.Linear(NUM_FEATURES, 64),
            torch.nn.ReLU(),
            torch.nn.Linear(64, 64),
            torch.nn.ReLU(),
            torch.nn.Linear(64, NUM_LEVELS),
        )

    net, target = mlp(), mlp()
    target.load_state_dict(net.state_dict())
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, betas=(0.9, 0.999), eps=1e-7)
    k, size, batch, gamma = cfg.lookahead, cfg.buffer_size, cfg.batch_size, cfg.gamma
    mem_obs = np.zeros((size, NUM_FEATURES), np.float32)
    mem_act = np.zeros(size, np.int64)
    mem_rew = np.zeros(size, np.float32)
    mem_next = np.zeros((size, k, NUM_FEATURES), np.float32)
    mem_ok = np.zeros((size, k), bool)
    mem_disc = np.zeros(size, np.float32)
    mem_done = np.zeros(size, bool)
    ptr = held = 0

    def store(o: Any, a: int, r: float, no: Any, nok: Any, d: float, done: bool) -> None:
        nonlocal ptr, held
        mem_obs[ptr], mem_act[ptr], mem_rew[ptr] = o, a, r
        mem_next[ptr], mem_ok[ptr], mem_disc[ptr], mem_done[ptr] = no, nok, d, done
        ptr, held = (ptr + 1) % size, min(held + 1, size)

    pz = make_env(cfg.env_config(), seed=0, task_episode=0)
    done_steps = episode = 0
    eps = 0.1
    t0 = time.perf_counter()
    while done_steps < steps:
        obs, _ = pz.reset(seed=0, options={"episode": episode})
        pending: dict[str, list[Any]] = {}
        while pz.agents:
            live = list(pz.agents)
            o = np.stack([obs[a]["observation"] for a in live])  # (A, K, F)
            ok = np.stack([obs[a]["action_mask"][:, 1:].any(axis=1) for a in live])  # (A, K)
            with torch.no_grad():
                if per_decision:
                    q = np.stack(
                        [
                            np.stack(
                                [net(torch.from_numpy(o[i, j][None]))[0].numpy() for j in range(k)]
                            )
                            for i in range(len(live))
                        ]
                    )
                else:
                    q = net(torch.from_numpy(o)).numpy()
            bids = np.where(
                rng.random(q.shape[:2]) < eps, rng.integers(0, 11, q.shape[:2]), q.argmax(-1)
            )
            actions = {a: bids[i] for i, a in enumerate(live)}
            for i, a in enumerate(live):  # §6: the decision that survives the look-ahead rule
                if not ok[i].any():
                    continue
                key = np.where(ok[i], bids[i] * k + (k - 1 - np.arange(k)), -1)
                slot = int(np.argmax(key))
                if a in pending:
                    po, pa, pr, pd = pending[a]
                    store(po, pa, pr, o[i], ok[i], pd, False)
                pending[a] = [o[i, slot], int(bids[i, slot]), 0.0, 1.0]
            obs, rewards, _, _, _ = pz.step(actions)
            for a, p in pending.items():
                p[2] += p[3] * float(rewards[a])
                p[3] *= gamma
            if not pz.agents:
                for p in pending.values():
                    store(
                        p[0], p[1], p[2], np.zeros((k, NUM_FEATURES)), np.zeros(k, bool), p[3], True
                    )
            if held >= batch:  # one gradient step per environment step
                idx = rng.integers(0, held, batch)
                with torch.no_grad():
                    qn = target(torch.from_numpy(mem_next[idx]))  # (B, K, 11)
                    qn = qn.masked_fill(~torch.from_numpy(mem_ok[idx])[..., None], -1e9)
                    v = qn.reshape(batch, -1).max(-1).values
                    v = torch.where(torch.from_numpy(mem_ok[idx]).any(-1), v, torch.zeros(()))
                    y = (
                        torch.from_numpy(mem_rew[idx])
                        + torch.from_numpy(mem_disc[idx] * ~mem_done[idx]) * v
                    )
                qa = net(torch.from_numpy(mem_obs[idx])).gather(
                    1, torch.from_numpy(mem_act[idx])[:, None]
                )[:, 0]
                loss = torch.nn.functional.mse_loss(qa, y)
                opt.zero_grad()
                loss.backward()
                opt.step()
            done_steps += 1
        episode += 1
        if episode % 5 == 0:
            target.load_state_dict(net.state_dict())
    elapsed = time.perf_counter() - t0
    return {
        "env_steps": done_steps,
        "seconds": round(elapsed, 3),
        "steps_per_s": round(done_steps / elapsed, 1),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "bids": "one forward pass per (agent, slot)" if per_decision else "one batched pass",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs")
    parser.add_argument(
        "--parts",
        default="mlp,cnn,throughput",
        help="comma list of: mlp, cnn (report-preset wall times), throughput",
    )
    args = parser.parse_args()
    quick, parts = args.quick, set(args.parts.split(","))
    path = RESULTS / "train.json"
    payload: dict[str, Any] = json.loads(path.read_text()) if path.is_file() else {}
    payload.pop("benchmark", None)
    payload.pop("command", None)
    payload.pop("machine", None)
    payload.update({"jax": jax.__version__, "device": str(jax.devices()[0])})
    rows = {r["network"]: r for r in payload.get("report_preset", [])}
    for network in ("mlp", "cnn"):
        if network in parts:
            episodes = (200 if network == "mlp" else 50) if quick else 1000
            rows[network] = report_wall_time(network, episodes)
            print(f"report preset, {network}: {rows[network]}", flush=True)
    payload["report_preset"] = list(rows.values())

    if "throughput" in parts:
        n_torch = 500 if quick else 3000
        torch_rows = [torch_throughput(n_torch, t) for t in (1, 2)]
        print(f"torch loop (1 and 2 threads): {torch_rows}", flush=True)
        # the baseline is the faster of the two (1 thread, for a network this small)
        torch_row = max(
            (r for r in torch_rows if r is not None), key=lambda r: r["steps_per_s"], default=None
        )
        literal = None
        if torch_row is not None:
            literal = torch_throughput(n_torch // 3, torch_row["torch_threads"], per_decision=True)
            print(f"torch loop, a forward pass per decision: {literal}", flush=True)
        jax_rows = []
        for seeds in (1, 2, 4, 8):
            jax_rows.append(jax_throughput(seeds, 20 if quick else 50))
            print(f"jax trainer: {jax_rows[-1]}", flush=True)
        payload["throughput"] = {
            "jax": jax_rows,
            "torch": torch_row,
            "torch_runs": torch_rows,
            "torch_per_decision": literal,
        }
        if torch_row is not None and literal is not None:
            for key, base in (
                ("ratio_vs_torch", torch_row),
                ("ratio_vs_torch_per_decision", literal),
            ):
                payload["throughput"][key] = {
                    str(r["seeds"]): round(r["steps_per_s"] / base["steps_per_s"], 1)
                    for r in jax_rows
                }
                print(f"{key} by seeds: {payload['throughput'][key]}")
    print(f"wrote {write_result('train', payload)}")


if __name__ == "__main__":
    main()
