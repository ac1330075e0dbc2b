"""The episode viewer: frames, and the GIF and PNG that render_episode writes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from fleetbid.core.dispatchers import greedy_bids, random_bids
from fleetbid.sim.generator import generate, instance_from_scenario
from fleetbid.sim.metrics import reference_metrics
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import EnvConfig, Instance
from fleetbid.sim.viewer import FleetViewer, render_episode, render_frame

CFG = EnvConfig(num_agents=3, num_tasks=5, lookahead=3, queue=1)


@pytest.fixture(scope="module")
def inst() -> Instance:
    return generate(CFG, 4, 0)


def gif_frames(path: Path) -> tuple[int, tuple[int, int]]:
    with Image.open(path) as im:
        assert im.format == "GIF"
        return im.n_frames, im.size


def test_render_episode__writes_one_frame_per_state(inst: Instance, tmp_path: Path) -> None:
    out = render_episode(
        inst, 3, 1, None, "greedy", 0, tmp_path / "ep.gif", tmp_path / "sub" / "ep.png"
    )
    ref = ReferenceSim(inst, 3, 1, CFG.horizon)

    rng = np.random.default_rng(0)
    ref.run(lambda view: greedy_bids(view, rng))
    assert out["steps"] == ref.t
    assert out["frames"] == ref.t + 1  # the start state and the state after every step
    assert out["metrics"] == reference_metrics(ref)
    assert out["size"] == [500, 500]
    gif, png = Path(out["gif"]), Path(out["png"])
    assert gif.stat().st_size > 0 and png.stat().st_size > 0
    assert gif_frames(gif) == (ref.t + 1, (500, 500))
    with Image.open(png) as im:
        assert im.size == (500, 500) and im.mode == "RGB"


def test_render_episode__thins_long_episodes_to_max_frames(inst: Instance, tmp_path: Path) -> None:
    out = render_episode(
        inst, 3, 1, 30, "fifo", 0, tmp_path / "a.gif", tmp_path / "a.png", max_frames=6, size_px=200
    )
    assert out["frames"] == 6
    assert gif_frames(Path(out["gif"])) == (6, (200, 200))
    with Image.open(out["png"]) as im:
        assert im.size == (200, 200)


def test_render_episode__random_draws_from_the_seed_episode_stream(
    inst: Instance, tmp_path: Path
) -> None:
    out = render_episode(
        inst, 3, 1, None, "random", 7, tmp_path / "r.gif", tmp_path / "r.png",
        episode=2, max_frames=2,
    )  # fmt: skip
    ref = ReferenceSim(inst, 3, 1, CFG.horizon)
    rng = np.random.default_rng([7, 2, 3])
    ref.run(lambda view: random_bids(view, rng))
    assert out["metrics"] == reference_metrics(ref)


def test_render_episode__unknown_dispatcher_is_refused(inst: Instance, tmp_path: Path) -> None:
    with pytest.raises(KeyError, match="unknown dispatcher 'nope'"):
        render_episode(inst, 3, 1, None, "nope", 0, tmp_path / "x.gif", tmp_path / "x.png")


def test_frame__shows_the_state_and_reuses_one_figure(inst: Instance) -> None:
    sim = ReferenceSim(inst, 3, 1, CFG.horizon)
    viewer = FleetViewer(inst)
    first = viewer.draw(sim)
    assert first.shape == (500, 500, 3) and first.dtype == np.uint8
    assert np.array_equal(viewer.draw(sim), first)  # same state, same pixels
    assert np.array_equal(render_frame(sim), first)  # a fresh figure draws the same
    sim.step(np.full((3, 3), 10))
    moved = viewer.draw(sim)
    assert not np.array_equal(moved, first)
    assert np.array_equal(render_frame(sim, viewer), moved)
    viewer.close()


def test_frame__colours_robots_by_ability() -> None:
    inst = instance_from_scenario(
        {
            "grid": [4, 4],
            "agents": [{"pos": [0, 0], "ability": 0}, {"pos": [3, 3], "ability": 2}],
            "tasks": [
                {"id": 0, "start": [1, 2], "end": [2, 1], "create": 5, "deadline": 9, "ability": 0}
            ],
        }
    )
    sim = ReferenceSim(inst, 1, 0, 20)
    frame = render_frame(sim)

    def has(rgb: tuple[int, int, int]) -> bool:
        return bool(np.all(frame == np.asarray(rgb, dtype=np.uint8), axis=-1).any())

    assert has((31, 119, 180))  # tab:blue, ability 0, robot and legend
    assert has((148, 103, 189))  # tab:purple, ability 2
    with pytest.raises(ValueError, match="viewer is for a 4 x 4 grid"):
        FleetViewer(inst).draw(ReferenceSim(generate(CFG, 0, 0), 1, 0, 20))
