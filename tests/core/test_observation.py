"""SPEC §6 feature observation on a hand-made view."""

from __future__ import annotations

import numpy as np
import pytest

from fleetbid.core.observation import FEATURES, NUM_FEATURES, observe

AGENT_FEATURES = ("agent_x", "agent_y", "agent_ability", "agent_held", "time")
TASK_FEATURES = (
    "task_start_x",
    "task_start_y",
    "task_end_x",
    "task_end_y",
    "task_ability",
    "task_slack",
    "dist_to_start",
    "dist_start_end",
    "slot",
)


@pytest.fixture
def view(make_view):
    # 5 x 3 grid: x scales by 4, y by 2, distances by W + H - 2 = 6.
    return make_view(
        agents=[
            {"pos": (2, 1), "ability": 1, "held": 1},
            {"pos": (0, 0), "ability": 2, "held": 2},  # ineligible with N = 1
        ],
        tasks=[
            {"start": (4, 0), "end": (0, 2), "ability": 1, "deadline": 16},
            {"start": (1, 2), "end": (1, 0), "ability": 2, "deadline": 100},
        ],
        grid=(5, 3),
        t=10,
        queue_capacity=1,
        slots=3,
        max_steps=40,
    )


def features(obs, j, k):
    return dict(zip(FEATURES, obs[j, k].tolist(), strict=True))


def test_features__layout_is_agent_task_mask():
    assert (*AGENT_FEATURES, *TASK_FEATURES, "masked") == FEATURES
    assert NUM_FEATURES == 15


def test_observe__shape_and_dtype(view):
    obs = observe(view)
    assert obs.shape == (2, 3, NUM_FEATURES)
    assert obs.dtype == np.float32


def test_observe__exact_values_for_a_servable_slot(view):
    assert features(observe(view), 0, 0) == pytest.approx(
        {
            "agent_x": 2 / 4,
            "agent_y": 1 / 2,
            "agent_ability": 1 / 2,
            "agent_held": 1 / 2,  # held / (N + 1)
            "time": 10 / 40,
            "task_start_x": 4 / 4,
            "task_start_y": 0.0,
            "task_end_x": 0.0,
            "task_end_y": 2 / 2,
            "task_ability": 1 / 2,
            "task_slack": (16 - 10) / 6,
            "dist_to_start": 3 / 6,
            "dist_start_end": 6 / 6,
            "slot": 0.0,
            "masked": 0.0,
        }
    )


def test_observe__task_the_agent_cannot_serve_is_masked(view):
    f = features(observe(view), 0, 1)
    assert f["masked"] == 1.0
    # The task itself stays visible; only the mask bit says "not servable".
    assert f["task_ability"] == 1.0
    assert f["task_slack"] == 4.0  # (100 - 10) / 6 = 15, clipped to 4
    assert f["dist_to_start"] == pytest.approx(2 / 6)
    assert f["dist_start_end"] == pytest.approx(2 / 6)
    assert f["slot"] == 0.5  # k / (K - 1)


def test_observe__empty_slot_is_masked_with_zero_task_features(view):
    obs = observe(view)
    for j in range(2):
        f = features(obs, j, 2)
        assert f["masked"] == 1.0
        assert all(f[name] == 0.0 for name in TASK_FEATURES)
        assert [f[name] for name in AGENT_FEATURES] == obs[j, 0, :5].tolist()


def test_observe__second_agent_sees_its_own_position_and_held(view):
    obs = observe(view)
    assert features(obs, 1, 0) == pytest.approx(
        {
            "agent_x": 0.0,
            "agent_y": 0.0,
            "agent_ability": 1.0,
            "agent_held": 1.0,
            "time": 0.25,
            "task_start_x": 1.0,
            "task_start_y": 0.0,
            "task_end_x": 0.0,
            "task_end_y": 1.0,
            "task_ability": 0.5,
            "task_slack": 1.0,
            "dist_to_start": 4 / 6,
            "dist_start_end": 1.0,
            "slot": 0.0,
            "masked": 0.0,
        }
    )
    assert features(obs, 1, 1)["masked"] == 0.0
    assert features(obs, 1, 1)["dist_to_start"] == pytest.approx(3 / 6)


def test_observe__slack_is_clipped_below_at_minus_one(make_view):
    view = make_view(
        agents=[{"pos": (0, 0)}], tasks=[{"start": (1, 1), "deadline": 0}], t=30, max_steps=60
    )
    f = features(observe(view), 0, 0)
    assert f["task_slack"] == -1.0
    assert f["time"] == 0.5


def test_observe__single_slot_has_slot_feature_zero(make_view):
    view = make_view(agents=[{"pos": (9, 9)}], tasks=[{"start": (0, 0)}])
    f = features(observe(view), 0, 0)
    assert f["slot"] == 0.0
    assert f["dist_to_start"] == 1.0
    assert f["agent_x"] == f["agent_y"] == 1.0


def test_observe__values_stay_in_the_documented_ranges(make_view):
    rng = np.random.default_rng(0)
    view = make_view(
        agents=[
            {"pos": tuple(rng.integers(0, 10, 2)), "ability": int(rng.integers(0, 3))}
            for _ in range(6)
        ],
        tasks=[
            {
                "start": tuple(rng.integers(0, 10, 2)),
                "ability": int(rng.integers(0, 3)),
                "deadline": int(rng.integers(0, 200)),
            }
            for _ in range(5)
        ],
        slots=8,
        t=50,
        max_steps=100,
    )
    obs = observe(view)
    slack = obs[..., FEATURES.index("task_slack")]
    others = np.delete(obs, FEATURES.index("task_slack"), axis=-1)
    assert (slack >= -1).all() and (slack <= 4).all()
    assert (others >= 0).all() and (others <= 1).all()
