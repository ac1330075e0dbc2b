"""The PettingZoo adapter: PettingZoo's own checkers, and exact agreement with ReferenceSim."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, seed_test
from pettingzoo.utils.conversions import parallel_to_aec

from fleetbid.core.auction import NUM_LEVELS
from fleetbid.core.dispatchers import fifo_bids
from fleetbid.core.observation import NUM_FEATURES, observe
from fleetbid.sim.generator import generate, instance_from_scenario
from fleetbid.sim.metrics import reference_metrics
from fleetbid.sim.pettingzoo_env import FleetParallelEnv, make_env
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import EnvConfig

SMALL = EnvConfig(num_agents=3, num_tasks=6, lookahead=3, queue=1)


def small_env(**overrides: object) -> FleetParallelEnv:
    return make_env(SMALL, **overrides)  # type: ignore[arg-type]


def masked_sample(env: FleetParallelEnv, obs: dict) -> dict[str, np.ndarray]:
    return {a: env.action_space(a).sample(obs[a]["action_mask"]) for a in env.agents}


def task(i: int, *, start: list[int], end: list[int], create: int, ability: int) -> dict:
    return {
        "id": i,
        "start": start,
        "end": end,
        "create": create,
        "deadline": 40,
        "ability": ability,
    }


@pytest.fixture
def scenario_env() -> FleetParallelEnv:
    """3 robots (abilities 0, 1, 2) on 6 x 4; K = 3 so slot 2 is empty at t = 0."""
    inst = instance_from_scenario(
        {
            "grid": [6, 4],
            "agents": [
                {"pos": [0, 0], "ability": 0},
                {"pos": [5, 0], "ability": 1},
                {"pos": [0, 3], "ability": 2},
            ],
            "tasks": [
                task(0, start=[1, 0], end=[5, 3], create=0, ability=2),
                task(1, start=[0, 1], end=[5, 2], create=0, ability=0),
                task(2, start=[3, 3], end=[3, 0], create=1, ability=0),
            ],
        }
    )
    return FleetParallelEnv(EnvConfig(lookahead=3, queue=0), inst)


def test_env__passes_parallel_api_test() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the parallel checker warns on convention breaks
        parallel_api_test(small_env(), num_cycles=400)
        parallel_api_test(small_env(max_steps=7), num_cycles=50)  # truncation path


def test_env__passes_parallel_seed_test() -> None:
    parallel_seed_test(lambda: small_env(), num_cycles=100)


def test_env__passes_aec_seed_and_api_test_after_conversion() -> None:
    seed_test(lambda: parallel_to_aec(small_env()), num_cycles=100)
    with warnings.catch_warnings():
        # Dict observations with an action mask are the documented PettingZoo pattern.
        warnings.simplefilter("ignore", UserWarning)
        api_test(parallel_to_aec(small_env()), num_cycles=100)


def test_env__metadata_and_spaces() -> None:
    env = small_env()
    assert env.metadata["name"] == "fleetbid_v0"
    assert env.metadata["render_modes"] == ["rgb_array"]
    assert env.possible_agents == ["robot_0", "robot_1", "robot_2"]
    assert env.agents == []
    obs_space = env.observation_space("robot_1")
    assert obs_space is env.observation_space("robot_1")
    assert obs_space is not env.observation_space("robot_0")
    assert obs_space["observation"].shape == (3, NUM_FEATURES)
    assert obs_space["observation"].dtype == np.float32
    assert obs_space["action_mask"].shape == (3, NUM_LEVELS)
    assert obs_space["action_mask"].dtype == np.int8
    assert env.action_space("robot_1").nvec.tolist() == [11, 11, 11]


def test_reset__builds_episode_e_of_seed_s() -> None:
    env = small_env()
    env.reset(seed=5, options={"episode": 3})
    want = generate(SMALL, 5, 3)
    assert np.array_equal(env.sim.inst.agent_pos, want.agent_pos)
    assert np.array_equal(env.sim.inst.task_start, want.task_start)
    assert np.array_equal(env.sim.inst.task_create, want.task_create)
    _, infos = env.reset()  # no seed: the next episode of the same seed
    assert (infos["robot_0"]["seed"], infos["robot_0"]["episode"]) == (5, 4)
    assert np.array_equal(env.sim.inst.agent_pos, generate(SMALL, 5, 4).agent_pos)
    _, infos = env.reset(seed=5)
    assert infos["robot_2"]["episode"] == 0
    _, infos = small_env(seed=11).reset()  # no seed yet: the constructor's seed, episode 0
    assert (infos["robot_1"]["seed"], infos["robot_1"]["episode"]) == (11, 0)


def test_reset__task_episode_keeps_the_task_set() -> None:
    env = small_env(task_episode=0)
    env.reset(seed=1, options={"episode": 0})
    tasks0, pos0 = env.sim.inst.task_end.copy(), env.sim.inst.agent_pos.copy()
    env.reset(seed=1, options={"episode": 7})
    assert np.array_equal(env.sim.inst.task_end, tasks0)
    assert not np.array_equal(env.sim.inst.agent_pos, pos0)


def test_reset__seeds_the_spaces() -> None:
    env = small_env()
    env.reset(seed=9)
    first = [env.action_space(a).sample() for a in env.agents]
    env.reset(seed=9)
    again = [env.action_space(a).sample() for a in env.agents]
    assert all(np.array_equal(x, y) for x, y in zip(first, again, strict=True))
    assert not np.array_equal(first[0], first[1])


def test_observation__equals_core_observe_every_step() -> None:
    env = small_env()
    obs, _ = env.reset(seed=2, options={"episode": 1})
    steps = 0
    while True:
        want = observe(env.sim.view())
        for j, a in enumerate(env.possible_agents):
            assert np.array_equal(obs[a]["observation"], want[j])
            assert env.observation_space(a).contains(obs[a])
        assert np.array_equal(env.state(), want)
        if not env.agents:
            break
        obs, *_ = env.step(masked_sample(env, obs))
        steps += 1
    assert steps == env.sim.t > 0


def test_action_mask__hand_made_scenario(scenario_env: FleetParallelEnv) -> None:
    env = scenario_env
    obs, infos = env.reset(seed=0)
    only0 = [1] + [0] * 10
    every = [1] * 11
    # slot 0: task 0 (ability 2), slot 1: task 1 (ability 0), slot 2: empty
    assert obs["robot_0"]["action_mask"].tolist() == [only0, every, only0]
    assert obs["robot_1"]["action_mask"].tolist() == [only0, every, only0]
    assert obs["robot_2"]["action_mask"].tolist() == [every, every, only0]
    assert obs["robot_0"]["action_mask"].dtype == np.int8
    assert [infos[a]["eligible"] for a in env.possible_agents] == [True, True, True]

    bids = {
        "robot_0": np.array([9, 3, 9]),  # masked 9s count as 0: robot_0 wins task 1
        "robot_1": np.array([0, 2, 0]),
        "robot_2": np.array([5, 0, 0]),  # robot_2 wins task 0
    }
    obs, rewards, terms, truncs, infos = env.step(bids)
    assert [env.sim.tasks[i].agent for i in range(3)] == [2, 0, -1]
    assert [infos[a]["won_slot"] for a in env.possible_agents] == [1, -1, 0]
    assert [infos[a]["held"] for a in env.possible_agents] == [1, 0, 1]
    assert [infos[a]["eligible"] for a in env.possible_agents] == [False, True, False]
    assert infos["robot_0"]["global_queue"] == 1  # task 2 arrived at t = 1
    # now slot 0 is task 2 (ability 0); only robot_1 is eligible (N = 0)
    assert obs["robot_0"]["action_mask"].tolist() == [only0, only0, only0]
    assert obs["robot_1"]["action_mask"].tolist() == [every, only0, only0]
    assert obs["robot_2"]["action_mask"].tolist() == [only0, only0, only0]
    assert rewards == {"robot_0": -1.0, "robot_1": 0.0, "robot_2": -1.0}
    assert not any(terms.values()) and not any(truncs.values())


def test_episode__fifo_actions_match_the_reference_run() -> None:
    cfg = EnvConfig(num_agents=4, num_tasks=12, lookahead=3, queue=1)
    env = make_env(cfg)
    env.reset(seed=3, options={"episode": 2})
    rng = np.random.default_rng(0)
    total = 0.0
    while env.agents:
        bids = fifo_bids(env.sim.view(), rng)
        actions = {a: bids[j] for j, a in enumerate(env.possible_agents)}
        _, rewards, terms, truncs, infos = env.step(actions)
        total += sum(rewards.values())

    ref = ReferenceSim(generate(cfg, 3, 2), cfg.lookahead, cfg.queue, cfg.horizon)
    ref.run(lambda view: fifo_bids(view, rng))
    want = reference_metrics(ref)
    assert all(terms.values()) and not any(truncs.values())
    assert want["completed"] == 12 and want["truncated"] == 0
    for a in env.possible_agents:
        assert infos[a]["metrics"] == want
    assert total == pytest.approx(want["reward"])
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_episode__truncates_at_max_steps() -> None:
    env = small_env(max_steps=4)
    env.reset(seed=0)
    zeros = {a: np.zeros(3, dtype=np.int64) for a in env.possible_agents}
    for _ in range(3):
        _, _, terms, truncs, infos = env.step(zeros)
        assert not any(truncs.values()) and "metrics" not in infos["robot_0"]
    _, _, terms, truncs, infos = env.step(zeros)
    assert all(truncs.values()) and not any(terms.values())
    assert infos["robot_0"]["metrics"]["truncated"] == 1.0
    assert infos["robot_0"]["metrics"]["steps"] == 4.0
    assert env.agents == []


def test_step__refuses_bad_actions() -> None:
    env = small_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"robot_0.*shape"):
        env.step({"robot_0": np.zeros(2, dtype=np.int64)})
    with pytest.raises(ValueError, match=r"robot_1.*0\.\.10"):
        env.step({"robot_1": np.array([0, 11, 0])})
    with pytest.raises(ValueError, match="unknown agents"):
        env.step({"robot_9": np.zeros(3, dtype=np.int64)})


def test_make_env__takes_a_scenario_file(tmp_path: Path) -> None:
    inst = generate(SMALL, 0, 0)
    path = tmp_path / "two.json"
    path.write_text(json.dumps(inst.to_scenario()))
    env = make_env(scenario=path, lookahead=2, queue=0)
    assert env.possible_agents == ["robot_0", "robot_1", "robot_2"]
    assert env.action_space("robot_0").nvec.tolist() == [11, 11]
    env.reset(seed=123)
    assert np.array_equal(env.sim.inst.task_end, inst.task_end)
    assert env.sim.inst.name == "two.json"
    with pytest.raises(ValueError, match="render_mode"):
        make_env(render_mode="human")


def test_render__rgb_array_frame() -> None:
    env = small_env(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame is not None
    assert frame.shape == (500, 500, 3) and frame.dtype == np.uint8
    env.close()
    with pytest.warns(UserWarning, match="render_mode"):
        assert small_env().render() is None


def test_env__on_a_floor_layout_passes_the_checkers_and_matches_the_reference() -> None:
    """SPEC §10: the adapter runs the reference on a layout unchanged — PettingZoo's checker,
    the core observation (travel times) every step, and a fifo episode equal to the reference."""
    cfg = EnvConfig(layout="fleetbid-warehouse", num_agents=3, num_tasks=8, lookahead=2, queue=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(make_env(cfg), num_cycles=300)
    env = make_env(cfg)
    obs, _ = env.reset(seed=4, options={"episode": 1})
    assert env.sim.floor is not None and env.sim.view().agent_pos.shape == (3, 1)  # nodes
    rng = np.random.default_rng(0)
    while env.agents:
        want = observe(env.sim.view())
        for j, a in enumerate(env.possible_agents):
            assert np.array_equal(obs[a]["observation"], want[j])
            assert env.observation_space(a).contains(obs[a])
        bids = fifo_bids(env.sim.view(), rng)
        obs, _, terms, _, infos = env.step({a: bids[j] for j, a in enumerate(env.possible_agents)})
    ref = ReferenceSim(generate(cfg, 4, 1), cfg.lookahead, cfg.queue, cfg.horizon)
    ref_rng = np.random.default_rng(0)
    ref.run(lambda view: fifo_bids(view, ref_rng))
    want_metrics = reference_metrics(ref)
    assert want_metrics["completed"] == 8 and all(terms.values())
    assert infos[env.possible_agents[0]]["metrics"] == want_metrics
