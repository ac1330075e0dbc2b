"""The JAX Hungarian algorithm equals the NumPy one bit for bit (``fleetbid.learn.assign``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from fleetbid.core.matching import assign as assign_numpy
from fleetbid.learn.assign import assign as assign_jax


def test_assign__jax_equals_numpy_including_ties_under_vmap() -> None:
    rng = np.random.default_rng(7)
    for n, m in [(1, 1), (3, 5), (5, 9), (5, 15), (6, 6)]:
        costs = rng.integers(0, 4, size=(64, n, m))  # small range: many tied optima
        got = np.asarray(jax.jit(jax.vmap(assign_jax))(jnp.asarray(costs, dtype=jnp.int32)))
        want = np.stack([assign_numpy(c) for c in costs])
        np.testing.assert_array_equal(got, want)
        assert (want >= 0).sum(axis=1).tolist() == [n] * len(costs)
