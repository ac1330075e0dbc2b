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

- ``jax``: :mod:`fleetbid.learn.trainer`, one compiled program per chunk of episodes; steady-state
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
from fleetbid.learn.config import make_config
from fleetbid.learn.runner import run_training, seeds_instances
from fleetbid.learn.trainer import init_states, make_trainer


def report_wall_time(network: str, episodes: int) -> dict[str, Any]:
    """``fleetbid train --preset report`` as a user runs it: compile, train, validate, export."""
    cfg = make_config("report", network=network, episodes=episodes)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        summary = run_training(cfg, Path(out), log=lambda _m: None)
        wall = time.perf_counter() - t0
    return {
        "network": network,
        "episodes": episodes,
        "wall_s": round(wall, 2),
        "train_loop_s": round(summary["wall_s"], 2),
        "env_steps": summary["env_steps"],
        "steps_per_s_incl_compile": round(summary["env_steps"] / summary["wall_s"], 1),
    }


class JaxMeter:
    """The compiled trainer for ``seeds`` seeds, compiled once and measured in rounds: each
    :meth:`measure` trains on from where the last one stopped and returns the steady-state
    environment steps per second of its chunks (after compilation and a warm-up chunk).

    ``learning_starts`` is lowered to 64 so that every measured step makes its gradient step.
    """

    CHUNK = 10

    def __init__(self, seeds: int) -> None:
        cfg = make_config(
            "report",
            seeds=tuple(range(seeds)),
            chunk=self.CHUNK,
            learning_starts=64,
            val_episodes=0,
        )
        self.cfg, self.seeds = cfg, seeds
        trainer = make_trainer(cfg)
        run = jax.jit(trainer.make_run(seeds))
        self.ts = init_states(cfg, trainer)
        insts = seeds_instances(cfg, 0, self.CHUNK)
        t0 = time.perf_counter()
        self.compiled = run.lower(self.ts, insts).compile()
        self.compile_s = time.perf_counter() - t0
        self.ts, out = self.compiled(self.ts, insts)  # warm-up (fills the memory)
        jax.block_until_ready(out)
        self.first = self.CHUNK
        self.updates = self.steps = 0

    def measure(self, episodes: int) -> dict[str, Any]:
        steps, elapsed, rates = 0, 0.0, []
        for _ in range(0, episodes, self.CHUNK):
            insts = seeds_instances(self.cfg, self.first, self.CHUNK)
            t0 = time.perf_counter()
            self.ts, out = self.compiled(self.ts, insts)
            jax.block_until_ready(out)
            dt = time.perf_counter() - t0
            n = int(np.asarray(out.env_steps).sum())
            self.updates += int(np.asarray(out.updates).sum())
            self.steps += n
            steps, elapsed = steps + n, elapsed + dt
            rates.append(n / dt)
            self.first += self.CHUNK
        return {
            "seeds": self.seeds,
            "env_steps": steps,
            "seconds": round(elapsed, 3),
            "steps_per_s": round(steps / elapsed, 1),
            "median_chunk_steps_per_s": round(float(np.median(rates)), 1),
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

    cfg = make_config("report")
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


def throughput(quick: bool, rounds: int) -> dict[str, Any]:
    """The compiled trainer against the PyTorch loop, interleaved: ``rounds`` rounds, each
    measuring the PyTorch loop and then every seed count of the trainer; the ratios are taken
    within a round (the same minute of the machine) and their median is the figure quoted."""
    n_torch = 500 if quick else 2000
    episodes = 20 if quick else 40
    torch_rows = [torch_throughput(n_torch, t) for t in (1, 2)]
    print(f"torch loop (1 and 2 threads): {torch_rows}", flush=True)
    if all(r is None for r in torch_rows):
        return {"torch": None, "note": "PyTorch is not installed (pip install -e '.[bench]')"}
    # the baseline is the faster of the two (1 thread, for a network this small)
    threads = max((r for r in torch_rows if r is not None), key=lambda r: r["steps_per_s"])
    best_threads = int(threads["torch_threads"])
    meters = {s: JaxMeter(s) for s in (1, 2, 4, 8)}
    per_round: list[dict[str, Any]] = []
    for r in range(rounds):
        base = torch_throughput(n_torch, best_threads)
        literal = torch_throughput(n_torch // 3, best_threads, per_decision=True)
        assert base is not None and literal is not None
        jax_rows = [m.measure(episodes) for m in meters.values()]
        row = {
            "round": r,
            "torch": base,
            "torch_per_decision": literal,
            "jax": jax_rows,
            "ratio_vs_torch": {
                str(j["seeds"]): round(j["steps_per_s"] / base["steps_per_s"], 2) for j in jax_rows
            },
            "ratio_vs_torch_per_decision": {
                str(j["seeds"]): round(j["steps_per_s"] / literal["steps_per_s"], 2)
                for j in jax_rows
            },
        }
        print(f"round {r}: {json.dumps(row)}", flush=True)
        per_round.append(row)

    def median(values: list[float]) -> float:
        return round(float(np.median(values)), 1)

    seeds = [str(s) for s in meters]
    out: dict[str, Any] = {
        "method": (
            f"{rounds} rounds; each: the PyTorch loop ({n_torch} steps, {best_threads} thread(s), "
            f"the faster of 1 and 2), the per-decision loop ({n_torch // 3} steps), then the "
            f"compiled trainer for 1, 2, 4, 8 seeds ({episodes} episodes each, compiled once, "
            "after a warm-up chunk); ratios within a round, medians over rounds"
        ),
        "torch_threads_compared": torch_rows,
        "rounds": per_round,
        "torch": {"steps_per_s": median([r["torch"]["steps_per_s"] for r in per_round])},
        "torch_per_decision": {
            "steps_per_s": median([r["torch_per_decision"]["steps_per_s"] for r in per_round])
        },
        "jax": [
            {
                "seeds": int(s),
                "steps_per_s": median(
                    [j["steps_per_s"] for r in per_round for j in r["jax"] if str(j["seeds"]) == s]
                ),
                "compile_s": round(meters[int(s)].compile_s, 2),
                "updates_per_env_step": round(meters[int(s)].updates / meters[int(s)].steps, 3),
            }
            for s in seeds
        ],
        "ratio_vs_torch": {s: median([r["ratio_vs_torch"][s] for r in per_round]) for s in seeds},
        "ratio_vs_torch_per_decision": {
            s: median([r["ratio_vs_torch_per_decision"][s] for r in per_round]) for s in seeds
        },
    }
    print(f"median ratio_vs_torch by seeds: {out['ratio_vs_torch']}", flush=True)
    print(f"median ratio_vs_torch_per_decision: {out['ratio_vs_torch_per_decision']}", flush=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs")
    parser.add_argument(
        "--parts",
        default="mlp,cnn,throughput",
        help="comma list of: mlp, cnn (report-preset wall times), throughput",
    )
    parser.add_argument("--rounds", type=int, default=5, help="throughput: interleaved rounds")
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
        payload["throughput"] = throughput(quick, rounds=args.rounds)
    print(f"wrote {write_result('train', payload)}")


if __name__ == "__main__":
    main()
