"""The JAX simulator (``fleetbid.sim.env``): scripted episodes, the auction, observations, batches.

The step-by-step comparison with the reference on generated scenarios is in
``test_env_differential.py``; here each test builds a tiny hand-placed episode and asserts
exact values.
"""

from __future__ import annotations

import collections
import doctest
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleetbid.core.auction import lookahead_auction
from fleetbid.core.dispatchers import auction_bids
from fleetbid.core.observation import NUM_FEATURES, observe
from fleetbid.sim import env
from fleetbid.sim.generator import generate
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import EnvConfig, Instance

SHAPE = env.EnvShape(num_agents=4, num_tasks=6, lookahead=3, queue=1)
TRACES: collections.Counter[str] = collections.Counter()


def counted(name: str, fn: Any) -> Any:
    """``jax.jit(fn)`` that counts its traces in ``TRACES[name]`` (a Python side effect)."""

    def traced(*args: Any) -> Any:
        TRACES[name] += 1
        return fn(*args)

    return jax.jit(traced)


reset = counted("reset", env.reset)
step = counted("step", env.step)
observe_jax = jax.jit(env.observe)
view_jax = jax.jit(env.view)
auction_jax = jax.jit(env.lookahead_auction_jax)
auction_jax_policy = jax.jit(env.auction_policy)


def start(inst: Instance, lookahead: int = 1, queue: int = 0, max_steps: int = 100):
    params = env.make_params(SHAPE, lookahead, queue, max_steps)
    return reset(env.pad_instance(inst, SHAPE), params)


def bids_for(pairs: dict[tuple[int, int], int]) -> jax.Array:
    """``(A_max, K_max)`` levels: ``{(agent, slot): level}``, 0 elsewhere."""
    bids = np.zeros((SHAPE.num_agents, SHAPE.lookahead), dtype=np.int32)
    for (j, k), level in pairs.items():
        bids[j, k] = level
    return jnp.asarray(bids)


NO_BIDS = bids_for({})


def host(tree: Any) -> Any:
    return jax.tree_util.tree_map(np.asarray, jax.device_get(tree))


# --------------------------------------------------------------------------- the auction


def test_lookahead_auction_jax__report_table1_example():
    bids = jnp.asarray([[0, 0, 0, 0, 0], [1, 6, 1, 3, 2], [7, 0, 0, 1, 3], [4, 8, 0, 2, 0]])
    assert auction_jax(bids).tolist() == [2, 3, -1, -1, -1]


levels = st.integers(0, 10)
tie_levels = st.sampled_from([0, 3, 10])


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    st.integers(1, 8).flatmap(
        lambda a: st.integers(1, 8).flatmap(
            lambda k: st.lists(
                st.lists(st.one_of(levels, tie_levels), min_size=k, max_size=k),
                min_size=a,
                max_size=a,
            )
        )
    )
)
def test_lookahead_auction_jax__equals_numpy_auction(rows):
    bids = np.asarray(rows, dtype=np.int64)
    a, k = bids.shape
    padded = np.zeros((8, 8), dtype=np.int32)  # zero bids change no winner; one compile
    padded[:a, :k] = bids
    assert np.asarray(auction_jax(jnp.asarray(padded)))[:k].tolist() == (
        lookahead_auction(bids).tolist()
    )


def test_lookahead_auction_jax__batch_axes_trail():
    rng = np.random.default_rng(0)
    bids = rng.integers(0, 11, size=(5, 4, 32))
    got = np.asarray(auction_jax(jnp.asarray(bids)))
    assert got.shape == (4, 32)
    for b in range(32):
        assert got[:, b].tolist() == lookahead_auction(bids[:, :, b]).tolist()


# --------------------------------------------------------------------------- scripted episodes


