"""SPEC §5 classical dispatchers, each run through the one award rule (``dispatch_round``)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleetbid.core.auction import lookahead_auction
from fleetbid.core.dispatchers import (
    DISPATCHERS,
    auction_bids,
    dispatch_round,
    get_dispatcher,
    mask_bids,
    random_bids,
)

CENTRALISED = ("fifo", "greedy", "hungarian")


def run(name, view, seed=0):
    bids = get_dispatcher(name)(view, np.random.default_rng(seed))
    return dispatch_round(view, bids).tolist()


def total_distance(view, winners):
    dist = view.distance_to_start()
    return sum(int(dist[j, k]) for k, j in enumerate(winners) if j >= 0)


@st.composite
def views(draw, make_view, max_agents=4, max_slots=4):
    """Small random views: positions, abilities, eligibility and empty slots all vary."""
    width = draw(st.integers(2, 6))
    height = draw(st.integers(1, 6))
    num_agents = draw(st.integers(1, max_agents))
    num_slots = draw(st.integers(1, max_slots))
    num_tasks = draw(st.integers(0, num_slots))
    cell = st.tuples(st.integers(0, width - 1), st.integers(0, height - 1))
    agents = [
        {
            "pos": draw(cell),
            "ability": draw(st.integers(0, 2)),
            "held": draw(st.integers(0, 1)),
        }
        for _ in range(num_agents)
    ]
    tasks = [{"start": draw(cell), "ability": draw(st.integers(0, 2))} for _ in range(num_tasks)]
    return make_view(agents, tasks, grid=(width, height), slots=num_slots)


# --------------------------------------------------------------------------- registry, masking


def test_dispatchers__registry_names_the_spec_rules():
    assert set(DISPATCHERS) == {"random", "fifo", "greedy", "hungarian", "auction"}
    for name, fn in DISPATCHERS.items():
        assert get_dispatcher(name) is fn


def test_get_dispatcher__unknown_name_lists_the_known_ones():
    with pytest.raises(KeyError, match=r"unknown dispatcher 'nope'.*auction, fifo, greedy"):
        get_dispatcher("nope")


def test_mask_bids__zeroes_ineligible_agents_empty_slots_and_incapable_pairs(make_view):
    view = make_view(
        agents=[
            {"pos": (0, 0), "ability": 2},
            {"pos": (0, 0), "ability": 2, "held": 1},  # ineligible (N = 0)
            {"pos": (0, 0), "ability": 0},
        ],
        tasks=[{"start": (1, 1), "ability": 0}, {"start": (2, 2), "ability": 1}],
        slots=3,
    )
    masked = mask_bids(view, np.full((3, 3), 7))
    assert masked.tolist() == [[7, 7, 0], [0, 0, 0], [7, 0, 0]]


@pytest.mark.parametrize("shape", [(1, 2), (3, 1), (3, 3), (3,)])
def test_dispatch_round__refuses_bids_that_are_not_a_by_k(make_view, shape):
    view = make_view(agents=[{"pos": (0, 0)}] * 3, tasks=[{"start": (1, 1)}], slots=2)
    with pytest.raises(ValueError, match="A x K"):
        dispatch_round(view, np.full(shape, 10))


def test_mask_bids__refuses_bad_levels_even_where_they_would_be_masked(make_view):
    view = make_view(
        agents=[{"pos": (0, 0)}, {"pos": (0, 0), "held": 1}], tasks=[{"start": (1, 1)}]
    )
    with pytest.raises(ValueError, match="levels"):
        mask_bids(view, np.array([[0], [11]]))  # agent 1 is ineligible


# --------------------------------------------------------------------------- fifo


def test_fifo__queue_order_to_lowest_index_eligible_capable_agents(make_view):
    view = make_view(
        agents=[
            {"pos": (9, 9), "ability": 0},
            {"pos": (9, 9), "ability": 2},
            {"pos": (0, 0), "ability": 1},
            {"pos": (0, 0), "ability": 1},
        ],
        tasks=[
            {"start": (0, 0), "ability": 2},  # only agent 1 can serve it
            {"start": (0, 0), "ability": 0},  # lowest unused: agent 0 (far away: distance-blind)
            {"start": (0, 0), "ability": 0},  # next: agent 2
            {"start": (0, 0), "ability": 0},  # next: agent 3
            {"start": (0, 0), "ability": 0},  # nobody left
        ],
    )
    assert run("fifo", view) == [1, 0, 2, 3, -1]


def test_fifo__skips_ineligible_and_incapable_agents_and_empty_slots(make_view):
    view = make_view(
        agents=[
            {"pos": (0, 0), "ability": 2, "held": 1},  # ineligible
            {"pos": (0, 0), "ability": 0},  # incapable of slot 0
            {"pos": (5, 5), "ability": 1},
        ],
        tasks=[{"start": (0, 0), "ability": 1}, {"start": (0, 0), "ability": 0}],
        slots=4,
    )
    assert run("fifo", view) == [2, 1, -1, -1]


def test_fifo__leaves_a_task_no_free_agent_can_serve_and_goes_on(make_view):
    view = make_view(
        agents=[{"pos": (0, 0), "ability": 0}, {"pos": (0, 0), "ability": 0}],
        tasks=[{"start": (0, 0), "ability": 2}, {"start": (0, 0)}, {"start": (0, 0)}],
    )
    assert run("fifo", view) == [-1, 0, 1]


# --------------------------------------------------------------------------- greedy


def test_greedy__each_task_in_queue_order_to_the_nearest_free_agent(make_view):
    view = make_view(
        agents=[{"pos": (0, 0)}, {"pos": (5, 0)}, {"pos": (9, 9)}],
        tasks=[{"start": (4, 0)}, {"start": (1, 0)}, {"start": (0, 0)}],
    )
    # T0: d = 4, 1, 14 -> agent 1; T1: d = 1, -, 16 -> agent 0; T2: only agent 2 left.
    assert run("greedy", view) == [1, 0, 2]


def test_greedy__distance_ties_go_to_the_lowest_index(make_view):
    view = make_view(
        agents=[{"pos": (4, 4)}, {"pos": (2, 2)}, {"pos": (0, 4)}],
        tasks=[{"start": (2, 4)}, {"start": (2, 4)}],
    )
    # T0: d = 2, 2, 2 -> agent 0; T1: d = -, 2, 2 -> agent 1.
    assert run("greedy", view) == [0, 1]


def test_greedy__skips_ineligible_and_incapable_agents_and_empty_slots(make_view):
    view = make_view(
        agents=[
            {"pos": (3, 3), "ability": 2, "held": 2},  # ineligible with N = 1
            {"pos": (3, 3), "ability": 0},  # on the start cell but incapable
            {"pos": (9, 9), "ability": 1, "held": 1},  # eligible with N = 1
        ],
        tasks=[{"start": (3, 3), "ability": 1}],
        queue_capacity=1,
        slots=3,
    )
    assert run("greedy", view) == [2, -1, -1]


def test_greedy__uses_the_effective_position(make_view):
    # The view's agent_pos is the effective position (end of the last held task).
    view = make_view(
        agents=[{"pos": (8, 8), "held": 1}, {"pos": (5, 5)}],
        tasks=[{"start": (9, 9)}],
        queue_capacity=1,
    )
    assert run("greedy", view) == [0]


# --------------------------------------------------------------------------- hungarian


def crafted_greedy_trap(make_view):
    # Greedy: T0 -> agent 0 (d 2 < 3), then T1 -> agent 1 (d 5): total 7.
    # Optimum: agent 1 -> T0 (3), agent 0 -> T1 (0): total 3.
    return make_view(
        agents=[{"pos": (0, 0)}, {"pos": (5, 0)}],
        tasks=[{"start": (2, 0)}, {"start": (0, 0)}],
    )


def test_hungarian__beats_greedy_on_a_crafted_case(make_view):
    view = crafted_greedy_trap(make_view)
    greedy, hungarian = run("greedy", view), run("hungarian", view)
    assert greedy == [0, 1]
    assert hungarian == [1, 0]
    assert total_distance(view, greedy) == 7
    assert total_distance(view, hungarian) == 3


def test_hungarian__maximises_the_number_of_pairs_before_distance(make_view):
    # Both feasible pairs together cost 36, one pair alone costs 0: two pairs win.
    view = make_view(
        agents=[{"pos": (0, 0), "ability": 2}, {"pos": (9, 9), "ability": 0}],
        tasks=[{"start": (0, 0), "ability": 0}, {"start": (9, 9), "ability": 2}],
    )
    assert run("hungarian", view) == [1, 0]


def test_hungarian__more_tasks_than_agents_picks_the_nearest(make_view):
    view = make_view(
        agents=[{"pos": (0, 0)}],
        tasks=[{"start": (5, 5)}, {"start": (1, 0)}, {"start": (3, 3)}],
    )
    assert run("hungarian", view) == [-1, 0, -1]


def test_hungarian__skips_ineligible_and_incapable_agents_and_empty_slots(make_view):
    view = make_view(
        agents=[
            {"pos": (2, 2), "ability": 2, "held": 1},  # ineligible
            {"pos": (2, 2), "ability": 0},  # incapable of slot 0
            {"pos": (9, 9), "ability": 1},
        ],
        tasks=[{"start": (2, 2), "ability": 1}, {"start": (9, 9), "ability": 0}],
        slots=3,
    )
    assert run("hungarian", view) == [2, 1, -1]


def test_hungarian__nothing_biddable_gives_no_bids(make_view):
    view = make_view(agents=[{"pos": (0, 0), "held": 1}], tasks=[{"start": (1, 1)}], slots=2)
    bids = get_dispatcher("hungarian")(view, np.random.default_rng(0))
    assert bids.tolist() == [[0, 0]]


def brute_force_best(view):
    """(most pairs, least total distance) over all matchings of biddable pairs."""
    ok = view.biddable()
    dist = view.distance_to_start()
    num_agents, num_slots = ok.shape
    best = (0, 0)
    for size in range(1, min(num_agents, num_slots) + 1):
        for agents in itertools.permutations(range(num_agents), size):
            for slots in itertools.combinations(range(num_slots), size):
                if all(ok[j, k] for j, k in zip(agents, slots, strict=True)):
                    total = sum(int(dist[j, k]) for j, k in zip(agents, slots, strict=True))
                    best = max(best, (size, -total))
    return best[0], -best[1]


@settings(max_examples=120, deadline=None)
@given(data=st.data())
def test_hungarian__equals_brute_force_optimum(make_view, data):
    view = data.draw(views(make_view))
    winners = run("hungarian", view)
    ok = view.biddable()
    assert all(ok[j, k] for k, j in enumerate(winners) if j >= 0)
    pairs = sum(j >= 0 for j in winners)
    assert (pairs, total_distance(view, winners)) == brute_force_best(view)


# --------------------------------------------------------------------------- auction


@pytest.mark.parametrize(
    ("grid", "start", "distance", "level"),
    [
        ((10, 10), (0, 0), 0, 10),  # d = 0
        ((10, 10), (1, 0), 1, 10),  # 10 - floor(10/18)
        ((10, 10), (2, 0), 2, 9),  # 10 - floor(20/18)
        ((10, 10), (9, 0), 9, 5),  # 10 - floor(90/18)
        ((10, 10), (9, 8), 17, 1),  # 10 - floor(170/18) = 1
        ((10, 10), (9, 9), 18, 1),  # d = W + H - 2: max(1, 0)
        ((5, 3), (4, 2), 6, 1),  # d = W + H - 2 on a non-square grid
        ((5, 3), (3, 0), 3, 5),  # 10 - floor(30/6)
    ],
)
def test_auction__level_formula(make_view, grid, start, distance, level):
    view = make_view(agents=[{"pos": (0, 0)}], tasks=[{"start": start}], grid=grid)
    assert view.distance_to_start()[0, 0] == distance
    assert auction_bids(view, np.random.default_rng(0)).tolist() == [[level]]


def test_auction__incapable_agents_and_empty_slots_bid_zero(make_view):
    view = make_view(
        agents=[{"pos": (0, 0), "ability": 0}, {"pos": (9, 9), "ability": 2}],
        tasks=[{"start": (0, 0), "ability": 1}],
        slots=2,
    )
    assert auction_bids(view, np.random.default_rng(0)).tolist() == [[0, 0], [1, 0]]
    assert run("auction", view) == [1, -1]


def test_auction__nearest_capable_eligible_agent_wins_with_lookahead(make_view):
    view = make_view(
        agents=[
            {"pos": (0, 0), "held": 1},  # ineligible although on the start cell
            {"pos": (5, 0)},  # d(T0) = 3 -> 9, d(T1) = 0 -> 10: keeps T1
            {"pos": (0, 1)},  # d(T0) = 3 -> 9, d(T1) = 6 -> 7: keeps T0
        ],
        tasks=[{"start": (2, 0)}, {"start": (5, 0)}],
    )
    assert auction_bids(view, np.random.default_rng(0))[1:].tolist() == [[9, 10], [9, 7]]
    assert run("auction", view) == [2, 1]


# --------------------------------------------------------------------------- random


def test_random__levels_cover_0_to_10_and_nothing_else(make_view):
    view = make_view(agents=[{"pos": (0, 0)}] * 20, tasks=[{"start": (1, 1)}] * 5, slots=50)
    bids = random_bids(view, np.random.default_rng(3))
    assert bids.shape == (20, 50)
    assert set(np.unique(bids).tolist()) == set(range(11))


def test_random__uses_only_the_rng(make_view):
    near = make_view(agents=[{"pos": (0, 0)}, {"pos": (1, 1)}], tasks=[{"start": (0, 0)}] * 3)
    far = make_view(
        agents=[{"pos": (9, 9), "ability": 2, "held": 1}, {"pos": (5, 5)}],
        tasks=[{"start": (3, 7), "ability": 2}],
        slots=3,
        t=40,
    )
    a = random_bids(near, np.random.default_rng(11))
    b = random_bids(far, np.random.default_rng(11))
    np.testing.assert_array_equal(a, b)
    c = random_bids(near, np.random.default_rng(12))
    assert not np.array_equal(a, c)


def test_random__goes_through_the_award_rule(make_view):
    view = make_view(
        agents=[{"pos": (0, 0)}, {"pos": (0, 0), "held": 1}, {"pos": (0, 0)}],
        tasks=[{"start": (1, 1)}, {"start": (2, 2)}],
        slots=3,
    )
    for seed in range(20):
        bids = random_bids(view, np.random.default_rng(seed))
        winners = run("random", view, seed=seed)
        assert winners == dispatch_round(view, bids).tolist()
        assert winners == lookahead_auction(mask_bids(view, bids)).tolist()
        assert 1 not in winners  # ineligible
        assert winners[2] == -1  # empty slot


# --------------------------------------------------------------------------- all dispatchers


@pytest.mark.parametrize("name", CENTRALISED)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_centralised__level_10_pairs_pass_through_the_auction_unchanged(make_view, name, data):
    view = data.draw(views(make_view, max_agents=5, max_slots=5))
    bids = get_dispatcher(name)(view, np.random.default_rng(0))
    assert bids.shape == (view.num_agents, view.num_slots)
    assert set(np.unique(bids).tolist()) <= {0, 10}
    chosen = bids == 10
    assert (chosen.sum(axis=0) <= 1).all() and (chosen.sum(axis=1) <= 1).all()
    assert not (chosen & ~view.biddable()).any()
    expected = [
        int(np.flatnonzero(chosen[:, k])[0]) if chosen[:, k].any() else -1
        for k in range(view.num_slots)
    ]
    assert dispatch_round(view, bids).tolist() == expected


@pytest.mark.parametrize("name", sorted(DISPATCHERS))
@settings(max_examples=40, deadline=None)
@given(data=st.data(), seed=st.integers(0, 2**32 - 1))
def test_dispatch_round__awards_only_biddable_pairs_one_task_per_agent(make_view, name, data, seed):
    view = data.draw(views(make_view, max_agents=5, max_slots=5))
    winners = run(name, view, seed)
    assert len(winners) == view.num_slots
    awarded = [j for j in winners if j >= 0]
    assert len(awarded) == len(set(awarded))
    ok = view.biddable()
    assert all(ok[j, k] for k, j in enumerate(winners) if j >= 0)


@pytest.mark.parametrize("name", sorted(set(DISPATCHERS) - {"random"}))
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_dispatchers__non_random_rules_award_something_whenever_a_pair_is_biddable(
    make_view, name, data
):
    view = data.draw(views(make_view, max_agents=5, max_slots=5))
    winners = run(name, view)
    assert any(j >= 0 for j in winners) == bool(view.biddable().any())
