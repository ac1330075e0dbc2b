"""Export a trained Q-network to the framework-free policy file of :mod:`fleetbid.core.policy`.

``policy.json`` describes the network (architecture, observation layout, K, grid, version) and
the run it came from; ``policy.npz`` holds the float32 weights. The file is read with
:func:`fleetbid.core.policy.load_policy`, which needs NumPy only, and its bid levels are
bit-identical to the JAX network's (:func:`fleetbid.learn.networks.q_exact`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fleetbid.contracts.runs import POLICY_JSON, POLICY_NPZ
from fleetbid.core.policy import weight_shapes
from fleetbid.learn.networks import NetSpec

if TYPE_CHECKING:
    from fleetbid.learn.config import DQNConfig


def export_policy(
    folder: Path,
    spec: NetSpec,
    params: Mapping[str, Any],
    config: DQNConfig | None = None,
) -> Path:
    """Write ``folder/policy.json`` and ``folder/policy.npz``; returns the folder."""
    folder.mkdir(parents=True, exist_ok=True)
    meta = spec.meta()
    shapes = weight_shapes(meta)
    arrays: dict[str, Any] = {name: np.asarray(params[name], dtype=np.float32) for name in shapes}
    for name, shape in shapes.items():
        if arrays[name].shape != shape:
            raise ValueError(f"export: {name} has shape {arrays[name].shape}, expected {shape}")
    if config is not None:
        meta["trained"] = {
            "scenario": config.run_name,
            "preset": config.preset,
            "episodes": config.episodes,
            "seeds": list(config.seeds),
            "queue": config.queue,
            "agents": config.agents,
        }
    tmp = folder / (POLICY_NPZ + ".tmp")
    with tmp.open("wb") as f:
        np.savez(f, **arrays)
    os.replace(tmp, folder / POLICY_NPZ)
    (folder / POLICY_JSON).write_text(json.dumps(meta, indent=1) + "\n")
    return folder
