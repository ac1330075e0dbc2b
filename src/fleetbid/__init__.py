"""fleetbid: auction-based dispatching of transport tasks to autonomous mobile robot fleets.

The public face: :func:`lookahead_auction` (SPEC §3) and :func:`make_env`, the PettingZoo
``ParallelEnv`` (imported lazily, so the dispatch core loads without Gymnasium/PettingZoo).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from fleetbid.contracts.version import __version__
from fleetbid.core.auction import lookahead_auction

if TYPE_CHECKING:
    from fleetbid.sim.pettingzoo_env import make_env

__all__ = ["__version__", "lookahead_auction", "make_env"]


def __getattr__(name: str) -> Any:
    if name == "make_env":
        from fleetbid.sim.pettingzoo_env import make_env

        return make_env
    raise AttributeError(f"module 'fleetbid' has no attribute {name!r}")
