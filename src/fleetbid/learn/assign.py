"""The Hungarian algorithm of :func:`fleetbid.core.matching.assign` in JAX, step for step.

Integer costs and the same tie rules (first minimum) make the result equal to the NumPy one
bit for bit, inside ``jit`` and ``vmap`` (the loops are ``lax`` loops of at most ``n`` and
``n + 1`` iterations per row).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from jax import Array

from fleetbid.core.matching import BIG


def assign(cost: Array) -> Array:
    """``(m,)`` int32: the row (0-based) assigned to each column of the ``(n, m)`` integer
    ``cost`` (``n <= m``) in a minimum-cost assignment of every row, −1 for a free column."""
    n, m = cost.shape
    i32 = jnp.int32
    a = jnp.concatenate([jnp.full((n, 1), BIG, dtype=i32), cost.astype(i32)], axis=1)
    cols = jnp.arange(m + 1, dtype=i32)

    def row(i: Array, carry: tuple[Array, Array, Array, Array]) -> tuple[Array, ...]:
        u, v, p, way = carry
        p = p.at[0].set(i)
        minv = jnp.full(m + 1, BIG, dtype=i32)
        used = jnp.zeros(m + 1, dtype=bool)

        def searching(s: Any) -> Any:
            _, _, p, _, _, _, j0 = s
            return p[j0] != 0

        def search(s: Any) -> Any:
            u, v, p, way, minv, used, j0 = s
            used = used | (cols == j0)
            i0 = p[j0]
            cur = a[i0 - 1] - u[i0] - v
            better = ~used & (cur < minv)
            minv = jnp.where(better, cur, minv)
            way = jnp.where(better, j0, way)
            masked = jnp.where(used, BIG, minv)
            j1 = jnp.argmin(masked).astype(i32)
            delta = masked[j1]
            u = u.at[p].add(jnp.where(used, delta, 0))
            v = jnp.where(used, v - delta, v)
            minv = jnp.where(used, minv, minv - delta)
            return u, v, p, way, minv, used, j1

        u, v, p, way, _, _, j0 = jax.lax.while_loop(
            searching, search, (u, v, p, way, minv, used, i32(0))
        )

        def augment(s: tuple[Array, Array]) -> tuple[Array, Array]:
            p, j0 = s
            j1 = way[j0]
            return p.at[j0].set(p[j1]), j1

        p, _ = jax.lax.while_loop(lambda s: s[1] != 0, augment, (p, j0))
        return u, v, p, way

    init = (
        jnp.zeros(n + 1, dtype=i32),
        jnp.zeros(m + 1, dtype=i32),
        jnp.zeros(m + 1, dtype=i32),
        jnp.zeros(m + 1, dtype=i32),
    )
    _, _, p, _ = jax.lax.fori_loop(1, n + 1, row, init)
    return p[1:] - 1
