"""SPEC §3, sentence by sentence, on scripted scenarios of the reference simulator.

The reference performs the arrival of step ``t`` at the end of step ``t - 1`` (and in
``__init__`` for ``t = 0``), so between two ``step`` calls the state is what the coming
dispatch sees.
"""

from __future__ import annotations

import numpy as np
import pytest

from fleetbid.core.auction import lookahead_auction
from fleetbid.core.dispatchers import get_dispatcher
from fleetbid.sim.metrics import reference_metrics
from fleetbid.sim.reference import UNSET, ReferenceSim, step_toward

FAR = (9, 9)


def step(sim, *rows):
    """One step with the given bid rows (one per agent); no rows means no bids at all."""
    bids = np.asarray(rows, dtype=np.int64) if rows else np.zeros((len(sim.agents), sim.K), int)
    return sim.step(bids).tolist()


def task(sim, tid):
    (record,) = [t for t in sim.tasks if t.id == tid]
    return record


# --------------------------------------------------------------------------- clock and arrival


def cells_driven(sim):
    """The one agent's cell after each step: a bid of 10 on the first step, then none until the
    episode is done."""
    step(sim, [10])
    path = [sim.agents[0].pos]
    while not sim.done:
        step(sim, [0])
        path.append(sim.agents[0].pos)
    return path


def test_reference__clock_starts_at_zero(scenario, make_sim):
    sim = make_sim(scenario([((0, 0), 0)], [{"start": (1, 1), "end": (2, 2)}]))
    assert sim.t == 0
    assert sim.view().t == 0
    step(sim)
    assert sim.t == 1
    assert sim.view().t == 1


def test_reference__arrival_joins_the_tail_in_creation_then_id_order(scenario, make_sim, task_ids):
    inst = scenario(
        [(FAR, 0)],
        [
            {"id": 5, "start": (1, 0), "end": (1, 1), "create": 1},
            {"id": 2, "start": (2, 0), "end": (2, 1), "create": 0},
            {"id": 9, "start": (3, 0), "end": (3, 1), "create": 1},
            {"id": 1, "start": (4, 0), "end": (4, 1), "create": 0},
            {"id": 0, "start": (5, 0), "end": (5, 1), "create": 2},
        ],
    )
    sim = make_sim(inst, lookahead=5)
    assert task_ids(sim, sim.queue) == [1, 2]
    step(sim)
    assert task_ids(sim, sim.queue) == [1, 2, 5, 9]
    step(sim)
    assert task_ids(sim, sim.queue) == [1, 2, 5, 9, 0]  # id 0 joins the tail: created later
    assert sim.view().task_start[:, 0].tolist() == [4, 2, 1, 3, 5]


def test_reference__task_is_biddable_from_its_create_step(scenario, make_sim):
    sim = make_sim(scenario([((0, 0), 0)], [{"start": (3, 3), "end": (4, 4), "create": 3}]))
    for _ in range(3):
        assert sim.view().slot_valid.tolist() == [False]
        step(sim, [10])  # a bid on an empty slot does nothing
        assert task(sim, 0).assign == UNSET
    assert sim.t == 3
    assert sim.view().slot_valid.tolist() == [True]
    step(sim, [10])
    assert task(sim, 0).assign == 3


# --------------------------------------------------------------------------- eligibility


@pytest.mark.parametrize("queue", [0, 1, 2])
def test_reference__eligible_iff_holding_fewer_than_n_plus_1(scenario, make_sim, queue):
    long_trip = {"start": FAR, "end": (9, 8)}  # 18 cells away: nothing completes here
    sim = make_sim(scenario([((0, 0), 0)], [long_trip] * 5), queue=queue)
    for s in range(queue + 3):
        held = min(s, queue + 1)
        assert sim.agents[0].held() == held
        assert sim.view().agent_held.tolist() == [held]
        assert sim.eligible(0) == (held < queue + 1)
        assert sim.view().agent_eligible.tolist() == [held < queue + 1]
        step(sim, [10])
    # Only N + 1 tasks were ever awarded although the agent bid 10 every step.
    assert [t.assign for t in sim.tasks] == [*range(queue + 1), *[UNSET] * (4 - queue)]