def test_step__scripted_delivery_rewards_and_times(scenario):
    inst = scenario(
        [((0, 0), 0), ((4, 4), 0)],
        [{"start": (1, 0), "end": (3, 0), "deadline": 10}],
    )
    state = start(inst)
    assert host(state.lookahead).tolist() == [0, -1, -1]
    rewards = []
    state, r = step(state, bids_for({(0, 0): 10, (1, 0): 4}))
    rewards.append(np.asarray(r).tolist())
    for _ in range(2):
        state, r = step(state, NO_BIDS)
        rewards.append(np.asarray(r).tolist())
    s = host(state)
    assert rewards == [[-1, 0, 0, 0], [-1, 0, 0, 0], [149, 50, 0, 0]]
    assert (s.task_assign[0], s.task_pickup[0], s.task_complete[0]) == (0, 1, 3)
    assert s.task_agent[0] == 0 and s.task_agent_pos[0].tolist() == [0, 0]
    assert s.agent_pos[:2].tolist() == [[3, 0], [4, 4]]
    assert s.distance.tolist() == [3, 0, 0, 0]
    assert s.reward.tolist() == [147, 50, 0, 0]
    assert bool(s.terminated) and not bool(s.truncated) and int(s.t) == 3
    assert env.metrics(state)["reward"] == 197.0


def test_step__moves_along_x_first_then_y(scenario):
    inst = scenario([((0, 0), 0)], [{"start": (2, 2), "end": (0, 4)}])
    state = start(inst)
    cells = []
    state, _ = step(state, bids_for({(0, 0): 1}))
    cells.append(host(state.agent_pos)[0].tolist())
    while not bool(state.done):
        state, _ = step(state, NO_BIDS)
        cells.append(host(state.agent_pos)[0].tolist())
    assert cells == [[1, 0], [2, 0], [2, 1], [2, 2], [1, 2], [0, 2], [0, 3], [0, 4]]
    assert int(host(state.task_pickup)[0]) == 4


def test_step__pickup_at_start_when_standing_on_start_cell_and_late_penalty(scenario):
    inst = scenario([((2, 2), 0)], [{"start": (2, 2), "end": (2, 4), "deadline": 1}])
    state, r0 = step(start(inst), bids_for({(0, 0): 3}))
    state, r1 = step(state, NO_BIDS)
    s = host(state)
    assert (s.task_assign[0], s.task_pickup[0], s.task_complete[0]) == (0, 0, 2)
    assert np.asarray(r0)[0] == -1 and np.asarray(r1)[0] == -1 + 100 - 60 + 50


def test_step__ineligible_and_incapable_agents_cannot_win(scenario):
    inst = scenario(
        [((0, 0), 0), ((0, 1), 2)],
        [{"start": (4, 4), "end": (3, 4), "ability": 2}, {"start": (1, 1), "end": (1, 2)}],
    )
    state = start(inst, lookahead=2, queue=0)
    # agent 0 cannot serve task 0 (ability 2); its bid for it counts as 0
    state, _ = step(state, bids_for({(0, 0): 10, (1, 0): 1, (1, 1): 1}))
    s = host(state)
    assert s.task_agent[:2].tolist() == [1, -1]
    # agent 1 now holds N + 1 = 1 task: ineligible, its bid is ignored
    state, _ = step(state, bids_for({(1, 0): 10, (0, 0): 2}))
    assert host(state).task_agent[:2].tolist() == [1, 0]


def test_step__unawarded_tasks_keep_their_place_and_the_buffer_refills_in_order(scenario):
    inst = scenario(
        [((0, 0), 0), ((4, 4), 0)],
        [{"start": (1, 0), "end": (2, 0), "id": 10 + i} for i in range(5)],
    )
    state = start(inst, lookahead=3, queue=1)
    assert host(state.lookahead).tolist() == [0, 1, 2]
    state, _ = step(state, bids_for({(0, 1): 9}))  # only the middle slot is awarded
    s = host(state)
    assert s.lookahead.tolist() == [0, 2, 3]
    assert int(s.next_task) == 4
    assert np.flatnonzero(env.global_queue(state)).tolist() == [0, 2, 3, 4]


def test_step__tasks_arrive_at_their_creation_step(scenario):
    inst = scenario(
        [((0, 0), 0)],
        [{"start": (1, 0), "end": (2, 0)}, {"start": (3, 0), "end": (4, 0), "create": 2}],
    )
    state = start(inst, lookahead=2)
    seen = []
    for _ in range(3):
        seen.append(host(state.lookahead).tolist()[:2])
        state, _ = step(state, NO_BIDS)
    assert seen == [[0, -1], [0, -1], [0, 1]]


def test_step__padded_agents_never_win_move_or_get_rewards(scenario):
    inst = scenario([((0, 0), 2)], [{"start": (1, 0), "end": (2, 0)}])
    state = start(inst)
    state, r = step(state, bids_for({(0, 0): 1, (1, 0): 10, (2, 0): 10, (3, 0): 10}))
    assert int(host(state.task_agent)[0]) == 0
    state, r = step(state, NO_BIDS)
    assert np.asarray(r).tolist() == [149, 0, 0, 0]
    s = host(state)
    assert s.distance.tolist() == [2, 0, 0, 0] and bool(s.terminated)


