"""Is the grid simulator the same program as before? The compiled XLA of ``run_episode``.

Timing two versions of the JAX env on a noisy 2-core machine tells a 10 % change apart only
with many paired repeats; comparing what XLA compiles tells it exactly. For the two
``bench_sim.py`` scenarios (4A20T_K5_N0 and 20A1000T_K5_N0, batch 64) under the ``random``
and the ``auction`` bid policy, this writes the optimised HLO of ``reset`` + ``run_episode``
with the source locations removed (file names, line numbers, function names: they change
when code moves, the program does not) and its SHA-256 to ``bench/results/grid_program.json``.

Run it in two checkouts and compare the digests (``--hlo DIR`` keeps the texts for a diff)::

    git worktree add /tmp/before <commit>
    (cd /tmp/before && PYTHONPATH=src ../main/.venv/bin/python bench/bench_grid_program.py)
    .venv/bin/python bench/bench_grid_program.py

Equal digests: the grid runs the very same compiled program, so it cannot be slower.
"""

from __future__ import annotations

import argparse
import hashlib
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_result
from bench_sim import batch_arrays
from fleetbid.sim import env
from fleetbid.sim.types import EnvConfig

SCENARIOS = ((4, 20), (20, 1000))
POLICIES = {"random": env.random_policy, "auction": env.auction_policy}
_LOCATION_TABLE = re.compile(r'^\d+ ("|\{)')  # the file/function/location tables of the HLO
_STRIP = (
    (re.compile(r", metadata=\{[^}]*\}"), ""),
    (re.compile(r",? ?stack_frame_id=\d+"), ""),
    (re.compile(r"\.\d+"), ""),  # instruction numbering
)


def program_text(agents: int, tasks: int, policy: Any, batch: int) -> str:
    """The optimised HLO of one batch of whole episodes, without source locations."""
    cfg = EnvConfig(num_agents=agents, num_tasks=tasks, lookahead=5, queue=0)
    inst, params = batch_arrays(cfg, batch, 0)

    def run(inst: Any, params: Any, key: jax.Array) -> env.EnvState:
        return env.run_episode(policy, env.reset(inst, params), key)

    text = jax.jit(run).lower(inst, params, jax.random.PRNGKey(0)).compile().as_text() or ""
    lines = [line for line in text.splitlines() if not _LOCATION_TABLE.match(line)]
    text = "\n".join(lines)
    for pattern, repl in _STRIP:
        text = pattern.sub(repl, text)
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--hlo", type=Path, help="also write each program's text here")
    args = parser.parse_args()
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    rows = []
    for agents, tasks in SCENARIOS:
        for name, policy in POLICIES.items():
            text = program_text(agents, tasks, policy, args.batch)
            digest = hashlib.sha256(text.encode()).hexdigest()
            label = f"{agents}A{tasks}T_K5_N0 {name}"
            if args.hlo is not None:
                args.hlo.mkdir(parents=True, exist_ok=True)
                (args.hlo / f"{agents}A{tasks}T_{name}.hlo").write_text(text)
            rows.append({"scenario": label, "batch": args.batch, "sha256": digest})
            print(f"{label:<28} {digest[:16]}  ({len(text)} characters)")
    path = write_result(
        "grid_program",
        {"commit": commit, "jax": jax.__version__, "device": str(jax.devices()[0]), "rows": rows},
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
