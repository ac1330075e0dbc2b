"""``fleetbid layout``: check a floor layout, convert it between formats, list the shipped ones
(SPEC §10; :mod:`fleetbid.core.layout`)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from fleetbid.cli.common import JsonFlag, err, out, print_json
from fleetbid.contracts.errors import ConfigError

layout_app = typer.Typer(
    help="Floor layouts (SPEC §10): check one, convert it between formats, list the shipped ones.",
    no_args_is_help=True,
)

_SPEC_HELP = (
    "grid:WxH, a shipped layout name, or a file: .json (fleetbid's layout JSON or "
    "VDA 5050 LIF), .map (MovingAI, with its .pd marks when beside it)."
)
LayoutSpec = Annotated[str, typer.Argument(metavar="SPEC", help=_SPEC_HELP, show_default=False)]
Speed = Annotated[
    float,
    typer.Option("--speed", help="Robot speed [m/s] of the travel times (one step: 1 m at it)."),
]


@layout_app.command("check")
def layout_check(spec: LayoutSpec, speed: Speed = 1.0, as_json: JsonFlag = False) -> None:
    """Validate a layout and print what it holds.

    Prints its map id, nodes, edges, stations by kind, whether all stations are mutually
    reachable, the largest travel time in steps, and what traffic control (--traffic) meets:
    nodes on loops, dead-end spurs, and a warning for parts where PIBT has no guarantee. A
    broken layout exits with status 2 and one line naming the element (dangling edge,
    duplicate id, unknown station kind, unreachable station)."""
    from fleetbid.core.floor import Floor
    from fleetbid.core.layout import load_layout
    from fleetbid.core.traffic import traffic_summary

    if not (math.isfinite(speed) and speed > 0):
        raise ConfigError("--speed", f"must be a positive number of m/s, got {speed}")
    layout = load_layout(spec)
    summary = layout.summary(speed)
    summary["traffic"] = traffic_summary(Floor.from_layout(layout, speed))
    if as_json:
        print_json(summary)
        return
    stations = summary["stations"]
    lines = [
        f"layout {summary['map_id']}" + (f" ({summary['name']})" if summary["name"] else ""),
        f"  nodes      {summary['nodes']}"
        + (f" (grid {summary['grid'][0]} × {summary['grid'][1]})" if summary["grid"] else ""),
        f"  edges      {summary['edges']} (directed)",
        "  stations   "
        + (", ".join(f"{n} {kind}" for kind, n in stations.items()) if stations else "none"),
    ]
    if stations:
        yes = summary["stations_mutually_reachable"]
        lines.append(f"  all stations mutually reachable: {'yes' if yes else 'no'}")
    pairs = summary["unreachable_pairs"]
    lines.append(
        "  every node reaches every other: "
        + ("yes" if not pairs else f"no ({pairs} ordered node pairs have no route)")
    )
    lines.append(f"  largest travel time: {summary['max_travel_steps']} steps at {speed:g} m/s")
    tr = summary["traffic"]
    lines.append(
        f"  traffic    {tr['core_nodes']} nodes on loops, {tr['spurs']} dead-end spurs "
        f"({tr['spur_nodes']} nodes, one robot at a time)"
    )
    if tr["tree_nodes"] or tr["core_bridges"]:
        lines.append(
            f"  traffic warning: {tr['tree_nodes']} nodes in parts with no loop and "
            f"{tr['core_bridges']} lanes between loops on no loop: two robots meeting head-on "
            "there may wait for ever with --traffic (docs/traffic.md, limitations)"
        )
    out.print("\n".join(lines), highlight=False, markup=False)


@layout_app.command("convert")
def layout_convert(
    source: Annotated[str, typer.Argument(metavar="IN", help=f"The layout to read: {_SPEC_HELP}")],
    out_path: Annotated[
        Path,
        typer.Argument(
            metavar="OUT",
            help="The file to write: .lif.json (VDA 5050 LIF) or .json (fleetbid's layout JSON).",
            show_default=False,
        ),
    ],
    force: Annotated[bool, typer.Option("--force", help="Replace OUT if it exists.")] = False,
) -> None:
    """Read the layout IN (as `check` does) and write it to OUT in the format its suffix names."""
    from fleetbid.core.layout import load_layout, save_layout

    if out_path.exists() and not force:
        raise ConfigError(str(out_path), "exists (give --force to replace it)")
    layout = load_layout(source)
    save_layout(layout, out_path)
    err.print(
        f"fleetbid layout: wrote {out_path} ({layout.map_id}: {len(layout.nodes)} nodes, "
        f"{len(layout.edges)} edges, {len(layout.stations)} stations)",
        highlight=False,
        markup=False,
    )


@layout_app.command("list")
def layout_list(as_json: JsonFlag = False) -> None:
    """List the shipped layouts (names for SPEC) and the built-in grid:WxH."""
    from fleetbid.core.layout import shipped_names

    names = shipped_names()
    if as_json:
        print_json({"shipped": names, "builtin": ["grid:WxH"]})
        return
    out.print("\n".join([*names, "grid:WxH (built in: W × H cells of 1 m)"]), highlight=False)