def test_step__truncates_at_max_steps_and_stays_frozen(scenario):
    inst = scenario([((0, 0), 0)], [{"start": (4, 4), "end": (0, 4)}])
    state, _ = step(start(inst, max_steps=2), bids_for({(0, 0): 5}))
    state, _ = step(state, NO_BIDS)
    assert bool(state.truncated) and not bool(state.terminated) and int(state.t) == 2
    before = host(state)
    after, r = step(state, bids_for({(0, 0): 10}))
    assert np.asarray(r).tolist() == [0, 0, 0, 0]
    jax.tree_util.tree_map(np.testing.assert_array_equal, before, host(after))
    assert env.metrics(after)["truncated"] == 1.0 and env.metrics(after)["completed"] == 0.0


def test_step__rejects_bids_of_the_wrong_shape(scenario):
    state = start(scenario([((0, 0), 0)], [{"start": (1, 0), "end": (2, 0)}]))
    with pytest.raises(ValueError, match="bids: expected shape"):
        jax.eval_shape(env.step, state, jnp.zeros((SHAPE.num_agents, 4), dtype=jnp.int32))


def test_step__jit_traces_once_for_episodes_of_different_sizes():
    """Different A, M, K, N, grids and horizons padded to one shape share one compiled step."""
    fresh_reset, fresh_step = counted("fresh reset", env.reset), counted("fresh step", env.step)
    configs = [
        EnvConfig(width=3, height=4, num_agents=2, num_tasks=5, lookahead=1, queue=0),
        EnvConfig(width=6, height=2, num_agents=4, num_tasks=6, lookahead=3, queue=1),
        EnvConfig(width=1, height=5, num_agents=3, num_tasks=2, lookahead=2, queue=0),
    ]
    for cfg in configs:
        inst = generate(cfg, seed=3)
        params = env.make_params(SHAPE, cfg.lookahead, cfg.queue, cfg.horizon)
        state = fresh_reset(env.pad_instance(inst, SHAPE), params)
        for _ in range(5):
            state, _ = fresh_step(state, bids_for({(0, 0): 7, (1, 1): 3}))
    assert (TRACES["fresh reset"], TRACES["fresh step"]) == (1, 1)
    # the module's own jitted reset and step serve every test of this file
    assert TRACES["reset"] <= 1 and TRACES["step"] <= 1


# --------------------------------------------------------------------------- observations, bids


def reference_walk(cfg: EnvConfig, seed: int, shape: env.EnvShape):
    """A reference episode and the JAX state, stepped together with the auction bid."""
    inst = generate(cfg, seed)
    sim = ReferenceSim(inst, cfg.lookahead, cfg.queue, cfg.horizon)
    params = env.make_params(shape, cfg.lookahead, cfg.queue, cfg.horizon)
    state = jax.jit(env.reset)(env.pad_instance(inst, shape), params)
    step_jit = jax.jit(env.step)
    while True:
        yield sim, state
        if sim.done:
            return
        bids = auction_bids(sim.view(), np.random.default_rng(0))
        padded = np.zeros((shape.num_agents, shape.lookahead), dtype=np.int32)
        padded[: bids.shape[0], : bids.shape[1]] = bids
        sim.step(bids)
        state, _ = step_jit(state, jnp.asarray(padded))


@pytest.mark.parametrize(
    "cfg",
    [
        EnvConfig(),
        EnvConfig(width=1, height=7, num_agents=3, num_tasks=8, lookahead=1, queue=2),
        EnvConfig(width=9, height=4, num_agents=5, num_tasks=12, lookahead=6, queue=1),
    ],
    ids=lambda c: f"{c.width}x{c.height}_{c.run_name}",
)
def test_observe__equals_core_observation(cfg):
    shape = env.EnvShape(8, 24, 8, 3)
    a, k = cfg.num_agents, cfg.lookahead
    for sim, state in reference_walk(cfg, seed=11, shape=shape):
        got = np.asarray(observe_jax(state))
        assert got.shape == (8, 8, NUM_FEATURES)
        want = observe(sim.view())
        # equal values; the NumPy core writes -0.0 for the (masked) slack of an empty slot
        np.testing.assert_array_equal(got[:a, :k], want, err_msg=f"t={sim.t}")
        assert got[:a, :k][want != 0].tobytes() == want[want != 0].tobytes()
        assert np.all(got[:a, k:, 5:14] == 0) and np.all(got[:a, k:, 14] == 1)
        assert np.all(got[a:, :, :14] == 0) and np.all(got[a:, :, 14] == 1)