def test_reference__current_task_counts_as_held_until_complete(scenario, make_sim):
    inst = scenario(
        [((0, 0), 0)], [{"start": (1, 0), "end": (2, 0)}, {"start": FAR, "end": (0, 0)}]
    )
    sim = make_sim(inst, queue=0)
    step(sim, [10])  # awarded T0, moves to (1, 0): pickup
    assert sim.agents[0].current == 0 and not sim.eligible(0)
    step(sim, [10])  # ineligible: T1 stays; T0 completes at t = 2
    assert task(sim, 1).assign == UNSET
    assert task(sim, 0).complete == 2
    assert sim.eligible(0)
    step(sim, [10])
    assert task(sim, 1).assign == 2


# --------------------------------------------------------------------------- look-ahead set


def test_reference__lookahead_set_is_the_first_k_queued_tasks(scenario, make_sim, task_ids):
    tasks = [{"start": (i, 0), "end": (i, 1)} for i in range(5)]
    sim = make_sim(scenario([(FAR, 0)], tasks), lookahead=3)
    assert task_ids(sim, sim.lookahead_set()) == [0, 1, 2]
    view = sim.view()
    assert view.slot_valid.tolist() == [True, True, True]
    assert view.task_start.tolist() == [[0, 0], [1, 0], [2, 0]]


def test_reference__lookahead_set_is_shorter_when_the_queue_is(scenario, make_sim, task_ids):
    inst = scenario(
        [(FAR, 0)],
        [
            {"start": (1, 2), "end": (3, 4), "deadline": 40, "ability": 0},
            {"start": (5, 6), "end": (7, 8), "deadline": 50, "ability": 0},
        ],
    )
    sim = make_sim(inst, lookahead=4)
    assert task_ids(sim, sim.lookahead_set()) == [0, 1]
    view = sim.view()
    assert view.num_slots == 4
    assert view.slot_valid.tolist() == [True, True, False, False]
    assert view.task_start.tolist() == [[1, 2], [5, 6], [0, 0], [0, 0]]
    assert view.task_end.tolist() == [[3, 4], [7, 8], [0, 0], [0, 0]]
    assert view.task_deadline.tolist() == [40, 50, 0, 0]


def test_reference__k1_only_the_head_can_be_awarded(scenario, make_sim):
    inst = scenario(
        [((0, 0), 0), ((0, 0), 0)],
        [{"start": (5, 5), "end": (5, 6)}, {"start": (0, 0), "end": (0, 1)}],
    )
    sim = make_sim(inst, lookahead=1)
    step(sim, [3], [8])
    assert (task(sim, 0).agent, task(sim, 0).assign) == (1, 0)
    assert task(sim, 1).assign == UNSET  # agent 0 was free, but T1 was not in the look-ahead set
    step(sim, [1], [0])
    assert (task(sim, 1).agent, task(sim, 1).assign) == (0, 1)


def test_reference__k2_lets_a_free_agent_take_the_second_task(scenario, make_sim):
    inst = scenario(
        [((0, 0), 0), ((0, 0), 0)],
        [{"start": (5, 5), "end": (5, 6)}, {"start": (0, 0), "end": (0, 1)}],
    )
    sim = make_sim(inst, lookahead=2)
    step(sim, [0, 1], [8, 0])
    assert [(t.agent, t.assign) for t in sim.tasks] == [(1, 0), (0, 0)]


# --------------------------------------------------------------------------- bids


def test_reference__level_0_is_no_bid(scenario, make_sim, task_ids):
    inst = scenario([((0, 0), 2), ((4, 4), 2)], [{"start": (1, 1), "end": (2, 2)}] * 2)
    sim = make_sim(inst, lookahead=2)
    assert step(sim, [0, 0], [0, 0]) == [0.0, 0.0]
    assert task_ids(sim, sim.queue) == [0, 1]
    assert [a.pos for a in sim.agents] == [(0, 0), (4, 4)]
    step(sim, [0, 1], [0, 0])  # the lowest non-zero level is a bid
    assert (task(sim, 1).agent, task(sim, 1).assign) == (0, 1)
    assert task_ids(sim, sim.queue) == [0]


