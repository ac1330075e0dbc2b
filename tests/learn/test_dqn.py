"""The DQN trainer: the report preset's values, learning, logs, checkpoints and resume."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from fleetbid.contracts.errors import ConfigError
from fleetbid.core.policy import load_policy, weight_shapes
from fleetbid.learn.config import DQNConfig, load_config, make_config
from fleetbid.learn.run_folder import load_checkpoint, save_checkpoint
from fleetbid.learn.runner import (
    ChunkReport,
    episode_instances,
    run_training,
    seeds_instances,
    select_device,
)
from fleetbid.learn.tensorboard import read_scalars
from fleetbid.learn.trainer import epsilon, init_states, make_optimizer, make_train, make_trainer
from fleetbid.sim import env
from fleetbid.sim.metrics import METRICS

#: A tiny run (seconds): 4A20T_K5_N0, a small MLP, two seeds side by side.
TINY = {
    "episodes": 6,
    "chunk": 3,
    "hidden": (16,),
    "buffer_size": 256,
    "batch_size": 16,
    "learning_starts": 32,
    "val_episodes": 2,
    "seeds": (0, 1),
}


def test_report_preset__hyper_parameters_are_the_reports() -> None:
    cfg = make_config("report")
    assert cfg.network == "mlp" and cfg.observation == "features"
    assert (cfg.learning_rate, cfg.adam_b1, cfg.adam_b2, cfg.adam_eps) == (1e-3, 0.9, 0.999, 1e-7)
    assert cfg.buffer_size == 1000
    assert cfg.updates_per_step == 1 and cfg.num_envs == 1  # one gradient step per env step
    assert cfg.target_update_episodes == 5 and cfg.target_update_steps == 0
    assert cfg.same_task_set  # the same task set every episode, fresh initial positions
    assert cfg.episodes == 1000 and make_config("report", tasks=1000).episodes == 50
    assert cfg.loss == "mse" and not cfg.double_dqn and cfg.reward_mode == "agent"
    assert cfg.decoding == "slot" and cfg.wait_penalty == 0.0 and cfg.reward_scale == 1.0
    # one network shared by all agents, 11 linear outputs
    spec = cfg.net_spec()
    shapes = weight_shapes(spec.meta())
    assert shapes == weight_shapes(make_config("report", agents=10).net_spec().meta())
    assert shapes[f"W{len(cfg.hidden)}"][1] == 11
    q = jax.numpy.ones((3, spec.num_features)) @ jax.numpy.ones(shapes["W0"])
    assert q.shape == (3, shapes["W0"][1])
    # ε decays once per episode, from eps_start to eps_end at 80% of the run
    eps = [float(epsilon(cfg, e)) for e in (0, 1, 400, 800, 999)]
    assert eps[0] == 1.0 and eps[0] > eps[1] > eps[2] > eps[3]
    assert eps[3] == pytest.approx(0.01) and eps[4] == pytest.approx(0.01)
    # the optimiser is Adam with the report's values
    params = {"w": jnp.ones(3)}
    grads = {"w": jnp.asarray([0.5, -1.0, 2.0])}
    ours = make_optimizer(cfg)
    ref = optax.adam(0.001, b1=0.9, b2=0.999, eps=1e-7)
    u1, _ = ours.update(grads, ours.init(params), params)
    u2, _ = ref.update(grads, ref.init(params), params)
    np.testing.assert_array_equal(np.asarray(u1["w"]), np.asarray(u2["w"]))


def test_config__bad_values_name_the_field() -> None:
    with pytest.raises(ConfigError, match="preset"):
        make_config("nope")
    with pytest.raises(ConfigError, match="lookahead"):
        make_config("report", lookahead=0)
    with pytest.raises(ConfigError, match="agents"):
        make_config("report", agents=0)
    with pytest.raises(ConfigError, match="queue"):
        make_config("report", queue=-1)
    with pytest.raises(ConfigError, match="--device"):
        select_device("tpu")


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[DQNConfig, Path, dict]:
    cfg = make_config("report", **TINY)
    out = tmp_path_factory.mktemp("run")
    summary = run_training(cfg, out, log=lambda _m: None)
    return cfg, out, summary


def test_run__writes_logs_config_checkpoint_and_policy(
    tiny_run: tuple[DQNConfig, Path, dict],
) -> None:
    cfg, out, summary = tiny_run
    assert json.loads((out / "config.json").read_text()) == cfg.to_json()
    assert load_config(out) == cfg
    assert (out / "checkpoint.npz").is_file()
    for s in cfg.seeds:
        d = out / f"seed_{s}"
        with (d / "metrics.csv").open() as f:
            rows = list(csv.DictReader(f))
        assert [int(r["episode"]) for r in rows] == list(range(cfg.episodes))
        assert set(METRICS) <= set(rows[0])
        with (d / "tasks.csv").open() as f:
            tasks = list(csv.DictReader(f))
        assert len(tasks) == cfg.episodes * cfg.tasks
        done = [t for t in tasks if int(t["complete"]) >= 0]
        assert done and all(int(t["agent"]) >= 0 and int(t["agent_x"]) >= 0 for t in done)
        # same task set every episode (report preset): episode 0 and 5 list the same tasks
        key = ("start_x", "start_y", "end_x", "end_y", "create", "deadline", "ability")
        first = [tuple(t[k] for k in key) for t in tasks if t["episode"] == "0"]
        last = [tuple(t[k] for k in key) for t in tasks if t["episode"] == "5"]
        assert first == last
        load_policy(d, lookahead=cfg.lookahead)
    policy = load_policy(out, lookahead=cfg.lookahead)
    assert policy.meta["trained"]["seeds"] == list(cfg.seeds)
    assert summary["policy_seed"] in cfg.seeds and len(summary["validation"]) == 2


def test_run__tensorboard_files_hold_the_tags(
    tiny_run: tuple[DQNConfig, Path, dict],
) -> None:
    cfg, out, _ = tiny_run
    scalars = read_scalars(out / "seed_0")
    expected = {f"charts/{m}" for m in METRICS} | {
        "charts/epsilon",
        "charts/wall_time_s",
        "charts/env_steps",
        "losses/td_loss",
        "losses/q_values",
    }
    assert expected <= set(scalars)
    assert [step for step, _ in scalars["charts/epsilon"]] == list(range(cfg.episodes))
    assert scalars["charts/epsilon"][0][1] == 1.0
    assert scalars["charts/completed"][0][1] == cfg.tasks


def _leaves(path: Path) -> list[np.ndarray]:
    with np.load(path) as npz:
        return [npz[k] for k in sorted(npz.files)]


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in csv.DictReader(f)]


def test_resume__interrupted_run_continues_identically(tmp_path: Path) -> None:
    cfg = make_config("report", **{**TINY, "val_episodes": 0, "seeds": (3,)})
    straight = tmp_path / "straight"
    run_training(cfg, straight, log=lambda _m: None)

    broken = tmp_path / "broken"

    def interrupt(report: ChunkReport) -> None:
        raise KeyboardInterrupt

    messages: list[str] = []
    with pytest.raises(KeyboardInterrupt):
        run_training(cfg, broken, on_chunk=interrupt, log=messages.append)
    assert "--resume" in messages[-1]
    assert len(_rows(broken / "seed_3" / "metrics.csv")) == cfg.chunk
    run_training(load_config(broken), broken, resume=True, log=lambda _m: None)

    pairs = zip(
        _leaves(straight / "checkpoint.npz"), _leaves(broken / "checkpoint.npz"), strict=True
    )
    for a, b in pairs:
        np.testing.assert_array_equal(a, b)
    assert _rows(straight / "seed_3" / "metrics.csv") == _rows(broken / "seed_3" / "metrics.csv")
    np.testing.assert_array_equal(
        np.load(straight / "policy.npz")["W0"], np.load(broken / "policy.npz")["W0"]
    )


def test_checkpoint__round_trip_and_refusals(
    tiny_run: tuple[DQNConfig, Path, dict], tmp_path: Path
) -> None:
    cfg, out, _ = tiny_run
    trainer = make_trainer(cfg)
    like = init_states(cfg, trainer)
    ts = load_checkpoint(out / "checkpoint.npz", like)
    assert np.asarray(ts.episode).tolist() == [cfg.episodes] * len(cfg.seeds)
    again = tmp_path / "again.npz"
    save_checkpoint(again, ts)
    for a, b in zip(_leaves(out / "checkpoint.npz"), _leaves(again), strict=True):
        np.testing.assert_array_equal(a, b)
    data = again.read_bytes()
    (tmp_path / "corrupt.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ConfigError, match="corrupt"):
        load_checkpoint(tmp_path / "corrupt.npz", like)
    small = make_config("report", **{**TINY, "hidden": (8,)})
    other = init_states(small, make_trainer(small))
    with pytest.raises(ConfigError):
        load_checkpoint(again, other)


def test_make_train__is_a_pure_function_vmapped_over_seeds() -> None:
    cfg = make_config("report", **{**TINY, "episodes": 2})
    train = jax.jit(jax.vmap(make_train(cfg)))
    insts = seeds_instances(cfg, 0, 2)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in cfg.seeds])
    ts, out = train(keys, insts)
    assert np.asarray(ts.episode).tolist() == [2, 2]
    assert np.asarray(out.final.completed).shape == (2, 2, 1)  # (seeds, episodes, envs)
    assert env.metrics(jax.tree_util.tree_map(lambda x: x[0, 0, 0], out.final))["completed"] == 20


def test_short_run__learns_to_beat_random_bidding_on_the_same_episodes(tmp_path: Path) -> None:
    """40 batches of 8 episodes (fleetbid preset, small network): the mean reward of the last
    10 batches (ε = 0.02) beats random bidding on exactly those episodes."""
    cfg = make_config(
        "fleetbid",
        episodes=40,
        num_envs=8,
        hidden=(32,),
        buffer_size=5000,
        batch_size=64,
        learning_starts=300,
        target_update_steps=100,
        val_episodes=0,
        checkpoint_every=10,
    )
    run_training(cfg, tmp_path, log=lambda _m: None)
    with (tmp_path / "seed_0" / "metrics.csv").open() as f:
        learned = [float(r["reward"]) for r in list(csv.DictReader(f))[-10:]]
    insts = episode_instances(cfg, 0, 30, 10)  # (10, 8, …): the same episodes
    flat = jax.tree_util.tree_map(lambda x: jnp.asarray(x.reshape(-1, *x.shape[2:])), insts)
    states = jax.vmap(env.reset, in_axes=(0, None))(flat, make_trainer(cfg).params)
    keys = jax.random.split(jax.random.PRNGKey(0), 80)
    final = jax.jit(jax.vmap(lambda s, k: env.run_episode(env.random_policy, s, k)))(states, keys)
    random = np.asarray(final.reward.sum(axis=-1)).reshape(10, 8).mean(axis=1)
    assert np.mean(learned) > np.mean(random) + 20
    assert np.mean(np.asarray(learned) > random) >= 0.7