def test_auction_policy__equals_core_auction_bids():
    cfg = EnvConfig(width=7, height=3, num_agents=6, num_tasks=15, lookahead=4, queue=1)
    shape = env.EnvShape(8, 24, 8, 3)
    policy = jax.jit(env.auction_policy)
    for sim, state in reference_walk(cfg, seed=5, shape=shape):
        got = np.asarray(policy(jax.random.key(0), view_jax(state)))
        want = auction_bids(sim.view(), np.random.default_rng(0))
        assert got[:6, :4].tolist() == want.tolist()
        assert np.all(got[:6, 4:] == 0)


def test_to_auction_view__equals_reference_view():
    cfg = EnvConfig(width=5, height=6, num_agents=3, num_tasks=9, lookahead=3, queue=2)
    for sim, state in reference_walk(cfg, seed=2, shape=env.EnvShape(4, 12, 4, 2)):
        got, want = env.to_auction_view(view_jax(state)), sim.view()
        for field in want.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(got, field), getattr(want, field), field)


def test_random_policy__levels_cover_0_to_10_evenly_and_depend_on_the_key():
    inst = generate(EnvConfig(num_agents=4, num_tasks=6), seed=0)
    state = reset(env.pad_instance(inst, SHAPE), env.make_params(SHAPE, 3, 1, 50))
    v = view_jax(state)
    policy = jax.jit(jax.vmap(env.random_policy, in_axes=(0, None)))
    draws = np.asarray(policy(jax.random.split(jax.random.key(1), 20000), v))
    assert draws.shape == (20000, SHAPE.num_agents, SHAPE.lookahead)
    counts = np.bincount(draws.ravel(), minlength=11)
    assert counts.size == 11
    expected = draws.size / 11
    assert np.all(np.abs(counts - expected) < 5 * np.sqrt(expected))
    assert not np.array_equal(draws[0], draws[1])
    # every (agent, slot) cell varies and the cells are not copies of each other
    flat = draws.reshape(20000, -1)
    corr = np.corrcoef(flat.T)
    assert np.max(np.abs(corr - np.eye(corr.shape[0]))) < 0.05


# --------------------------------------------------------------------------- batches


def batch_of_instances() -> tuple[list[Instance], list[tuple[int, int, int]]]:
    configs = [
        EnvConfig(width=4, height=3, num_agents=2, num_tasks=6, lookahead=2, queue=1),
        EnvConfig(width=5, height=5, num_agents=4, num_tasks=5, lookahead=3, queue=0),
        EnvConfig(width=2, height=6, num_agents=3, num_tasks=4, lookahead=1, queue=1),
        EnvConfig(width=6, height=6, num_agents=1, num_tasks=6, lookahead=3, queue=1),
    ]
    insts = [generate(cfg, seed=7, episode=i) for i, cfg in enumerate(configs)]
    settings_ = [(c.lookahead, c.queue, min(c.horizon, 60)) for c in configs]
    return insts, settings_


def test_batches__native_and_vmap_equal_one_at_a_time():
    insts, kqh = batch_of_instances()
    k, n, h = (list(x) for x in zip(*kqh, strict=True))
    rng = np.random.default_rng(4)
    steps = 40
    bids = rng.integers(0, 11, size=(steps, SHAPE.num_agents, SHAPE.lookahead, len(insts)))
    bids = jnp.asarray(bids, dtype=jnp.int32)

    def run(state, stream):
        return jax.lax.scan(lambda s, b: env.step(s, b), state, stream)

    inst_b = env.stack_instances(insts, SHAPE)
    params_b = env.make_params(SHAPE, k, n, h)
    native, native_r = jax.jit(lambda i, p, s: run(env.reset(i, p), s))(inst_b, params_b, bids)

    lead = env.to_leading((inst_b, params_b))
    vmapped, vmapped_r = jax.jit(
        jax.vmap(lambda i, p, s: run(env.reset(i, p), s), in_axes=(0, 0, 3))
    )(*lead, bids)
    assert native_r.shape == (steps, SHAPE.num_agents, len(insts))
    np.testing.assert_array_equal(np.moveaxis(np.asarray(vmapped_r), 0, -1), native_r)
    jax.tree_util.tree_map(
        np.testing.assert_array_equal, host(env.to_trailing(vmapped)), host(native)
    )

    for b, inst in enumerate(insts):
        one = reset(env.pad_instance(inst, SHAPE), env.make_params(SHAPE, k[b], n[b], h[b]))
        for t in range(steps):
            one, r = step(one, bids[t, :, :, b])
            np.testing.assert_array_equal(r, native_r[t, :, b])
        jax.tree_util.tree_map(
            np.testing.assert_array_equal, host(one), host(env.unstack(native, b))
        )

    metrics = env.batch_metrics(native)
    assert [m["steps"] for m in metrics] == [float(env.unstack(native, b).t) for b in range(4)]


