"""The matchings behind the ``features+context+match`` observation (``fleetbid.core.matching``)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linear_sum_assignment

from fleetbid.core.matching import (
    MATCH_BUSY_OFFSET,
    MATCH_FEATURES,
    assign,
    busy_matching_bids,
    match_features_numpy,
)
from fleetbid.core.policy import OBSERVATIONS


@st.composite
def cost_matrices(draw):
    n = draw(st.integers(1, 6))
    m = draw(st.integers(n, n + 6))
    cells = draw(st.lists(st.integers(0, 20), min_size=n * m, max_size=n * m))
    return np.asarray(cells, dtype=np.int64).reshape(n, m)


@settings(max_examples=300, deadline=None)
@given(cost_matrices())
def test_assign__every_row_once_at_the_minimum_total_cost(cost):
    rows_on = assign(cost)
    used = np.flatnonzero(rows_on >= 0)
    assert sorted(rows_on[used].tolist()) == list(range(cost.shape[0]))  # each row exactly once
    r, c = linear_sum_assignment(cost)
    assert int(cost[rows_on[used], used].sum()) == int(cost[r, c].sum())


def features(view):
    return match_features_numpy(
        view.distance_to_start(), view.capable(), view.agent_eligible, view.slot_valid
    )


def test_match_features__plain_is_the_minimum_distance_matching(make_view):
    # agent 0 is nearest both tasks; the matching gives it task 1 so agent 1 can take task 0
    view = make_view(
        [{"pos": (0, 0)}, {"pos": (3, 0)}],
        [{"start": (2, 0)}, {"start": (0, 1)}],
    )
    f = features(view)
    assert f[..., MATCH_FEATURES.index("match_plain")].tolist() == [[0, 1], [1, 0]]
    assert f[..., MATCH_FEATURES.index("match_busy")].tolist() == [[0, 1], [1, 0]]
    assert f[..., MATCH_FEATURES.index("match_to_busy")].sum() == 0


def test_match_features__a_nearby_busy_robot_keeps_its_task(make_view):
    # agent 1 is busy but ends its task on the start cell; the eligible agent 0 is far away
    far = MATCH_BUSY_OFFSET + 3
    view = make_view(
        [{"pos": (0, 0)}, {"pos": (far, 0), "held": 1}],
        [{"start": (far, 0)}],
        grid=(far + 2, 2),
    )
    f = features(view)
    assert f[0, 0].tolist() == [1.0, 0.0, 1.0]  # plain: agent 0; busy-aware: leave it to agent 1
    assert f[1].sum() == 0  # a busy agent bids nothing
    assert busy_matching_bids(view, np.random.default_rng(0)).tolist() == [[0], [0]]
    # a busy robot whose distance plus the offset exceeds agent 0's is not waited for
    near = make_view(
        [{"pos": (0, 0)}, {"pos": (2, 0), "held": 1}],
        [{"start": (1, 0)}],
    )
    assert busy_matching_bids(near, np.random.default_rng(0)).tolist() == [[10], [0]]


def test_match_features__serve_as_many_tasks_as_possible_and_respect_abilities(make_view):
    # agent 1 (ability 2) alone can serve task 0; agent 0 must take the farther task 1
    view = make_view(
        [{"pos": (0, 0), "ability": 0}, {"pos": (9, 9), "ability": 2}],
        [{"start": (0, 1), "ability": 2}, {"start": (5, 5)}],
        slots=3,
    )
    f = features(view)
    assert f[..., 0].tolist() == [[0, 1, 0], [1, 0, 0]]
    assert f[:, 2].sum() == 0  # the empty slot


def test_observation__match_layout_extends_the_context_layout():
    assert OBSERVATIONS["features+context+match"] == (
        OBSERVATIONS["features+context"] + MATCH_FEATURES
    )