def test_reference__bids_of_incapable_agents_are_zeroed(scenario, make_sim, task_ids):
    inst = scenario(
        [((0, 0), 0), ((0, 0), 1), ((0, 0), 2)],
        [
            {"start": (1, 1), "end": (2, 2), "ability": 2},
            {"start": (1, 1), "end": (2, 2), "ability": 1},
        ],
    )
    sim = make_sim(inst, lookahead=1)
    step(sim, [10], [10], [0])  # only incapable bidders: T0 stays queued
    assert task_ids(sim, sim.queue) == [0, 1]
    step(sim, [10], [10], [1])  # the capable agent's 1 beats two 10s
    assert (task(sim, 0).agent, task(sim, 0).assign) == (2, 1)
    step(sim, [10], [2], [0])  # a_j >= r_i: ability 1 serves ability 1; ability 0 does not
    assert (task(sim, 1).agent, task(sim, 1).assign) == (1, 2)


def test_reference__lookahead_rule_keeps_only_each_agents_highest_bid(scenario, make_sim):
    tasks = [{"start": (1, 1), "end": (2, 2)}] * 2
    sim = make_sim(scenario([((0, 0), 0), ((0, 0), 0)], tasks), lookahead=2)
    step(sim, [3, 9], [5, 0])  # agent 0 keeps 9 on T1; its 3 on T0 is dropped, so agent 1 wins T0
    assert [t.agent for t in sim.tasks] == [1, 0]


def test_reference__lookahead_rule_drops_lower_bids_even_if_the_best_one_loses(
    scenario, make_sim, task_ids
):
    tasks = [{"start": (1, 1), "end": (2, 2)}] * 2
    sim = make_sim(scenario([((0, 0), 0), ((0, 0), 0)], tasks), lookahead=2)
    step(sim, [4, 9], [0, 10])
    assert [t.agent for t in sim.tasks] == [UNSET, 1]
    assert task_ids(sim, sim.queue) == [0]


def test_reference__lookahead_rule_tie_goes_to_the_earliest_task(scenario, make_sim):
    tasks = [{"start": (1, 1), "end": (2, 2)}] * 3
    sim = make_sim(scenario([((0, 0), 0)], tasks), lookahead=3)
    step(sim, [2, 7, 7])
    assert [t.agent for t in sim.tasks] == [UNSET, 0, UNSET]


def test_reference__award_goes_to_the_highest_bid_ties_to_the_lowest_index(scenario, make_sim):
    tasks = [{"start": (1, 1), "end": (2, 2)}] * 2
    sim = make_sim(scenario([((0, 0), 0)] * 4, tasks), lookahead=2)
    step(sim, [0, 5], [6, 0], [0, 8], [6, 0])
    assert [t.agent for t in sim.tasks] == [1, 2]


def test_reference__report_table_1_round(scenario, make_sim, task_ids):
    table_1 = [[0, 0, 0, 0, 0], [1, 6, 1, 3, 2], [7, 0, 0, 1, 3], [4, 8, 0, 2, 0]]
    tasks = [{"start": (i, 0), "end": (i, 1)} for i in range(5)]
    sim = make_sim(scenario([(FAR, 0)] * 4, tasks), lookahead=5)
    step(sim, *table_1)
    assert sim.last_winners.tolist() == lookahead_auction(table_1).tolist() == [2, 3, -1, -1, -1]
    assert task_ids(sim, sim.last_slots) == [0, 1, 2, 3, 4]
    assert [t.agent for t in sim.tasks] == [2, 3, UNSET, UNSET, UNSET]
    assert task_ids(sim, sim.queue) == [2, 3, 4]


# --------------------------------------------------------------------------- award bookkeeping


def test_reference__unawarded_tasks_stay_in_place(scenario, make_sim, task_ids):
    tasks = [{"start": (i, 0), "end": (i, 1)} for i in range(4)]
    tasks.append({"start": (4, 0), "end": (4, 1), "create": 1})
    sim = make_sim(scenario([(FAR, 0)] * 2, tasks), lookahead=4)
    step(sim, [0, 10, 0, 0], [0, 0, 0, 10])
    assert task_ids(sim, sim.queue) == [0, 2, 4]
    assert task_ids(sim, sim.lookahead_set()) == [0, 2, 4]


def test_reference__award_sets_assign_to_t_and_leaves_the_queue(scenario, make_sim, task_ids):
    sim = make_sim(scenario([((0, 0), 0), ((6, 6), 0)], [{"start": (3, 3), "end": (3, 4)}]))
    step(sim)
    step(sim)
    assert task(sim, 0).assign == UNSET
    step(sim, [0], [4])
    record = task(sim, 0)
    assert (record.assign, record.agent, record.agent_pos) == (2, 1, (6, 6))
    assert sim.queue == []