def test_batches__observe_and_policies_broadcast_over_trailing_batch_axes():
    insts, kqh = batch_of_instances()
    k, n, h = (list(x) for x in zip(*kqh, strict=True))
    state = jax.jit(env.reset)(env.stack_instances(insts, SHAPE), env.make_params(SHAPE, k, n, h))
    v = view_jax(state)
    obs = np.asarray(observe_jax(state))
    assert obs.shape == (SHAPE.num_agents, SHAPE.lookahead, len(insts), NUM_FEATURES)
    bids = np.asarray(env.auction_policy(jax.random.key(0), v))
    assert bids.shape == v.bid_shape == (SHAPE.num_agents, SHAPE.lookahead, len(insts))
    assert np.asarray(env.random_policy(jax.random.key(0), v)).shape == v.bid_shape
    for b in range(len(insts)):
        one = env.unstack(state, b)
        np.testing.assert_array_equal(obs[:, :, b], observe_jax(one))
        np.testing.assert_array_equal(bids[:, :, b], auction_jax_policy(None, view_jax(one)))


def test_run_episode__whole_batch_finishes_and_matches_rollout():
    insts, kqh = batch_of_instances()
    k, n, h = (list(x) for x in zip(*kqh, strict=True))
    state = jax.jit(env.reset)(env.stack_instances(insts, SHAPE), env.make_params(SHAPE, k, n, h))
    key = jax.random.key(3)
    final = jax.jit(lambda s, key: env.run_episode(env.auction_policy, s, key))(state, key)
    assert bool(np.all(np.asarray(final.done)))
    scanned, rewards = jax.jit(lambda s, key: env.rollout(env.auction_policy, s, key, max(h)))(
        state, key
    )
    assert rewards.shape == (max(h), SHAPE.num_agents, len(insts))
    jax.tree_util.tree_map(np.testing.assert_array_equal, host(final), host(scanned))
    np.testing.assert_array_equal(np.asarray(rewards).sum(axis=0), final.reward)


# --------------------------------------------------------------------------- host-side helpers


def test_make_params__rejects_values_outside_the_shape():
    with pytest.raises(ValueError, match="lookahead"):
        env.make_params(SHAPE, SHAPE.lookahead + 1, 0, 10)
    with pytest.raises(ValueError, match="queue"):
        env.make_params(SHAPE, 1, SHAPE.queue + 1, 10)
    with pytest.raises(ValueError, match="max_steps"):
        env.make_params(SHAPE, 1, 0, 0)


def test_pad_instance__rejects_instances_that_do_not_fit():
    inst = generate(EnvConfig(num_agents=5, num_tasks=3), seed=0)
    with pytest.raises(ValueError, match="does not fit"):
        env.pad_instance(inst, SHAPE)


def test_pad_instance__padded_tasks_never_arrive_and_padded_agents_are_masked(scenario):
    inst = scenario([((0, 0), 1)], [{"start": (1, 0), "end": (2, 0), "create": 3}])
    arrays = host(env.pad_instance(inst, SHAPE))
    assert arrays.agent_mask.tolist() == [True, False, False, False]
    assert arrays.task_mask.tolist() == [True] + [False] * 5
    assert arrays.task_create.tolist() == [3] + [env.NEVER] * 5
    assert int(arrays.num_tasks) == 1


def test_module_docstring__example_runs():
    failures, _tests = doctest.testmod(env)
    assert failures == 0
