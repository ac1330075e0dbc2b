"""Exported DQN policies: the framework-free file format and its NumPy inference (SPEC §6).

A trained bidder is a folder with two files::

    policy.json  {"format": "fleetbid-policy", "version": 1, "architecture": "mlp" | "cnn",
                  "observation": "features" | "features+context" | "features+context+match",
                  "features": [...names...],
                  "lookahead": K, "grid": [W, H], "hidden": [...], "channels": [...], ...}
    policy.npz   the weights: W0, b0, …, W{L-1}, b{L-1} (MLP) or C0, c0, C1, c1, W, b (CNN)

:func:`load_policy` checks both files and returns a :class:`Policy`, whose
:meth:`Policy.bid_levels` gives the ``(A, K)`` greedy bid levels (ε = 0) for an
:class:`~fleetbid.core.types.AuctionView`. It is NumPy only: the fleet server and the robot
agents run policies without JAX.

**Bit-identical to the trainer.** A float32 dot product's value depends on the order of its
additions and on whether the compiler fuses a multiply and an add into one FMA, so a NumPy
``x @ W`` and XLA's differ in the last bits, and a bid level (an ``argmax``) can flip where two
Q-values nearly tie. :func:`forward` therefore computes every layer in a fixed order with
products that are exact in float32: each operand is split into a high and a low half of at most
12 significant bits (by masking mantissa bits), so each partial product has at most 24 bits and
is exact, and ``acc + a·b`` rounds the same whether or not it is fused. :func:`forward` is
written once for any array module; the trainer (``fleetbid.learn.networks``) runs the very same
function on JAX arrays, and the tests assert bit-identical Q-values.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from fleetbid.contracts.errors import ConfigError
from fleetbid.contracts.runs import POLICY_JSON, POLICY_NPZ
from fleetbid.core.auction import NUM_LEVELS
from fleetbid.core.matching import MATCH_FEATURES, match_features_numpy
from fleetbid.core.observation import FEATURES, observe
from fleetbid.core.types import AuctionView, IntArray

POLICY_FORMAT = "fleetbid-policy"
POLICY_VERSION = 1
ARCHITECTURES = ("mlp", "cnn")

#: Extra per-(agent, slot) values of the ``features+context`` observation: how this agent
#: compares with the other eligible agents that could take the same task, and how full the
#: round is. All are derived from the §6 features with exact operations (min, subtraction, one
#: multiplication), so NumPy and JAX compute them bit for bit alike.
CONTEXT_FEATURES: tuple[str, ...] = (
    "gap_other",  # own dist_to_start − the nearest other eligible bidder's, clipped to [−1, 1]
    "gap_busy",  # own dist_to_start − the nearest busy agent's (from its effective position)
    "rank_other",  # other eligible bidders strictly nearer this task / A
    "gap_slot",  # own dist_to_start − own nearest biddable task's
    "eligible_share",  # eligible agents / A
    "slots_share",  # occupied look-ahead slots / K
)
OBSERVATIONS: dict[str, tuple[str, ...]] = {
    "features": FEATURES,
    "features+context": FEATURES + CONTEXT_FEATURES,
    "features+context+match": FEATURES + CONTEXT_FEATURES + MATCH_FEATURES,
}
GRID_CHANNELS = 3  # effective position, task start, task end (the report's grid encoding)

#: How Q-values become bids. ``slot`` (the report, Algorithm 3): each (agent, slot) gets its own
#: ``argmax`` level, and the look-ahead rule keeps the agent's highest. ``joint``: the agent's
#: decision is the (slot, level) pair of highest Q — the same decision the §6 transition stores
#: and its target maximises over — bid on that slot alone; "no bid" (level 0) is one decision,
#: represented on the agent's earliest biddable slot.
DECODINGS = ("slot", "joint")

_DIST = FEATURES.index("dist_to_start")
_MASK_HI = 0xFFFFF000  # keeps sign, exponent and the top 11 stored mantissa bits


class PolicyError(ConfigError):
    """A policy file that cannot be used; the message names the file (or option) and why.

    A :class:`~fleetbid.sim.types.ConfigError` (a ``ValueError``), so every command line and
    service path that reports bad input in one line (exit status 2) reports this one too.
    """


# --------------------------------------------------------------------------- exact arithmetic

Split = Callable[[Any], tuple[Any, Any]]
"""``x -> (hi, lo)`` with ``hi + lo == x`` exactly and at most 12 significant bits in each."""


def split_numpy(x: Any) -> tuple[Any, Any]:
    """:data:`Split` for float32 NumPy arrays."""
    x = np.ascontiguousarray(x, dtype=np.float32)
    hi = (x.view(np.uint32) & np.uint32(_MASK_HI)).view(np.float32)
    return hi, x - hi


def exact_dense(split: Split, x: Any, w: Any, b: Any) -> Any:
    """``x @ w + b`` in a fixed order of exact partial products; ``x`` is ``(..., n)``.

    The sum is ``b + x₀ʰw₀ʰ + x₀ʰw₀ˡ + x₀ˡw₀ʰ + x₀ˡw₀ˡ + x₁ʰw₁ʰ + …``, left to right, one
    addition at a time (XLA keeps the order of a chain of additions; so does NumPy).
    """
    xh, xl = split(x)
    wh, wl = split(w)
    acc = b
    for i in range(w.shape[0]):
        a, c = xh[..., i : i + 1], xl[..., i : i + 1]
        acc = acc + a * wh[i]
        acc = acc + a * wl[i]
        acc = acc + c * wh[i]
        acc = acc + c * wl[i]
    return acc


def exact_conv3x3(split: Split, xp: Any, x: Any, k: Any, b: Any) -> Any:
    """'Same'-padded 3×3 convolution of ``(N, H, W, C)`` by ``(3, 3, C, O)``: the patches
    ``(N, H, W, 9C)`` (order dy, dx, c) through :func:`exact_dense`."""
    height, width = x.shape[-3], x.shape[-2]
    pad = [(0, 0)] * (x.ndim - 3) + [(1, 1), (1, 1), (0, 0)]
    padded = xp.pad(x, pad)
    patches = xp.concatenate(
        [padded[..., dy : dy + height, dx : dx + width, :] for dy in range(3) for dx in range(3)],
        axis=-1,
    )
    return exact_dense(split, patches, k.reshape((-1, k.shape[-1])), b)


def max_pool2(x: Any) -> Any:
    """2×2 max-pooling (floor) of ``(..., H, W, C)``."""
    h, w, c = x.shape[-3] // 2, x.shape[-2] // 2, x.shape[-1]
    lead = x.shape[:-3]
    x = x[..., : 2 * h, : 2 * w, :].reshape((*lead, h, 2, w, 2, c))
    return x.max(axis=(-4, -2))


def grid_encoding(xp: Any, obs: Any, grid: tuple[int, int]) -> Any:
    """The report's grid encoding from the §6 features: ``(..., H, W, 3)`` one-hot planes of
    the effective position, the task start and the task end (cells recovered exactly)."""
    width, height = grid
    cols = xp.arange(width, dtype=xp.float32)
    rows = xp.arange(height, dtype=xp.float32)
    planes = []
    for fx, fy in (
        ("agent_x", "agent_y"),
        ("task_start_x", "task_start_y"),
        ("task_end_x", "task_end_y"),
    ):
        x = xp.rint(obs[..., FEATURES.index(fx)] * xp.float32(max(width - 1, 1)))
        y = xp.rint(obs[..., FEATURES.index(fy)] * xp.float32(max(height - 1, 1)))
        one_x = (cols == x[..., None]).astype(xp.float32)  # (..., W)
        one_y = (rows == y[..., None]).astype(xp.float32)  # (..., H)
        planes.append(one_y[..., :, None] * one_x[..., None, :])
    return xp.stack(planes, axis=-1)


def forward(
    meta: Mapping[str, Any], params: Mapping[str, Any], obs: Any, xp: Any, split: Split
) -> Any:
    """Q-values ``(..., 11)`` of the network ``meta`` describes, in exact fixed-order arithmetic.

    ``xp`` is ``numpy`` or ``jax.numpy`` (only operators, slicing, ``pad``, ``stack``,
    ``maximum``, ``rint``, ``arange``, ``reshape`` and ``max`` are used), ``split`` the matching
    :data:`Split`. ``obs`` is ``(..., F)`` in the layout of ``meta["features"]``.
    """
    relu = lambda v: xp.maximum(v, xp.float32(0.0))  # noqa: E731
    if meta["architecture"] == "mlp":
        x = obs
        layers = int(meta["layers"])
        for i in range(layers):
            x = exact_dense(split, x, params[f"W{i}"], params[f"b{i}"])
            if i < layers - 1:
                x = relu(x)
        return x
    grid = (int(meta["grid"][0]), int(meta["grid"][1]))
    x = grid_encoding(xp, obs, grid)
    for i in range(2):
        x = max_pool2(relu(exact_conv3x3(split, xp, x, params[f"C{i}"], params[f"c{i}"])))
    x = x.reshape((*x.shape[:-3], -1))
    return exact_dense(split, x, params["W"], params["b"])


# --------------------------------------------------------------------------- observations


def context_features(
    xp: Any,
    obs: Any,
    agent_mask: Any,
    eligible: Any,
    capable: Any,
    slot_valid: Any,
    inv_agents: Any,
    inv_slots: Any,
) -> Any:
    """``(A, K, 6)`` :data:`CONTEXT_FEATURES` from the ``(A, K, F)`` §6 features.

    ``agent_mask`` ``(A,)`` marks real agents (all of them in NumPy; the JAX simulator pads),
    ``eligible`` ``(A,)``, ``capable`` ``(A, K)`` and ``slot_valid`` ``(K,)`` are the view's
    masks; ``inv_agents`` and ``inv_slots`` are the float32 reciprocals ``1/A`` and ``1/K`` of
    the real sizes. A busy agent is a real agent that is not eligible: the distance from its
    effective position (the end of its last task) tells how well placed it will be once free.
    Pairs the agent cannot bid on get zeros in the per-pair columns.
    """
    f32 = xp.float32
    num_agents = obs.shape[0]
    dist = obs[..., _DIST]
    ok = eligible[:, None] & capable  # (A, K) pairs whose bid can count
    busy = (agent_mask & ~eligible)[:, None] & capable
    far, lo, hi = f32(2.0), f32(-1.0), f32(1.0)
    bidding = xp.where(ok, dist, far)  # (A, K)
    if xp is np and num_agents > 32:
        nearest_other, count = _others_sorted(bidding, dist)
    else:  # the (A, A', K) comparison: small fleets and traced code (JAX)
        self_pair = xp.eye(num_agents, dtype=bool)[:, :, None]  # (A, A', 1)
        others = xp.where(self_pair, far, bidding[None, :, :])  # (A, A', K)
        nearest_other = others.min(axis=1)
        count = (others < dist[:, None, :]).sum(axis=1)
    gap_other = xp.clip(dist - nearest_other, lo, hi)
    gap_busy = xp.clip(dist - xp.where(busy, dist, far).min(axis=0)[None, :], lo, hi)
    nearer = count.astype(f32) * inv_agents
    gap_slot = dist - xp.where(ok, dist, far).min(axis=1, keepdims=True)
    zero = f32(0.0)
    per_pair = [xp.where(ok, v, zero) for v in (gap_other, gap_busy, nearer, gap_slot)]
    shape = dist.shape
    share = xp.broadcast_to(eligible.sum().astype(f32) * inv_agents, shape)
    slots = xp.broadcast_to(slot_valid.sum().astype(f32) * inv_slots, shape)
    return xp.stack([*per_pair, share, slots], axis=-1)


def _others_sorted(bidding: Any, dist: Any) -> tuple[Any, Any]:
    """``(A, K)`` the nearest *other* bidder's distance and how many others are strictly
    nearer than the agent, per task, in ``O(A·K·log A)`` (for large fleets on the server):
    the same values as the ``(A, A', K)`` comparison of :func:`context_features`."""
    num_slots = bidding.shape[1]
    order = np.argsort(bidding, axis=0, kind="stable")
    ranked = np.take_along_axis(bidding, order, axis=0)
    is_first = np.zeros(bidding.shape, dtype=bool)
    is_first[order[0], np.arange(num_slots)] = True
    nearest_other = np.where(is_first, ranked[1], ranked[0])
    count = np.empty(bidding.shape, dtype=np.int64)
    for k in range(num_slots):
        count[:, k] = np.searchsorted(ranked[:, k], dist[:, k], side="left")
    count -= bidding < dist  # the agent itself, where it is among the nearer ones
    return nearest_other, count


def policy_observation(view: AuctionView, observation: str) -> npt.NDArray[np.float32]:
    """The ``(A, K, F)`` observation a policy trained on ``observation`` sees for ``view``."""
    obs = observe(view)
    if observation == "features":
        return obs
    inv_a = np.float32(1.0) / np.float32(max(view.num_agents, 1))
    inv_k = np.float32(1.0) / np.float32(max(view.num_slots, 1))
    mask = np.ones(view.num_agents, dtype=bool)
    ctx = context_features(
        np, obs, mask, view.agent_eligible, view.capable(), view.slot_valid, inv_a, inv_k
    )
    parts = [obs, ctx.astype(np.float32)]
    if observation == "features+context+match":
        parts.append(
            match_features_numpy(
                view.distance_to_start(), view.capable(), view.agent_eligible, view.slot_valid
            )
        )
    return np.concatenate(parts, axis=-1)


# --------------------------------------------------------------------------- decisions


def decision_mask(xp: Any, ok: Any) -> Any:
    """``(…, K, 11)``: the (slot, level) decisions an agent with bid mask ``ok`` ``(…, K)`` has:
    levels 1–10 on each slot it may bid on, and level 0 ("no bid") once, on its earliest one."""
    num_slots = ok.shape[-1]
    first = xp.argmax(ok, axis=-1)
    is_first = xp.arange(num_slots) == first[..., None]
    positive = xp.arange(NUM_LEVELS) > 0
    return ok[..., None] & (positive | is_first[..., None])


def decode(xp: Any, q: Any, ok: Any, decoding: str) -> Any:
    """``(…, K)`` bid levels from ``(…, K, 11)`` Q-values and the ``(…, K)`` bid mask.

    Ties go to the earliest slot and the lowest level (first maximum), in NumPy and JAX alike.
    """
    if decoding == "slot":
        return xp.where(ok, xp.argmax(q, axis=-1), 0)
    num_slots = q.shape[-2]
    flat = xp.where(decision_mask(xp, ok), q, -xp.inf).reshape((*q.shape[:-2], -1))
    best = xp.argmax(flat, axis=-1)
    slot, level = best // NUM_LEVELS, best % NUM_LEVELS
    chosen = xp.arange(num_slots) == slot[..., None]
    return xp.where(chosen & ok.any(axis=-1)[..., None], level[..., None], 0)


# --------------------------------------------------------------------------- the policy file


@dataclass(frozen=True)
class Policy:
    """An exported Q-network with its description; NumPy inference."""

    meta: dict[str, Any]
    params: dict[str, npt.NDArray[np.float32]]

    @property
    def lookahead(self) -> int:
        return int(self.meta["lookahead"])

    @property
    def observation(self) -> str:
        return str(self.meta["observation"])

    @property
    def decoding(self) -> str:
        return str(self.meta["decoding"])

    def q_values(self, obs: npt.ArrayLike) -> npt.NDArray[np.float32]:
        """``(..., F)`` observations → ``(..., 11)`` Q-values (bit-identical to the trainer)."""
        x = np.asarray(obs, dtype=np.float32)
        return np.asarray(forward(self.meta, self.params, x, np, split_numpy), dtype=np.float32)

    def bid_levels(self, view: AuctionView) -> IntArray:
        """``(A, K)`` greedy bid levels (ε = 0); 0 where the agent cannot bid (SPEC §3).

        The same levels as decoding :meth:`q_values`, computed fast: only the (agent, slot)
        pairs the agent may bid on are evaluated (the others cannot be chosen); an MLP's
        Q-values come from BLAS with a bound on their distance to the exact ones
        (:func:`fast_forward`), and only the pairs that bound cannot rule out are recomputed
        exactly (:func:`contenders`).
        """
        with _one_blas_thread():
            return self._bid_levels(view)

    def _bid_levels(self, view: AuctionView) -> IntArray:
        obs = policy_observation(view, self.observation)
        ok = view.biddable()
        if self.meta["architecture"] != "mlp" or not ok.any():
            return decode(np, self.q_values(obs), ok, self.decoding).astype(np.int64)
        q = np.zeros((*ok.shape, NUM_LEVELS))
        err = np.zeros_like(q)
        q[ok], err[ok] = fast_forward(self.meta, self.params, obs[ok], tight=False)
        redo = contenders(q, err, ok, self.decoding)
        if redo.any():  # a tighter bound for the pairs the cheap one leaves open
            q[redo], err[redo] = fast_forward(self.meta, self.params, obs[redo], tight=True)
            redo = contenders(q, err, ok, self.decoding)
        if redo.any():  # float32 values are exact in the float64 array
            q[redo] = self.q_values(obs[redo])
        return decode(np, q, ok, self.decoding).astype(np.int64)

    def __call__(self, view: AuctionView, rng: np.random.Generator) -> IntArray:
        """A :data:`fleetbid.core.dispatchers.Dispatcher`: ``(view, rng) -> bids``."""
        return self.bid_levels(view)


_U32 = 2.0**-24  # unit roundoff of float32
_BLAS: list[Any] = []


def _one_blas_thread() -> Any:
    """A context in which BLAS runs on one thread: a round's products are small, and a BLAS
    that spreads them over busy cores waits for the slowest (measured 20x slower under load
    on 2 cores); the server and robot processes have other work for the other cores."""
    if not _BLAS:
        from threadpoolctl import ThreadpoolController

        _BLAS.append(ThreadpoolController())
    return _BLAS[0].limit(limits=1, user_api="blas")


def fast_forward(
    meta: Mapping[str, Any], params: Mapping[str, Any], obs: Any, tight: bool = True
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """An MLP's Q-values by float32 BLAS, and a bound on how far :func:`forward` can be.

    Returns ``(q, err)`` with ``|forward(obs) - q| <= err`` elementwise. Per layer, with ``x̂``
    the exact path's input, ``x̃`` this one's and ``e >= |x̂ - x̃|``: the exact path rounds
    ``m = 4n`` additions (error at most ``m·u·(|b| + |x̂|·|W|)``: its partial products are
    exact and share the signs of ``x·w``), BLAS some order of ``n + 1`` (at most
    ``(n+1)·u·(|b| + |x̃|·|W|)``), and the inputs differ by at most ``e·|W|``. With
    ``|x̂| <= |x̃| + e`` and ``c = (5n+1)·u`` the sum is at most
    ``c·|b| + (c·|x̃| + (1+c)·e)·|W|``: one more product per layer, by BLAS too (non-negative
    terms, inflated by 2 % for its own rounding). ReLU does not increase a difference.

    With ``tight=False`` that product is bounded instead by each row's largest entry times
    the column sums of ``|W|``: a looser bound at the cost of a few elementwise operations,
    which settles most decisions; :meth:`Policy.bid_levels` asks for the tight one only where
    it does not.
    """
    x = np.ascontiguousarray(obs, dtype=np.float32)
    lead = x.shape[:-1]
    x = x.reshape(-1, x.shape[-1])
    one = np.float32(1.0)
    e: Any = np.float32(0.0)  # |x̂ - x̃|: (rows, n) when tight, else a (rows, 1) row maximum
    ax = np.abs(x)  # |x̃| (after a ReLU, x̃ itself)
    layers = int(meta["layers"])
    for i in range(layers):
        w, b = params[f"W{i}"], params[f"b{i}"]
        c = np.float32((5 * w.shape[0] + 1) * _U32 * 1.02)
        aw, ab = np.abs(w), np.abs(b)
        last = i == layers - 1
        if tight:
            err = (c * ab + (c * ax + (one + c) * e) @ aw) * np.float32(1.02)
        else:  # g @ |W| <= max(g) · colsum|W|, per row; a row maximum is all a layer passes on
            g_max = c * ax.max(axis=1, keepdims=True) + (one + c) * e
            col = aw.sum(axis=0) * np.float32(1.02)
            err = (c * ab + g_max * col if last else c * ab.max() + g_max * col.max()) * 1.02
            err = err.astype(np.float32)
        x = x @ w
        x += b
        if not last:
            np.maximum(x, np.float32(0.0), out=x)
            ax = x
            e = err
    q = x.astype(np.float64)
    # float32 rounding of the bound itself: 2 % more, and a float32 ulp of q
    bound = np.broadcast_to(err, x.shape).astype(np.float64) * 1.02 + np.abs(q) * 2.0**-22
    bound += 1e-30
    return q.reshape((*lead, q.shape[-1])), bound.reshape((*lead, q.shape[-1]))


def contenders(q: Any, err: Any, ok: Any, decoding: str) -> npt.NDArray[np.bool_]:
    """``(…, K)``: the (agent, slot) pairs whose exact Q-values are needed to decode as the
    exact values would, given ``q`` ``(…, K, 11)`` within ``err`` of them; empty when every
    choice is settled (the best decision beats every other by more than both bounds).

    ``slot`` decoding decides per pair: a pair is needed when its best level is not settled.
    ``joint`` decides per agent: where its best decision is not settled, every pair holding a
    decision that could still be the best (upper bound at least the best's lower bound).
    """
    ok = np.asarray(ok)
    lo, hi = q - err, q + err
    if decoding == "slot":
        best = np.argmax(q, axis=-1)[..., None]
        lo_best = np.take_along_axis(lo, best, axis=-1)[..., 0]
        others = np.where(np.arange(q.shape[-1]) == best, -np.inf, hi).max(axis=-1)
        settled = (lo_best > others) & np.isfinite(q).all(axis=-1)
        return np.asarray(ok & ~settled)
    mask = decision_mask(np, ok)
    flat = mask.reshape((*mask.shape[:-2], -1))
    best = np.argmax(np.where(flat, q.reshape(flat.shape), -np.inf), axis=-1)[..., None]
    lo_best = np.take_along_axis(lo.reshape(flat.shape), best, axis=-1)[..., None]  # (…, 1, 1)
    hi_m = np.where(mask, hi, -np.inf)
    finite = np.asarray(np.isfinite(np.where(mask, q, 0.0)).all(axis=(-1, -2)))
    rival = (hi_m >= lo_best).sum(axis=(-1, -2)) > 1  # the best itself counts once
    unsettled = (rival | ~finite) & ok.any(axis=-1)
    could_win = (hi_m >= lo_best).any(axis=-1) | ~finite[..., None]
    return np.asarray(unsettled[..., None] & could_win & ok)


def weight_shapes(meta: Mapping[str, Any]) -> dict[str, tuple[int, ...]]:
    """The array names and shapes a network described by ``meta`` has."""
    n_in = len(meta["features"])
    if meta["architecture"] == "mlp":
        widths = [n_in, *[int(h) for h in meta["hidden"]], NUM_LEVELS]
        shapes: dict[str, tuple[int, ...]] = {}
        for i in range(len(widths) - 1):
            shapes[f"W{i}"] = (widths[i], widths[i + 1])
            shapes[f"b{i}"] = (widths[i + 1],)
        return shapes
    c0, c1 = (int(c) for c in meta["channels"])
    width, height = (int(g) for g in meta["grid"])
    h, w = height // 2 // 2, width // 2 // 2
    return {
        "C0": (3, 3, GRID_CHANNELS, c0),
        "c0": (c0,),
        "C1": (3, 3, c0, c1),
        "c1": (c1,),
        "W": (h * w * c1, NUM_LEVELS),
        "b": (NUM_LEVELS,),
    }


def check_meta(meta: Any, where: str) -> dict[str, Any]:
    """Validate a ``policy.json`` object; :class:`PolicyError` names what is wrong."""
    if not isinstance(meta, dict) or meta.get("format") != POLICY_FORMAT:
        raise PolicyError(where, f"not a fleetbid policy (format is not {POLICY_FORMAT!r})")
    if meta.get("version") != POLICY_VERSION:
        raise PolicyError(
            where, f"policy version {meta.get('version')!r}; this build reads {POLICY_VERSION}"
        )
    arch = meta.get("architecture")
    if arch not in ARCHITECTURES:
        raise PolicyError(where, f"unknown architecture {arch!r} (known: mlp, cnn)")
    observation = meta.get("observation")
    if observation not in OBSERVATIONS:
        raise PolicyError(where, f"unknown observation {observation!r}")
    if list(meta.get("features", [])) != list(OBSERVATIONS[observation]):
        raise PolicyError(where, f"features differ from this build's {observation!r} layout")
    if meta.get("decoding") not in DECODINGS:
        raise PolicyError(where, f"unknown decoding {meta.get('decoding')!r} (known: slot, joint)")
    k = meta.get("lookahead")
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise PolicyError(where, f"lookahead must be a positive integer, got {k!r}")
    grid = meta.get("grid")
    if not (isinstance(grid, list) and len(grid) == 2 and all(isinstance(g, int) for g in grid)):
        raise PolicyError(where, f"grid must be [W, H], got {grid!r}")
    try:
        if arch == "mlp":
            meta["layers"] = len(meta["hidden"]) + 1
        weight_shapes(meta)
    except (KeyError, TypeError, ValueError) as exc:
        raise PolicyError(where, f"incomplete network description ({exc})") from None
    return meta


def load_policy(
    path: str | Path, lookahead: int | None = None, grid: tuple[int, int] | None = None
) -> Policy:
    """Read and check an exported policy (a folder with policy.json + policy.npz, or either file).

    With ``lookahead`` (and ``grid``), a policy trained for another K (or, for the CNN, another
    grid) is refused. Every problem raises :class:`PolicyError` with one line naming it.
    """
    p = Path(path)
    folder = p.parent if p.suffix in (".json", ".npz") else p
    meta_path, weights_path = folder / POLICY_JSON, folder / POLICY_NPZ
    for f in (meta_path, weights_path):
        if not f.is_file():
            raise PolicyError("--policy", f"{f} is missing (fleetbid train writes both files)")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PolicyError(str(meta_path), f"cannot read ({exc})") from None
    meta = check_meta(meta, str(meta_path))
    if lookahead is not None and lookahead != meta["lookahead"]:
        raise PolicyError(
            "--policy",
            f"{folder} was trained for K={meta['lookahead']}, not K={lookahead} (--lookahead)",
        )
    if grid is not None and meta["architecture"] == "cnn" and list(grid) != meta["grid"]:
        raise PolicyError(
            "--policy", f"{folder} is a CNN for the {meta['grid']} grid, not {list(grid)}"
        )
    try:
        with np.load(weights_path, allow_pickle=False) as npz:
            arrays = {k: np.asarray(npz[k]) for k in npz.files}
    except Exception as exc:  # zip, CRC and format errors of a corrupt file
        raise PolicyError(str(weights_path), f"cannot read ({exc})") from None
    params: dict[str, npt.NDArray[np.float32]] = {}
    for name, shape in weight_shapes(meta).items():
        arr = arrays.get(name)
        if arr is None:
            raise PolicyError(str(weights_path), f"array {name} is missing")
        if arr.shape != shape or arr.dtype != np.float32:
            raise PolicyError(
                str(weights_path),
                f"array {name} is {arr.dtype}{list(arr.shape)}, expected float32{list(shape)}",
            )
        if not np.all(np.isfinite(arr)):
            raise PolicyError(str(weights_path), f"array {name} holds NaN or inf")
        params[name] = arr
    return Policy(meta=meta, params=params)
