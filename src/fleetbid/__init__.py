"""fleetbid: auction-based dispatching of transport tasks to autonomous mobile robot fleets."""

from fleetbid.core.auction import lookahead_auction

__version__ = "0.1.0"

__all__ = ["__version__", "lookahead_auction"]
