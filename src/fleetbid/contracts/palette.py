"""The one palette of fleetbid: a colour per dispatcher, per robot ability and per task status.

Every picture reads it from here — the comparison figure (``fleetbid evaluate --plot``), the
episode viewer (``fleetbid render``) and the dashboard (served as ``/dashboard/palette.json``,
which ``static/common.js`` turns into CSS variables) — so a dispatcher has the same colour
everywhere. Dispatcher colours are the Okabe–Ito colour-blind-safe set; ability colours are
matplotlib's ``tab:blue``, ``tab:green`` and ``tab:purple``; task colours mark a task's
status on the viewer's and the dashboard's map (queued grey, assigned orange, picked up red).
Station and lane colours draw floor layouts (SPEC §10): the viewer's floor plan, the docs'
layout pictures and the dashboard's map; they stay clear of the ability and task colours.
"""

from __future__ import annotations

from typing import Any

#: Dispatcher name → hex colour. ``dqn`` is the learned bidder (any policy); ``offline`` the
#: full-information reference of ``fleetbid bound`` / ``--bound-episodes``.
DISPATCHER_COLORS: dict[str, str] = {
    "dqn": "#d55e00",
    "hungarian": "#0072b2",
    "greedy": "#009e73",
    "fifo": "#e69f00",
    "auction": "#cc79a7",
    "random": "#999999",
    "offline": "#000000",
}

#: The colour of a name the table does not know.
OTHER_COLOR = "#56b4e9"

#: Robot ability 0, 1, 2 → hex colour (viewer squares, dashboard robots and routes).
ABILITY_COLORS: tuple[str, str, str] = ("#1f77b4", "#2ca02c", "#9467bd")


#: Task status → hex colour. The viewer draws the open states (``picked_up``: its "carried");
#: the dashboard also shows finished tasks, faded.
TASK_COLORS: dict[str, str] = {
    "queued": "#999999",
    "assigned": "#ff7f0e",
    "picked_up": "#d62728",
    "completed": "#6b7785",
    "cancelled": "#b0b7c0",
    "failed": "#000000",
}


#: Station kind → hex colour (SPEC §10 kinds; matplotlib's tab10 and Okabe–Ito yellow, none an
#: ability or a task colour): pickup cyan, drop brown, both pink, charger yellow, park olive.
STATION_COLORS: dict[str, str] = {
    "pickup": "#17becf",
    "drop": "#8c564b",
    "both": "#e377c2",
    "charger": "#f0e442",
    "park": "#bcbd22",
}

#: The rest of a layout picture: two-way lanes, one-way lanes (and their arrows), plain
#: nodes, and what robots cannot cross (rack rows, blocked cells of a grid map).
LAYOUT_COLORS: dict[str, str] = {
    "two_way": "#b5b5b5",
    "one_way": "#6f94bd",
    "node": "#5a5a5a",
    "obstacle": "#e3e3e3",
}


#: Colours of a series keyed by a small whole number (look-ahead K, queue N) in the report's
#: figures: matplotlib's tab10, picked by the value itself so K5 is the same colour in every
#: figure, whichever other K a figure shows.
SERIES_COLORS = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
)


def series_color(value: int) -> str:
    """The colour of the series for ``value`` (K or N): the same in every report figure."""
    return SERIES_COLORS[value % len(SERIES_COLORS)]


def dispatcher_color(name: str) -> str:
    """The colour of dispatcher ``name``: ``dqn (preset)`` and ``policy:<run>`` are ``dqn``;
    ``offline …`` is ``offline``; an unknown name gets :data:`OTHER_COLOR`. (The dashboard's
    ``dispatcherColor`` in ``static/common.js`` applies the same three rules.)"""
    base = name.strip().lower()
    if base.startswith(("dqn", "policy:")):
        return DISPATCHER_COLORS["dqn"]
    if base.startswith("offline"):
        return DISPATCHER_COLORS["offline"]
    if base in DISPATCHER_COLORS:
        return DISPATCHER_COLORS[base]
    return OTHER_COLOR


def palette_json() -> dict[str, Any]:
    """The palette as the dashboard reads it (``GET /dashboard/palette.json``)."""
    return {
        "dispatchers": dict(DISPATCHER_COLORS),
        "other": OTHER_COLOR,
        "abilities": list(ABILITY_COLORS),
        "tasks": dict(TASK_COLORS),
        "stations": dict(STATION_COLORS),
        "layout": dict(LAYOUT_COLORS),
    }
