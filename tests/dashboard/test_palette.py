"""One palette for the whole project (issue 21): the dashboard's served colours, the episode
viewer's and the comparison figure's are those of :mod:`fleetbid.contracts.palette`, and no
static file of the dashboard repeats the table."""

from __future__ import annotations

import re
from types import SimpleNamespace

import numpy as np
from fastapi import FastAPI
from fastapi.testclient import TestClient
from matplotlib.colors import to_hex, to_rgb

from fleetbid.contracts import palette
from fleetbid.experiments.figures import build_comparison
from fleetbid.service.dashboard import pages
from fleetbid.sim import viewer
from fleetbid.sim.generator import generate
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import EnvConfig
from support.dashboard import Demo, Page

HEX = re.compile(r"#[0-9a-fA-F]{6}\b")


def served() -> dict[str, object]:
    """``/dashboard/palette.json`` as the real app routes it: the pages before the static mount."""
    app = FastAPI()
    app.state.auth = SimpleNamespace(enabled=True)  # public even with --auth tokens
    app.include_router(pages.router)
    app.mount("/dashboard", pages.static_files(), name="dashboard")

    # a synchronous client (its own event loop in a worker thread): this thread may already run
    # one, e.g. Playwright's after the browser tests
    with TestClient(app) as client:
        r, js = client.get("/dashboard/palette.json"), client.get("/dashboard/common.js")
    assert r.status_code == 200 and r.headers["content-type"] == "application/json"
    assert js.status_code == 200  # the static mount still serves the modules
    body: dict[str, object] = r.json()
    return body


def test_dashboard__serves_the_contracts_palette() -> None:
    body = served()
    assert body == palette.palette_json()
    assert body["dispatchers"] == palette.DISPATCHER_COLORS
    assert body["abilities"] == list(palette.ABILITY_COLORS)
    assert body["tasks"] == palette.TASK_COLORS


def test_dashboard__static_files_do_not_repeat_the_palette() -> None:
    colours = {
        *palette.DISPATCHER_COLORS.values(),
        *palette.ABILITY_COLORS,
        *palette.TASK_COLORS.values(),
    }
    for path in sorted(pages.STATIC.glob("*")):
        if path.suffix not in {".js", ".css", ".html"}:
            continue
        text = path.read_text()
        repeated = {c.lower() for c in HEX.findall(text)} & {c.lower() for c in colours}
        assert not repeated, f"{path.name} repeats palette colours {sorted(repeated)}"
    css = (pages.STATIC / "style.css").read_text()
    for var in ("--ab0", "--ab1", "--ab2", *(f"--{k}" for k in palette.TASK_COLORS)):
        assert not re.search(rf"{var}\s*:", css), f"style.css defines {var}: palette.json does"
    common = (pages.STATIC / "common.js").read_text()
    assert '"/dashboard/palette.json"' in common and "setProperty(`--ab${i}`" in common
    assert "await loadPalette()" in (pages.STATIC / "app.js").read_text()


def test_viewer__draws_with_the_palette() -> None:
    assert viewer.ABILITY_COLORS == palette.ABILITY_COLORS
    assert (
        palette.TASK_COLORS["queued"],
        palette.TASK_COLORS["assigned"],
        palette.TASK_COLORS["picked_up"],
    ) == (viewer.QUEUED_COLOR, viewer.ASSIGNED_COLOR, viewer.CARRIED_COLOR)
    inst = generate(EnvConfig(num_agents=2, num_tasks=3, lookahead=2, queue=0), 4, 0)
    sim = ReferenceSim(inst, 2, 0, 40)
    frame = viewer.FleetViewer(inst, dispatcher="hungarian").draw(sim)
    rgb = np.asarray([round(255 * v) for v in to_rgb(palette.dispatcher_color("hungarian"))])
    assert np.all(frame == rgb.astype(np.uint8), axis=-1).any()  # the label in its colour
    plain = viewer.FleetViewer(inst).draw(sim)
    assert not np.all(plain == rgb.astype(np.uint8), axis=-1).any()


def test_figure_viewer_and_dashboard__one_colour_per_dispatcher() -> None:
    body = served()
    dispatchers = body["dispatchers"]
    assert isinstance(dispatchers, dict)
    names = ["dqn (fleetbid)", "hungarian", "greedy", "fifo", "auction", "random"]
    results = [
        {
            "dispatcher": n,
            "metrics": dict.fromkeys(("leadtime_mean", "delay_mean", "late_rate"), 1.0)
            | {"norm_distance": 1.2, "reward": 100.0},
            "ci95": dict.fromkeys(
                ("leadtime_mean", "delay_mean", "late_rate", "norm_distance", "reward"), 0.1
            ),
        }
        for n in names
    ]
    fig = build_comparison("t", results)
    got = [to_hex(p.get_facecolor()) for p in fig.axes[0].patches]
    assert got == [dispatchers[n.split()[0]] for n in names]


def test_dashboard_in_a_browser__draws_with_the_served_palette(page: Page, demo: Demo) -> None:
    """The page takes its colours from palette.json: robots by ability, the dispatcher's swatch
    in the round captions (Chromium, a real ``fleetbid demo``)."""
    pg = page.page
    pg.goto("/")
    pg.wait_for_function("() => +(document.body.dataset.updates || 0) >= 2", timeout=15000)
    style = "(v) => getComputedStyle(document.documentElement).getPropertyValue(v).trim()"
    for i, colour in enumerate(palette.ABILITY_COLORS):
        assert pg.evaluate(style, f"--ab{i}") == colour
    for status, colour in palette.TASK_COLORS.items():
        assert pg.evaluate(style, f"--{status}") == colour
    fills = pg.eval_on_selector_all(
        "g.robot .body",
        "bs => bs.map(b => [b.closest('g.robot').getAttribute('class'), getComputedStyle(b).fill])",
    )
    assert fills
    for cls, fill in fills:
        ability = int(next(c for c in cls.split() if c.startswith("ab"))[2:])
        rgb = tuple(round(255 * v) for v in to_rgb(palette.ABILITY_COLORS[ability]))
        assert fill == f"rgb({rgb[0]}, {rgb[1]}, {rgb[2]})", (cls, fill)
    pg.wait_for_selector("#rounds caption .dsw", timeout=20000)
    swatch = pg.eval_on_selector(
        "#rounds caption",
        "c => [c.textContent, getComputedStyle(c.querySelector('.dsw')).backgroundColor]",
    )
    name = swatch[0].split(" · ")[2].strip()  # "Round 7 · t 12 · hungarian · on-board bids"
    rgb = tuple(round(255 * v) for v in to_rgb(palette.dispatcher_color(name)))
    assert swatch[1] == f"rgb({rgb[0]}, {rgb[1]}, {rgb[2]})", swatch
    assert page.errors == []
