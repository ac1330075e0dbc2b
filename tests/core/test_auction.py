"""SPEC §3 award rule: ``lookahead_auction`` (look-ahead rule, then award)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import fleetbid
from fleetbid.core.auction import apply_lookahead_rule, award, lookahead_auction

TABLE_1 = [
    [0, 0, 0, 0, 0],  # A1
    [1, 6, 1, 3, 2],  # A2
    [7, 0, 0, 1, 3],  # A3
    [4, 8, 0, 2, 0],  # A4
]


def naive_auction(bids: list[list[int]]) -> list[int]:
    """SPEC §3 written out with plain loops, independent of the implementation."""
    num_agents = len(bids)
    num_slots = len(bids[0]) if bids else 0
    kept = [[0] * num_slots for _ in range(num_agents)]
    for j in range(num_agents):
        best_k, best = -1, -1
        for k in range(num_slots):
            if bids[j][k] > best:  # strict: ties stay with the earliest task
                best_k, best = k, bids[j][k]
        if best_k >= 0:
            kept[j][best_k] = best
    result = []
    for k in range(num_slots):
        winner, top = -1, 0
        for j in range(num_agents):
            if kept[j][k] > top:  # strict: ties stay with the lowest agent index
                winner, top = j, kept[j][k]
        result.append(winner)
    return result


bid_matrices = st.tuples(st.integers(1, 6), st.integers(1, 6)).flatmap(
    lambda shape: arrays(np.int64, shape, elements=st.integers(0, 10))
)


def test_lookahead_auction__report_table_1():
    assert lookahead_auction(np.array(TABLE_1)).tolist() == [2, 3, -1, -1, -1]


def test_lookahead_auction__is_the_public_import():
    assert fleetbid.lookahead_auction is lookahead_auction
    assert fleetbid.lookahead_auction(TABLE_1).tolist() == [2, 3, -1, -1, -1]


def test_apply_lookahead_rule__report_table_1_keeps_each_agents_best_bid():
    assert apply_lookahead_rule(TABLE_1).tolist() == [
        [0, 0, 0, 0, 0],
        [0, 6, 0, 0, 0],
        [7, 0, 0, 0, 0],
        [0, 8, 0, 0, 0],
    ]


def test_apply_lookahead_rule__tie_goes_to_earliest_task():
    assert apply_lookahead_rule([[5, 9, 9, 9], [3, 3, 0, 3]]).tolist() == [
        [0, 9, 0, 0],
        [3, 0, 0, 0],
    ]


def test_lookahead_auction__agent_tie_goes_to_earliest_task():
    assert lookahead_auction([[5, 5, 5]]).tolist() == [0, -1, -1]


def test_lookahead_auction__task_tie_goes_to_lowest_agent_index():
    assert lookahead_auction([[0, 4, 0], [0, 0, 0], [0, 4, 0]]).tolist() == [-1, 0, -1]
    assert lookahead_auction([[0, 0, 6], [0, 0, 6], [0, 0, 6]]).tolist() == [-1, -1, 0]


def test_lookahead_auction__discarded_bids_do_not_come_back_for_the_loser():
    # Agent 1 keeps its 4 on T2, loses it to agent 0's 9; its 3 on T1 was zeroed, so T1
    # stays unawarded (one round, no re-bidding).
    assert lookahead_auction([[0, 9], [3, 4]]).tolist() == [-1, 0]


def test_lookahead_auction__lower_bid_wins_a_task_the_best_bidder_did_not_keep():
    # Agent 0 bids 9 on T1 but keeps its 10 on T2; agent 1's 2 on T1 wins.
    assert lookahead_auction([[9, 10], [2, 0]]).tolist() == [1, 0]


def test_lookahead_auction__all_zero_awards_nothing():
    assert lookahead_auction(np.zeros((3, 4), dtype=int)).tolist() == [-1, -1, -1, -1]


@pytest.mark.parametrize("shape", [(1, 1), (3, 1), (1, 5), (4, 5), (6, 2), (2, 20)])
def test_lookahead_auction__returns_one_winner_per_task(shape):
    bids = np.arange(np.prod(shape)).reshape(shape) % 11
    result = lookahead_auction(bids)
    assert result.shape == (shape[1],)
    assert np.issubdtype(result.dtype, np.integer)
    assert result.tolist() == naive_auction(bids.tolist())


def test_lookahead_auction__k1_is_a_plain_highest_bid_auction():
    assert lookahead_auction([[3], [7], [7]]).tolist() == [1]
    assert lookahead_auction([[0], [0]]).tolist() == [-1]
    assert lookahead_auction([[1]]).tolist() == [0]


def test_lookahead_auction__empty_sides():
    assert lookahead_auction(np.zeros((0, 3), dtype=int)).tolist() == [-1, -1, -1]
    assert lookahead_auction(np.zeros((2, 0), dtype=int)).tolist() == []


def test_lookahead_auction__accepts_integral_floats_and_lists():
    as_float = np.asarray(TABLE_1, dtype=np.float32)
    assert lookahead_auction(as_float).tolist() == [2, 3, -1, -1, -1]


def test_lookahead_auction__does_not_modify_its_input():
    bids = np.array(TABLE_1)
    before = bids.copy()
    lookahead_auction(bids)
    np.testing.assert_array_equal(bids, before)


@pytest.mark.parametrize(
    "bids",
    [
        [[0, 11]],
        [[-1, 3]],
        [[100]],
        [[0.5, 1]],
        [[np.nan, 1]],
    ],
    ids=["above-10", "negative", "far-above", "fractional", "nan"],
)
def test_lookahead_auction__levels_outside_0_to_10_raise(bids):
    with pytest.raises(ValueError, match="levels"):
        lookahead_auction(np.asarray(bids))


@pytest.mark.parametrize(
    "bids",
    [np.array(3), np.array([1, 2, 3]), np.zeros((2, 2, 2), dtype=int)],
    ids=["0-d", "1-d", "3-d"],
)
def test_lookahead_auction__non_2d_input_raises(bids):
    with pytest.raises(ValueError, match="A x K"):
        lookahead_auction(bids)


def test_award__takes_kept_bids_directly():
    assert award([[0, 6, 0], [0, 6, 0], [2, 0, 0]]).tolist() == [2, 0, -1]


@settings(max_examples=150, deadline=None)
@given(bids=bid_matrices)
def test_lookahead_auction__equals_naive_reimplementation(bids):
    assert lookahead_auction(bids).tolist() == naive_auction(bids.tolist())


@settings(max_examples=150, deadline=None)
@given(bids=bid_matrices)
def test_lookahead_auction__each_agent_wins_at_most_one_task(bids):
    winners = [j for j in lookahead_auction(bids).tolist() if j >= 0]
    assert len(winners) == len(set(winners))


@settings(max_examples=150, deadline=None)
@given(bids=bid_matrices)
def test_lookahead_auction__winner_holds_the_nonzero_column_maximum_of_kept_bids(bids):
    kept = apply_lookahead_rule(bids)
    for k, j in enumerate(lookahead_auction(bids).tolist()):
        column = kept[:, k]
        if j < 0:
            assert column.max() == 0
            continue
        assert kept[j, k] > 0
        assert kept[j, k] == column.max()
        assert kept[j, k] == bids[j].max()  # it was the agent's best bid
        assert j == int(np.flatnonzero(column == column.max())[0])  # lowest index on ties


@settings(max_examples=100, deadline=None)
@given(bids=bid_matrices)
def test_apply_lookahead_rule__leaves_at_most_one_bid_per_agent_equal_to_its_max(bids):
    kept = apply_lookahead_rule(bids)
    assert kept.shape == bids.shape
    assert ((kept > 0).sum(axis=1) <= 1).all()
    np.testing.assert_array_equal(kept.max(axis=1), bids.max(axis=1))
    assert ((kept == 0) | (kept == bids)).all()


@settings(max_examples=100, deadline=None)
@given(
    perm=st.integers(1, 6).flatmap(lambda n: st.permutations(range(n))),
    extra_agents=st.integers(0, 3),
)
def test_lookahead_auction__level_10_matching_passes_through_unchanged(perm, extra_agents):
    num_slots = len(perm)
    bids = np.zeros((num_slots + extra_agents, num_slots), dtype=int)
    for j, k in enumerate(perm):
        bids[j, k] = 10
    expected = [-1] * num_slots
    for j, k in enumerate(perm):
        expected[k] = j
    assert lookahead_auction(bids).tolist() == expected
