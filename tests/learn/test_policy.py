"""The exported policy: NumPy inference bit-identical to the JAX network, file checks, no JAX."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fleetbid.contracts.errors import ConfigError
from fleetbid.core.policy import (
    OBSERVATIONS,
    PolicyError,
    contenders,
    context_features,
    decode,
    fast_forward,
    forward,
    load_policy,
    policy_observation,
    split_numpy,
)
from fleetbid.learn import networks
from fleetbid.learn.config import DQNConfig, make_config
from fleetbid.learn.export import export_policy
from fleetbid.learn.runner import greedy_policy
from fleetbid.learn.shaping import learning_reward, observe
from fleetbid.sim import env
from fleetbid.sim.types import EnvConfig

CFG = EnvConfig(num_agents=4, num_tasks=12, lookahead=3)
SPECS = {
    "mlp-features-slot": networks.NetSpec("mlp", "features", 3, (10, 10), hidden=(16, 8)),
    "mlp-context-joint": networks.NetSpec(
        "mlp", "features+context", 3, (10, 10), hidden=(16,), decoding="joint"
    ),
    "mlp-match-joint": networks.NetSpec(
        "mlp", "features+context+match", 3, (10, 10), hidden=(16,), decoding="joint"
    ),
    "cnn-features-slot": networks.NetSpec("cnn", "features", 3, (10, 10), channels=(4, 8)),
}


def _states(episodes: int = 3, steps: int = 40) -> list[env.EnvState]:
    """States of a few random-bid episodes of the JAX simulator (single episodes)."""
    shape = env.EnvShape(CFG.num_agents, CFG.num_tasks, CFG.lookahead, CFG.queue)
    params = env.make_params(shape, CFG.lookahead, CFG.queue, CFG.horizon)
    step = jax.jit(env.step)
    out = []
    rng = np.random.default_rng(0)
    from fleetbid.sim.generator import generate

    for e in range(episodes):
        s = env.reset(env.pad_instance(generate(CFG, 7, e), shape), params)
        for _ in range(steps):
            out.append(s)
            bids = rng.integers(0, 11, size=(CFG.num_agents, CFG.lookahead))
            s, _ = step(s, jnp.asarray(bids, dtype=jnp.int32))
    return out


@pytest.fixture(scope="module")
def states() -> list[env.EnvState]:
    return _states()


@pytest.mark.parametrize("name", sorted(SPECS))
def test_policy__numpy_bids_and_q_values_bit_identical_to_jax(
    name: str, states: list[env.EnvState], tmp_path: Path
) -> None:
    spec = SPECS[name]
    params = networks.init_params(spec, jax.random.PRNGKey(3))
    export_policy(tmp_path, spec, jax.device_get(params))
    policy = load_policy(tmp_path)
    greedy = jax.jit(greedy_policy(spec, params, spec.observation))
    q_jax = jax.jit(lambda o: networks.q_exact(spec, params, o))
    key = jax.random.PRNGKey(0)
    for s in states if spec.architecture == "mlp" else states[::4]:  # NumPy's CNN is slow
        v = env.view(s)
        view = env.to_auction_view(v)
        obs_jax, _ = observe(v, spec.observation)
        obs_np = policy_observation(view, spec.observation)
        np.testing.assert_array_equal(np.asarray(obs_jax), obs_np)
        np.testing.assert_array_equal(np.asarray(q_jax(obs_jax)), policy.q_values(obs_np))
        np.testing.assert_array_equal(np.asarray(greedy(key, v)), policy.bid_levels(view))


def test_policy__jax_training_and_exact_evaluations_agree_to_rounding() -> None:
    spec = SPECS["mlp-features-slot"]
    params = networks.init_params(spec, jax.random.PRNGKey(1))
    obs = jax.random.uniform(jax.random.PRNGKey(2), (64, spec.num_features))
    fast = networks.q_values(spec, params, obs)
    exact = networks.q_exact(spec, params, obs)
    np.testing.assert_allclose(np.asarray(fast), np.asarray(exact), rtol=1e-5, atol=1e-6)


def test_decode__joint_is_best_slot_level_pair_and_no_bid_only_on_earliest_slot() -> None:
    q = np.zeros((2, 3, 11), dtype=np.float32)
    q[0, 1, 4] = 2.0  # agent 0: best pair (slot 1, level 4)
    q[0, 2, 0] = 9.0  # "no bid" on a later slot is not a decision
    q[1, :, 0] = 5.0  # agent 1: "no bid" wins on its earliest biddable slot (1)
    ok = np.array([[True, True, True], [False, True, True]])
    assert decode(np, q, ok, "joint").tolist() == [[0, 4, 0], [0, 0, 0]]
    assert decode(np, q, ok, "slot").tolist() == [[0, 4, 0], [0, 0, 0]]


def test_context_features__jax_equals_numpy(states: list[env.EnvState]) -> None:
    n_ctx = len(OBSERVATIONS["features+context"]) - len(OBSERVATIONS["features"])
    for s in states[::5]:
        v = env.view(s)
        obs_jax, _ = observe(v, "features+context")
        view = env.to_auction_view(v)
        obs_np = policy_observation(view, "features+context")
        assert obs_np.shape[-1] - n_ctx == obs_jax.shape[-1] - n_ctx
        np.testing.assert_array_equal(np.asarray(obs_jax), obs_np)
    ctx = context_features(
        np,
        obs_np[..., : obs_np.shape[-1] - n_ctx],
        np.ones(view.num_agents, bool),
        view.agent_eligible,
        view.capable(),
        view.slot_valid,
        np.float32(1 / view.num_agents),
        np.float32(1 / view.num_slots),
    )
    assert ctx.shape == (view.num_agents, view.num_slots, n_ctx)


# --------------------------------------------------------------------------- file checks


@pytest.fixture()
def exported(tmp_path: Path) -> Path:
    spec = SPECS["mlp-features-slot"]
    export_policy(tmp_path, spec, jax.device_get(networks.init_params(spec, jax.random.PRNGKey(0))))
    return tmp_path


def _edit_meta(folder: Path, **changes: object) -> None:
    meta = json.loads((folder / "policy.json").read_text())
    meta.update(changes)
    (folder / "policy.json").write_text(json.dumps(meta))


def test_load_policy__checks_k_and_version(exported: Path) -> None:
    assert load_policy(exported, lookahead=3).lookahead == 3
    with pytest.raises(PolicyError, match="trained for K=3, not K=5"):
        load_policy(exported, lookahead=5)
    _edit_meta(exported, version=99)
    with pytest.raises(PolicyError, match="policy version 99"):
        load_policy(exported)


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda d: (d / "policy.npz").unlink(), "policy.npz is missing"),
        (lambda d: (d / "policy.npz").write_bytes(b"PK\x03\x04 not a zip"), "cannot read"),
        (lambda d: (d / "policy.json").write_text("{"), "cannot read"),
        (lambda d: _edit_meta(d, format="other"), "not a fleetbid policy"),
        (lambda d: _edit_meta(d, features=["agent_x"]), "features differ"),
        (lambda d: _edit_meta(d, hidden=[16, 9]), "array W1 is float32"),
        (lambda d: _edit_meta(d, architecture="rnn"), "unknown architecture"),
    ],
)
def test_load_policy__refuses_damaged_files_with_one_line(
    exported: Path, damage: object, message: str
) -> None:
    damage(exported)  # type: ignore[operator]
    with pytest.raises(PolicyError, match=message) as info:
        load_policy(exported)
    assert isinstance(info.value, ConfigError)  # the CLI's exit-2 path
    assert "\n" not in str(info.value)


def test_load_policy__runs_in_a_process_where_jax_cannot_be_imported(exported: Path) -> None:
    code = textwrap.dedent(
        f"""
        import sys
        class Block:
            def find_spec(self, name, path=None, target=None):
                if name == "jax" or name.startswith(("jax.", "jaxlib", "optax")):
                    raise ImportError(f"blocked: {{name}}")
        sys.meta_path.insert(0, Block())
        import numpy as np
        from fleetbid.core.policy import load_policy
        from fleetbid.sim.generator import generate
        from fleetbid.sim.reference import ReferenceSim
        from fleetbid.sim.types import EnvConfig
        policy = load_policy({str(exported)!r}, lookahead=3)
        inst = generate(EnvConfig(num_agents=4, num_tasks=12, lookahead=3), 1, 0)
        sim = ReferenceSim(inst, 3, 0, 300)
        sim.run(lambda view: policy(view, None))
        assert not any(m == "jax" or m.startswith("jax.") for m in sys.modules)
        print("completed", sim.completed)
        """
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    assert "completed" in done.stdout


@pytest.mark.parametrize("tight", [True, False])
def test_fast_forward__bound_holds_on_random_networks(tight: bool) -> None:
    rng = np.random.default_rng(5)
    for trial in range(20):
        widths = [15, int(rng.integers(1, 300)), int(rng.integers(1, 300)), 11][: 2 + trial % 3]
        widths[-1] = 11
        scale = 10.0 ** rng.uniform(-3, 3)
        params = {}
        for i in range(len(widths) - 1):
            w = rng.normal(0, scale / np.sqrt(widths[i]), (widths[i], widths[i + 1]))
            params[f"W{i}"] = w.astype(np.float32)
            params[f"b{i}"] = rng.normal(0, scale, widths[i + 1]).astype(np.float32)
        meta = {"architecture": "mlp", "layers": len(widths) - 1}
        obs = rng.uniform(-2, 2, (50, 3, 15)).astype(np.float32)
        exact = np.asarray(forward(meta, params, obs, np, split_numpy), dtype=np.float64)
        q, err = fast_forward(meta, params, obs, tight=tight)
        assert q.shape == err.shape == exact.shape
        assert np.all(np.abs(exact - q) <= err), trial
        if tight:
            assert np.all(err < 1e-2 * (np.abs(exact).max() + scale))  # a bound, not a blanket


@pytest.mark.parametrize("decoding", ["slot", "joint"])
def test_bid_levels__near_ties_fall_back_to_the_exact_values(
    decoding: str, states: list[env.EnvState], tmp_path: Path
) -> None:
    """Output columns that tie exactly or differ in the last bits: the fast path cannot tell
    them apart, recomputes those agents exactly, and bids as decoding the exact Q-values."""
    spec = networks.NetSpec("mlp", "features", 3, (10, 10), hidden=(32,), decoding=decoding)
    params = jax.device_get(networks.init_params(spec, jax.random.PRNGKey(4)))
    w, b = np.array(params["W1"]), np.array(params["b1"])
    w[:, 7] = w[:, 3]  # an exact tie between levels 3 and 7
    b[7] = b[3]
    w[:, 9] = np.nextafter(w[:, 2], np.float32(np.inf))  # a near tie, 1 ulp apart
    b[9] = b[2]
    b[5] = b[6] + np.float32(1e-3)  # levels 5 and 6 differ in the bias only
    w[:, 5] = w[:, 6]
    params = {**params, "W1": w, "b1": b}
    export_policy(tmp_path, spec, params)
    policy = load_policy(tmp_path)
    unsure = 0
    for s in states:
        view = env.to_auction_view(env.view(s))
        obs = policy_observation(view, spec.observation)
        exact = decode(np, policy.q_values(obs), view.biddable(), decoding)
        np.testing.assert_array_equal(policy.bid_levels(view), exact)
        q, err = fast_forward(policy.meta, policy.params, obs)
        unsure += int(contenders(q, err, view.biddable(), decoding).sum())
    assert unsure > 0, "the near ties should have needed the exact path"


def test_context_features__large_fleet_path_equals_the_pairwise_one() -> None:
    """Fleets above 32 agents take the sorted path; ties and far (non-bidding) pairs included."""
    from fleetbid.core import policy as core_policy

    rng = np.random.default_rng(11)
    for _ in range(10):
        a, k = int(rng.integers(33, 120)), int(rng.integers(1, 8))
        dist = (rng.integers(0, 6, (a, k)) / 5).astype(np.float32)  # many ties
        ok = rng.random((a, k)) < 0.7
        bidding = np.where(ok, dist, np.float32(2.0))
        others = np.where(np.eye(a, dtype=bool)[:, :, None], np.float32(2.0), bidding[None])
        got = core_policy._others_sorted(bidding, dist)
        np.testing.assert_array_equal(got[0], others.min(axis=1))
        np.testing.assert_array_equal(got[1], (others < dist[:, None, :]).sum(axis=1))


def test_match_features__jax_equals_numpy_in_rollout_states(states: list[env.EnvState]) -> None:
    some = 0
    for s in states:
        v = env.view(s)
        obs_jax, _ = observe(v, "features+context+match")
        obs_np = policy_observation(env.to_auction_view(v), "features+context+match")
        np.testing.assert_array_equal(np.asarray(obs_jax), obs_np)
        some += int(obs_np[..., -2].sum() > 0)
    assert some > 0  # the busy-aware matching gives some agent a task in some round


def _penalty(cfg: DQNConfig, batch: env.EnvState, bids: np.ndarray, ok: np.ndarray) -> Any:
    """The learning-only cost ``learning_reward`` charges each agent for ``bids`` in ``batch``
    (a one-episode batch; the environment reward is 0 here): the same whether the matching is
    solved again or read from the round's observation, as the trainer passes it."""
    zero = jnp.zeros((1, ok.shape[0]))
    args = (cfg, batch, batch, zero, jnp.asarray(bids)[None], jnp.asarray(ok)[None])
    obs = jax.vmap(lambda st: observe(env.view(st), cfg.observation)[0])(batch)
    solved, read = (np.asarray(learning_reward(*args, o))[0] for o in (None, obs))
    np.testing.assert_array_equal(solved, read)
    return -solved / cfg.reward_scale


def test_match_penalty__charges_decisions_that_leave_the_busy_aware_matching(
    states: list[env.EnvState],
) -> None:
    from fleetbid.core.matching import busy_matching_bids

    cfg = make_config("fleetbid", agents=CFG.num_agents, tasks=CFG.num_tasks, lookahead=3)
    assert cfg.match_penalty > 0
    charged = 0
    for s in states[::3]:
        view = env.to_auction_view(env.view(s))
        ok = view.biddable()
        if not ok.any() or bool(s.done):
            continue
        batch = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], s)
        follow = busy_matching_bids(view, np.random.default_rng(0))
        deviate = np.where(ok, 10, 0) - follow  # every other biddable task, not the matched one
        got = [_penalty(cfg, batch, bids, ok) for bids in (follow, deviate)]
        np.testing.assert_array_equal(got[0], 0.0)  # following the matching costs nothing
        expected = np.where(ok.any(axis=1), cfg.match_penalty, 0.0)
        np.testing.assert_allclose(got[1], expected, rtol=1e-6)
        charged += 1
    assert charged > 3
