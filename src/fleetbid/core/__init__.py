"""Dispatch core shared by the simulator and the live service (NumPy/SciPy only, no I/O)."""

from fleetbid.core.auction import apply_lookahead_rule, award, lookahead_auction
from fleetbid.core.dispatchers import DISPATCHERS, dispatch_round, get_dispatcher, mask_bids
from fleetbid.core.observation import FEATURES, NUM_FEATURES, observe
from fleetbid.core.types import AuctionView

__all__ = [
    "DISPATCHERS",
    "FEATURES",
    "NUM_FEATURES",
    "AuctionView",
    "apply_lookahead_rule",
    "award",
    "dispatch_round",
    "get_dispatcher",
    "lookahead_auction",
    "mask_bids",
    "observe",
]
