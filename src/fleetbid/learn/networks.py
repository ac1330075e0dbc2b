"""Q-networks of the DQN bidder, in plain JAX (parameters are a dict of arrays).

Two architectures, both with 11 linear outputs, one Q-value per bid level (SPEC §6):

- ``mlp`` (default): the §6 feature observation of one (agent, slot) pair → hidden ReLU layers
  → 11 outputs;
- ``cnn``: the report's convolutional network (report Algorithm 2) on the report's grid
  encoding (one-hot planes of the effective position, the task start and the task end):
  two blocks Conv2D 3×3 ('same') → ReLU → MaxPooling 2×2 → Dropout, then Flatten → Dense(11).

Each network has two evaluations of the same parameters:

- :func:`q_values` for training: ``jnp.dot`` and ``lax.conv`` (fast, differentiable, with
  dropout when given a key);
- :func:`q_exact` for acting: :func:`fleetbid.core.policy.forward`, the fixed-order exact
  arithmetic that the exported NumPy policy runs too, so that the bid levels a trained policy
  gives in JAX and in NumPy are bit-identical. The two evaluations agree to float32 rounding.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from jax import lax

from fleetbid.core import policy as core_policy
from fleetbid.core.auction import NUM_LEVELS

Array = jax.Array
Params = dict[str, Array]


@dataclasses.dataclass(frozen=True)
class NetSpec:
    """Static description of a Q-network; :meth:`meta` is the exported ``policy.json``."""

    architecture: str  # "mlp" | "cnn"
    observation: str  # "features" | "features+context"
    lookahead: int  # K the policy is trained for
    grid: tuple[int, int]  # (W, H)
    hidden: tuple[int, ...] = (64, 64)  # MLP hidden widths
    channels: tuple[int, int] = (16, 32)  # CNN conv channels
    dropout: float = 0.2  # CNN dropout rate (training only)
    decoding: str = "slot"  # how Q-values become bids (fleetbid.core.policy.DECODINGS)

    def __post_init__(self) -> None:
        if self.architecture not in core_policy.ARCHITECTURES:
            raise ValueError(f"network: unknown architecture {self.architecture!r}")
        if self.observation not in core_policy.OBSERVATIONS:
            raise ValueError(f"observation: unknown observation {self.observation!r}")

    @property
    def features(self) -> tuple[str, ...]:
        return core_policy.OBSERVATIONS[self.observation]

    @property
    def num_features(self) -> int:
        return len(self.features)

    def meta(self) -> dict[str, Any]:
        meta: dict[str, Any] = {
            "format": core_policy.POLICY_FORMAT,
            "version": core_policy.POLICY_VERSION,
            "architecture": self.architecture,
            "observation": self.observation,
            "features": list(self.features),
            "lookahead": self.lookahead,
            "grid": list(self.grid),
            "outputs": NUM_LEVELS,
            "decoding": self.decoding,
            "activation": "relu",
        }
        if self.architecture == "mlp":
            meta["hidden"] = list(self.hidden)
            meta["layers"] = len(self.hidden) + 1
        else:
            meta["channels"] = list(self.channels)
            meta["kernel"] = [3, 3]
            meta["padding"] = "same"
            meta["pool"] = [2, 2]
            meta["dropout"] = self.dropout
        return meta


def init_params(spec: NetSpec, key: Array) -> Params:
    """Glorot-uniform kernels and zero biases (the Keras defaults the report used)."""
    shapes = core_policy.weight_shapes(spec.meta())
    params: Params = {}
    keys = jax.random.split(key, len(shapes))
    for k, (name, shape) in zip(keys, shapes.items(), strict=True):
        if len(shape) == 1:
            params[name] = jnp.zeros(shape, dtype=jnp.float32)
            continue
        receptive = 1
        for s in shape[:-2]:
            receptive *= s
        fan_in, fan_out = shape[-2] * receptive, shape[-1] * receptive
        limit = (6.0 / (fan_in + fan_out)) ** 0.5
        params[name] = jax.random.uniform(k, shape, jnp.float32, -limit, limit)
    return params


def split_jax(x: Array) -> tuple[Array, Array]:
    """:data:`fleetbid.core.policy.Split` for JAX float32 arrays."""
    bits = lax.bitcast_convert_type(x.astype(jnp.float32), jnp.uint32)
    hi = lax.bitcast_convert_type(bits & jnp.uint32(0xFFFFF000), jnp.float32)
    return hi, x - hi


def q_exact(spec: NetSpec, params: Params, obs: Array) -> Array:
    """``(..., F)`` → ``(..., 11)`` Q-values, bit-identical to the exported NumPy policy."""
    return core_policy.forward(spec.meta(), params, obs, jnp, split_jax)


def _dropout(x: Array, rate: float, key: Array | None) -> Array:
    if key is None or rate <= 0.0:
        return x
    keep = jax.random.bernoulli(key, 1.0 - rate, x.shape)
    return jnp.where(keep, x / (1.0 - rate), 0.0)


def q_values(spec: NetSpec, params: Params, obs: Array, dropout_key: Array | None = None) -> Array:
    """``(..., F)`` → ``(..., 11)`` Q-values for training (dropout only with a key)."""
    if spec.architecture == "mlp":
        x = obs
        last = len(spec.hidden)
        for i in range(last + 1):
            x = x @ params[f"W{i}"] + params[f"b{i}"]
            if i < last:
                x = jax.nn.relu(x)
        return x
    lead = obs.shape[:-1]
    x = core_policy.grid_encoding(jnp, obs, spec.grid)
    x = x.reshape((-1, *x.shape[-3:]))
    keys = [None, None] if dropout_key is None else list(jax.random.split(dropout_key))
    for i in range(2):
        x = lax.conv_general_dilated(
            x, params[f"C{i}"], (1, 1), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC")
        )
        x = core_policy.max_pool2(jax.nn.relu(x + params[f"c{i}"]))
        x = _dropout(x, spec.dropout, keys[i])
    x = x.reshape((x.shape[0], -1)) @ params["W"] + params["b"]
    return x.reshape((*lead, NUM_LEVELS))