def test_reference__awarded_task_joins_the_tail_of_the_winners_queue(scenario, make_sim):
    inst = scenario(
        [((0, 0), 0)],
        [
            {"start": (1, 0), "end": (5, 0)},
            {"start": (7, 7), "end": (8, 8)},
            {"start": (5, 2), "end": (5, 4)},
        ],
    )
    sim = make_sim(inst, lookahead=3, queue=2)
    step(sim, [10, 0, 0])  # T0 becomes the current task at once; the agent moves to (1, 0)
    agent = sim.agents[0]
    assert (agent.current, agent.queue, agent.pos) == (0, [], (1, 0))
    assert sim.effective_position(0) == (5, 0)  # end of the current task
    step(sim, [0, 10, 0])  # queue is [T1, T2]: T2 is won
    assert (agent.current, agent.queue) == (0, [2])
    assert sim.effective_position(0) == (5, 4)
    step(sim, [10, 0, 0])  # queue is [T1]: T1 joins behind T2
    assert (agent.current, agent.queue) == (0, [2, 1])
    assert sim.effective_position(0) == (8, 8)
    assert sim.view().agent_pos.tolist() == [[8, 8]]
    assert task(sim, 1).agent_pos == (2, 0)  # the winner's own cell at assignment
    step(sim)
    step(sim)  # T0 completes at t = 5
    assert (task(sim, 0).complete, agent.current, agent.queue) == (5, None, [2, 1])
    step(sim)  # Start takes the head of the individual queue: T2, not the lower id T1
    assert (agent.current, agent.queue, agent.pos) == (2, [1], (5, 1))


def test_reference__each_agent_wins_at_most_one_task_per_round(scenario, make_sim):
    tasks = [{"start": FAR, "end": (9, 8)}] * 3
    sim = make_sim(scenario([((0, 0), 0)], tasks), lookahead=3, queue=2)
    for t in range(3):
        step(sim, *[[10] * 3])
        assert sim.agents[0].held() == t + 1
    assert [r.assign for r in sim.tasks] == [0, 1, 2]


# --------------------------------------------------------------------------- start and move


def test_reference__start_takes_the_queue_head_and_moves_in_the_same_step(scenario, make_sim):
    sim = make_sim(scenario([((0, 0), 0)], [{"start": (2, 0), "end": (2, 1)}]))
    assert step(sim, [10]) == [-1.0]
    assert (sim.agents[0].current, sim.agents[0].pos) == (0, (1, 0))


def test_reference__pickup_is_t_when_already_on_the_start_cell(scenario, make_sim):
    inst = scenario([((2, 2), 0), ((0, 0), 0)], [{"start": (2, 2), "end": (4, 2)}])
    sim = make_sim(inst)
    assert step(sim, [10], [0]) == [-1.0, 0.0]
    assert task(sim, 0).pickup == 0
    assert sim.agents[0].pos == (3, 2)
    assert step(sim, [0], [0]) == [-1.0 + 100.0 + 50.0, 50.0]
    assert task(sim, 0).complete == 2
    assert sim.terminated and sim.t == 2


def test_reference__moves_along_x_first_then_y(scenario, make_sim):
    sim = make_sim(scenario([((0, 0), 0)], [{"start": (2, 2), "end": (2, 3)}]))
    path = cells_driven(sim)
    assert path == [(1, 0), (2, 0), (2, 1), (2, 2), (2, 3)]
    assert (task(sim, 0).pickup, task(sim, 0).complete) == (4, 5)


def test_reference__moves_toward_lower_coordinates_x_first(scenario, make_sim):
    sim = make_sim(scenario([((3, 3), 0)], [{"start": (1, 0), "end": (0, 0)}]))
    path = cells_driven(sim)
    assert path == [(2, 3), (1, 3), (1, 2), (1, 1), (1, 0), (0, 0)]


def test_step_toward__one_cell_x_then_y():
    assert step_toward((0, 0), (2, 2)) == (1, 0)
    assert step_toward((2, 0), (2, 2)) == (2, 1)
    assert step_toward((5, 5), (2, 9)) == (4, 5)
    assert step_toward((2, 5), (2, 1)) == (2, 4)
    assert step_toward((2, 2), (2, 2)) == (2, 2)


