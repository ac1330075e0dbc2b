"""``env.sharded_run_episode``: a batch split over devices gives the states of ``run_episode``.

In this process JAX has one CPU device; the two-device case runs in a subprocess that starts
XLA with two host devices (``--xla_force_host_platform_device_count=2``), as
``bench/bench_sim_layout.py`` does to use both cores.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from fleetbid.sim import env
from fleetbid.sim.types import EnvConfig

SCRIPT = textwrap.dedent(
    """
    import json
    import jax, numpy as np
    from fleetbid.sim import env
    from fleetbid.sim.types import EnvConfig

    out = {"devices": len(jax.devices())}
    for name, cfg in (
        ("grid", EnvConfig(num_agents=3, num_tasks=8, lookahead=2, queue=1)),
        ("floor", EnvConfig(layout="fleetbid-warehouse", num_agents=4, num_tasks=10)),
    ):
        inst, params = env.generate_batch(cfg, 3, 6)
        state = jax.jit(env.reset)(inst, params)
        key = jax.random.key(0)
        split = env.sharded_run_episode(env.auction_policy)(state, key)
        whole = jax.jit(lambda s, k: env.run_episode(env.auction_policy, s, k))(state, key)
        same = jax.tree_util.tree_map(
            lambda a, b: bool(np.array_equal(np.asarray(a), np.asarray(b))), split, whole
        )
        rnd = env.sharded_run_episode(env.random_policy)(state, key)
        out[name] = {
            "same": bool(jax.tree_util.tree_all(same)),
            "completed": np.asarray(split.completed).tolist(),
            "random_done": bool(np.asarray(rnd.done).all()),
        }
    try:
        env.sharded_run_episode(env.auction_policy)(jax.tree_util.tree_map(
            lambda x: x, env.reset(*env.generate_batch(EnvConfig(), 0, 3))), jax.random.key(0))
    except ValueError as exc:
        out["odd"] = str(exc)
    print(json.dumps(out))
    """
)


def test_sharded__two_devices_give_the_states_of_run_episode() -> None:
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT],
        env={**os.environ, "XLA_FLAGS": flags.strip(), "JAX_PLATFORMS": "cpu"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["devices"] == 2
    for name in ("grid", "floor"):
        assert out[name]["same"], (name, out)
        assert out[name]["random_done"], (name, out)
        assert len(out[name]["completed"]) == 6 and min(out[name]["completed"]) > 0, out
    assert "batch" in out["odd"] and "multiple of 2" in out["odd"], out


def test_sharded__one_device_is_run_episode_and_refuses_no_batch() -> None:
    cfg = EnvConfig(layout="fleetbid-warehouse", num_agents=3, num_tasks=6)
    inst, params = env.generate_batch(cfg, 1, 4)
    state = jax.jit(env.reset)(inst, params)
    key = jax.random.key(5)
    split = env.sharded_run_episode(env.auction_policy, jax.local_devices()[:1])(state, key)
    whole = jax.jit(lambda s, k: env.run_episode(env.auction_policy, s, k))(state, key)
    leaves = zip(jax.tree_util.tree_leaves(split), jax.tree_util.tree_leaves(whole), strict=True)
    for a, b in leaves:
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    single = env.reset(*env.generate_batch(cfg, 1, [0]))
    one = jax.tree_util.tree_map(lambda x: x[..., 0] if x.ndim and x.shape[-1] == 1 else x, single)
    with pytest.raises(ValueError, match="one batch axis"):
        env.sharded_run_episode(env.auction_policy)(one, key)