def test_reference__each_move_costs_1_and_adds_1_to_the_distance(scenario, make_sim):
    inst = scenario([((0, 0), 0), ((5, 5), 0)], [{"start": (3, 0), "end": (3, 2)}])
    sim = make_sim(inst)
    rewards = [step(sim, [10], [0])]
    assert sim.agents[0].distance == 1
    for s in range(2, 5):
        rewards.append(step(sim))
        assert sim.agents[0].distance == s
    assert rewards == [[-1.0, 0.0]] * 4
    assert (sim.agents[1].distance, sim.distance) == (0, 4)


def test_reference__arriving_at_start_sets_pickup_t_plus_1_and_stops_there(scenario, make_sim):
    sim = make_sim(scenario([((0, 0), 0)], [{"start": (1, 0), "end": (1, 2)}]))
    step(sim, [10])
    agent, record = sim.agents[0], task(sim, 0)
    assert (agent.pos, record.pickup, agent.loaded, agent.distance) == ((1, 0), 1, True, 1)
    step(sim)
    assert agent.pos == (1, 1)
    step(sim)
    assert (agent.pos, record.complete, agent.distance) == ((1, 2), 3, 3)


def test_reference__completion_on_time_and_late(scenario, make_sim):
    # Both tasks complete at t + 1 = 3; complete > deadline is late, complete == deadline is not.
    inst = scenario(
        [((0, 0), 0), ((0, 5), 0)],
        [
            {"start": (1, 0), "end": (3, 0), "deadline": 3},
            {"start": (1, 5), "end": (3, 5), "deadline": 2},
        ],
    )
    sim = make_sim(inst, lookahead=2)
    assert step(sim, [10, 0], [0, 10]) == [-1.0, -1.0]
    assert step(sim) == [-1.0, -1.0]
    assert sim.t == 2
    assert step(sim) == [-1.0 + 100.0 + 50.0 + 50.0, -1.0 + 100.0 - 60.0 + 50.0 + 50.0]
    assert [t.complete for t in sim.tasks] == [3, 3]
    assert [a.current for a in sim.agents] == [None, None]
    assert sim.reward.tolist() == [197.0, 137.0]


def test_reference__team_reward_goes_to_every_agent(scenario, make_sim):
    inst = scenario(
        [((0, 0), 0), ((5, 5), 0), ((9, 9), 0)],
        [{"start": (0, 0), "end": (1, 0)}, {"start": (4, 5), "end": (4, 9)}],
    )
    sim = make_sim(inst, lookahead=2)
    # Agent 0 picks up at once and completes in the same step; agent 1 is still on its way.
    assert step(sim, [10, 0], [0, 10], [0, 0]) == [-1.0 + 100.0 + 50.0, -1.0 + 50.0, 50.0]
    assert task(sim, 0).complete == 1
    assert sim.agents[0].current is None


# --------------------------------------------------------------------------- effective position


def test_reference__effective_position_is_own_cell_when_holding_nothing(scenario, make_sim):
    sim = make_sim(scenario([((2, 3), 0), ((7, 1), 0)], [{"start": (5, 5), "end": (6, 6)}]))
    assert [sim.effective_position(j) for j in range(2)] == [(2, 3), (7, 1)]
    assert sim.view().agent_pos.tolist() == [[2, 3], [7, 1]]


def test_reference__bidders_see_the_effective_position(scenario, make_sim):
    # Agent 0 stands next to T1's start but will be at (9, 9) when done with T0.
    inst = scenario(
        [((0, 0), 0), ((9, 0), 0)],
        [{"start": (0, 1), "end": FAR}, {"start": (0, 2), "end": (0, 3)}],
    )
    sim = make_sim(inst, lookahead=1, queue=1)
    step(sim, [10], [0])
    view = sim.view()
    assert view.agent_pos.tolist() == [[9, 9], [9, 0]]
    assert view.distance_to_start().tolist() == [[16], [11]]
    step(sim, *get_dispatcher("auction")(view, np.random.default_rng(0)).tolist())
    assert task(sim, 1).agent == 1


# --------------------------------------------------------------------------- episode end


def test_reference__terminates_when_all_tasks_are_complete(scenario, make_sim):
    inst = scenario(
        [((0, 0), 0)], [{"start": (0, 0), "end": (1, 0)}, {"start": (1, 0), "end": (2, 0)}]
    )
    sim = make_sim(inst, lookahead=2, queue=1, max_steps=50)
    step(sim, [10, 0])
    assert not sim.done
    step(sim, [10, 10])  # the bid on the second slot is ignored: the slot is empty
    assert (sim.terminated, sim.truncated, sim.done, sim.t) == (True, False, True, 2)
    with pytest.raises(RuntimeError, match="over"):
        step(sim)
    metrics = reference_metrics(sim)
    assert (metrics["completed"], metrics["steps"], metrics["truncated"]) == (2.0, 2.0, 0.0)


def test_reference__termination_at_the_last_allowed_step_is_not_truncation(scenario, make_sim):
    sim = make_sim(scenario([((0, 0), 0)], [{"start": (0, 0), "end": (2, 0)}]), max_steps=2)
    step(sim, [10])
    step(sim)
    assert (sim.terminated, sim.truncated, sim.t) == (True, False, 2)


def test_reference__truncated_at_max_steps_and_reported(scenario, make_sim):
    inst = scenario(
        [((0, 0), 0)],
        [{"start": (5, 5), "end": (6, 6)}, {"start": (1, 1), "end": (2, 2), "create": 10}],
    )
    sim = make_sim(inst, max_steps=3)
    step(sim, [10])
    step(sim)
    assert not sim.done
    step(sim)
    assert (sim.terminated, sim.truncated, sim.done, sim.t) == (False, True, True, 3)
    with pytest.raises(RuntimeError, match="over"):
        step(sim)
    metrics = reference_metrics(sim)
    assert (metrics["completed"], metrics["steps"], metrics["truncated"]) == (0.0, 3.0, 1.0)
    assert metrics["reward"] == -3.0


def test_reference__run_steps_a_bidder_until_done(scenario, make_sim):
    inst = scenario(
        [((0, 0), 0), ((9, 9), 0)],
        [{"start": (8, 9), "end": (8, 7)}, {"start": (0, 1), "end": (0, 3), "create": 1}],
    )
    sim = make_sim(inst, lookahead=2)
    greedy = get_dispatcher("greedy")
    sim.run(lambda view: greedy(view, np.random.default_rng(0)))
    # Agent 1: (9, 9) -> (8, 9) pickup 1 -> (8, 7) complete 3.
    # Agent 0: T1 arrives at t = 1 -> (0, 1) pickup 2 -> (0, 3) complete 4.
    assert [(t.agent, t.assign, t.pickup, t.complete) for t in sim.tasks] == [
        (1, 0, 1, 3),
        (0, 1, 2, 4),
    ]
    assert (sim.terminated, sim.t) == (True, 4)


def test_reference__bids_must_be_a_by_k(scenario, make_sim):
    sim = make_sim(scenario([((0, 0), 0)] * 2, [{"start": (0, 0), "end": (1, 0)}]), lookahead=2)
    for shape in [(1, 2), (2, 1), (2, 3), (2,)]:
        with pytest.raises(ValueError, match="A x K"):
            sim.step(np.full(shape, 10))
    assert sim.t == 0 and sim.tasks[0].assign == UNSET


@pytest.mark.parametrize("bad", [[[11, 0], [0, 0]], [[0, 0], [0, -1]], [[0, 12], [0, 0]]])
def test_reference__bid_levels_outside_0_to_10_are_refused(scenario, make_sim, bad):
    # Agent 1 is incapable and slot 1 is empty: a bad level is refused there too.
    inst = scenario([((0, 0), 2), ((5, 5), 0)], [{"start": (0, 0), "end": (1, 0), "ability": 1}])
    sim = make_sim(inst, lookahead=2)
    with pytest.raises(ValueError, match="levels"):
        sim.step(np.array(bad))
    assert sim.t == 0 and sim.tasks[0].assign == UNSET


@pytest.mark.parametrize(("lookahead", "queue"), [(0, 0), (1, -1)])
def test_reference_sim__rejects_k_below_1_and_negative_n(scenario, lookahead, queue):
    inst = scenario([((0, 0), 0)], [{"start": (0, 0), "end": (1, 0)}])
    with pytest.raises(ValueError, match="K must be" if lookahead < 1 else "N must be"):
        ReferenceSim(inst, lookahead=lookahead, queue=queue, max_steps=10)
