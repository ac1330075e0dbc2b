"""SPEC §2 generator: abilities, arrivals, cells, deadlines, determinism (common random numbers)."""

from __future__ import annotations

import itertools
import math
from collections import Counter
from fractions import Fraction

import numpy as np
import pytest

from fleetbid.sim.generator import agent_abilities, arrival_times, generate
from fleetbid.sim.types import EnvConfig, mean_manhattan, mean_service_steps

TASK_FIELDS = ("task_id", "task_start", "task_end", "task_create", "task_deadline", "task_ability")


def exact_mean_service_steps(width: int, height: int) -> Fraction:
    """2 E[d] over all ordered pairs of cells (equal cells included), exactly."""
    cells = list(itertools.product(range(width), range(height)))
    total = sum(abs(p[0] - q[0]) + abs(p[1] - q[1]) for p in cells for q in cells)
    return 2 * Fraction(total, len(cells) ** 2)


def same_tasks(a, b) -> bool:
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in TASK_FIELDS)


# --------------------------------------------------------------------------- abilities


def test_agent_abilities__default_cycles_j_mod_3():
    cfg = EnvConfig(num_agents=7)
    assert agent_abilities(cfg, seed=0).tolist() == [0, 1, 2, 0, 1, 2, 0]
    assert generate(cfg, seed=5, episode=2).agent_ability.tolist() == [0, 1, 2, 0, 1, 2, 0]


def test_agent_abilities__explicit_list():
    cfg = EnvConfig(num_agents=3, abilities=(2, 2, 0))
    assert generate(cfg, seed=1).agent_ability.tolist() == [2, 2, 0]


def test_agent_abilities__random_is_fixed_per_seed_and_varies_across_seeds():
    cfg = EnvConfig(num_agents=6, abilities="random")
    first = generate(cfg, seed=3, episode=0).agent_ability
    assert set(first.tolist()) <= {0, 1, 2}
    for episode in range(1, 5):
        np.testing.assert_array_equal(generate(cfg, seed=3, episode=episode).agent_ability, first)
    draws = {tuple(agent_abilities(cfg, seed).tolist()) for seed in range(20)}
    assert len(draws) > 10
    assert set(itertools.chain.from_iterable(draws)) == {0, 1, 2}


# --------------------------------------------------------------------------- arrivals


@pytest.mark.parametrize(
    ("agents", "tasks", "initial"), [(4, 20, 4), (10, 5, 5), (20, 1000, 20), (1, 3, 1)]
)
def test_generate__min_m_a_tasks_at_t0(agents, tasks, initial):
    cfg = EnvConfig(num_agents=agents, num_tasks=tasks)
    assert cfg.n_initial == initial
    for seed in range(5):
        inst = generate(cfg, seed)
        assert inst.num_tasks == tasks
        assert int((inst.task_create == 0).sum()) == initial


@pytest.mark.parametrize("initial", [0, 2, 20])
def test_generate__explicit_initial_tasks(initial):
    cfg = EnvConfig(num_agents=4, num_tasks=20, initial_tasks=initial)
    for seed in range(5):
        create = generate(cfg, seed).task_create
        assert int((create == 0).sum()) == initial


def test_mean_service_steps__is_twice_the_mean_manhattan_distance():
    assert mean_service_steps(10, 10) == pytest.approx(13.2, abs=1e-12)
    assert mean_manhattan(10, 10) == pytest.approx(6.6, abs=1e-12)
    for width, height in [(1, 2), (2, 2), (3, 5), (4, 1), (7, 6)]:
        exact = exact_mean_service_steps(width, height)
        assert mean_service_steps(width, height) == pytest.approx(float(exact), rel=1e-12)
        closed = 2 * (width**2 - 1) / (3 * width) + 2 * (height**2 - 1) / (3 * height)
        assert mean_service_steps(width, height) == pytest.approx(closed, rel=1e-12)


def test_rate__is_load_times_a_over_s_bar():
    assert EnvConfig().rate == pytest.approx(0.8 * 4 / 13.2)
    assert EnvConfig(num_agents=10, load=0.5).rate == pytest.approx(0.5 * 10 / 13.2)
    cfg = EnvConfig(width=5, height=3, num_agents=6, load=1.2)
    assert cfg.rate == pytest.approx(1.2 * 6 / mean_service_steps(5, 3))
    assert EnvConfig(arrival_rate=1.5, load=0.1).rate == 1.5


def test_arrival_times__stops_at_m_and_is_sorted():
    cfg = EnvConfig(num_agents=4, num_tasks=50, arrival_rate=3.0)
    times = arrival_times(cfg, np.random.default_rng(0))
    assert times.shape == (50,)
    assert (np.diff(times) >= 0).all()
    assert times[:4].tolist() == [0, 0, 0, 0]
    assert (times[4:] >= 1).all()


@pytest.mark.parametrize(
    "cfg",
    [
        EnvConfig(num_agents=4, num_tasks=400),  # lambda = 0.8 * 4 / 13.2 ~ 0.242
        EnvConfig(num_agents=4, num_tasks=1500, arrival_rate=1.5),
    ],
    ids=["load", "arrival_rate"],
)
def test_generate__poisson_arrivals_at_rate_lambda(cfg):
    # Count arrivals in steps 1..T, T far enough from the step the M-th task arrives that the
    # cap never binds: the per-step counts must be Poisson(lambda), i.e. mean and variance
    # both lambda. Bounds: about 5 standard deviations of the estimators.
    rate = cfg.rate
    horizon = int(0.5 * (cfg.num_tasks - cfg.n_initial) / rate)
    per_step = []
    for seed in range(50):
        create = generate(cfg, seed).task_create
        assert create.max() > horizon
        per_step.append(np.bincount(create, minlength=horizon + 1)[1 : horizon + 1])
    counts = np.concatenate(per_step)
    n = counts.size
    mean = counts.mean()
    assert abs(mean - rate) < 5 * math.sqrt(rate / n)
    assert counts.var(ddof=1) / mean == pytest.approx(1.0, abs=0.1)


# --------------------------------------------------------------------------- cells, deadlines


def test_generate__start_and_end_are_distinct_cells_in_the_grid():
    cfg = EnvConfig(width=4, height=3, num_agents=5, num_tasks=500)
    for seed in range(3):
        inst = generate(cfg, seed)
        for cells in (inst.task_start, inst.task_end, inst.agent_pos):
            assert ((cells[:, 0] >= 0) & (cells[:, 0] < 4)).all()
            assert ((cells[:, 1] >= 0) & (cells[:, 1] < 3)).all()
        assert (inst.task_start != inst.task_end).any(axis=1).all()


def test_generate__start_end_uniform_over_distinct_pairs():
    cfg = EnvConfig(width=2, height=2, num_agents=4, num_tasks=6000)
    inst = generate(cfg, seed=11)
    pairs = Counter(
        (tuple(s), tuple(e))
        for s, e in zip(inst.task_start.tolist(), inst.task_end.tolist(), strict=True)
    )
    assert len(pairs) == 12  # 4 * 3 ordered pairs of distinct cells, never start == end
    for count in pairs.values():
        assert count == pytest.approx(6000 / 12, rel=0.25)  # about 5.8 standard deviations


def test_generate__initial_positions_are_uniform_cells_and_may_coincide():
    cfg = EnvConfig(width=2, height=2, num_agents=2000, num_tasks=1)
    pos = generate(cfg, seed=8).agent_pos
    counts = Counter(map(tuple, pos.tolist()))
    assert set(counts) == {(0, 0), (1, 0), (0, 1), (1, 1)}
    for count in counts.values():
        assert count == pytest.approx(500, abs=100)  # about 5 standard deviations


def test_generate__deadline_is_create_plus_distance_plus_slack_in_15_35():
    cfg = EnvConfig(num_agents=4, num_tasks=2000)
    inst = generate(cfg, seed=2)
    dist = np.abs(inst.task_start - inst.task_end).sum(axis=1)
    slack = inst.task_deadline - inst.task_create - dist
    assert slack.min() == 15
    assert slack.max() == 35
    assert set(slack.tolist()) == set(range(15, 36))


def test_generate__slack_bounds_are_configurable():
    cfg = EnvConfig(num_agents=3, num_tasks=40, slack_min=7, slack_max=7)
    inst = generate(cfg, seed=0)
    dist = np.abs(inst.task_start - inst.task_end).sum(axis=1)
    np.testing.assert_array_equal(inst.task_deadline, inst.task_create + dist + 7)


def test_generate__task_ability_is_drawn_from_the_agents():
    cfg = EnvConfig(num_agents=3, num_tasks=3000, abilities=(0, 0, 2))
    ability = generate(cfg, seed=4).task_ability
    assert set(ability.tolist()) == {0, 2}  # nobody has 1, so no task asks for it
    assert int((ability == 2).sum()) == pytest.approx(1000, abs=130)  # 5 sd of Bin(3000, 1/3)


def test_generate__every_task_is_feasible_for_some_agent():
    for abilities in [(0, 0, 0), (1, 0, 1), (2, 1), None, "random"]:
        agents = 5 if abilities in (None, "random") else len(abilities)
        cfg = EnvConfig(num_agents=agents, num_tasks=200, abilities=abilities)
        for seed in range(3):
            inst = generate(cfg, seed)
            assert (inst.task_ability <= inst.agent_ability.max()).all()
            assert set(inst.task_ability.tolist()) <= set(inst.agent_ability.tolist())


def test_generate__ids_follow_creation_order():
    inst = generate(EnvConfig(num_agents=4, num_tasks=60), seed=9)
    assert inst.task_id.tolist() == list(range(60))
    assert (np.diff(inst.task_create) >= 0).all()
    assert inst.task_create.max() > 0


# --------------------------------------------------------------------------- determinism


def test_generate__same_seed_and_episode_gives_the_same_instance():
    cfg = EnvConfig(num_agents=4, num_tasks=20)
    a, b = generate(cfg, 42, 7), generate(cfg, 42, 7)
    assert same_tasks(a, b)
    np.testing.assert_array_equal(a.agent_pos, b.agent_pos)
    np.testing.assert_array_equal(a.agent_ability, b.agent_ability)


def test_generate__different_episode_or_seed_gives_a_different_instance():
    cfg = EnvConfig(num_agents=4, num_tasks=20)
    base = generate(cfg, 42, 7)
    for other in (generate(cfg, 42, 8), generate(cfg, 43, 7)):
        assert not same_tasks(base, other)
        assert not np.array_equal(base.agent_pos, other.agent_pos)


def test_generate__task_episode_fixes_tasks_while_positions_follow_the_episode():
    cfg = EnvConfig(num_agents=6, num_tasks=20)
    fixed = [generate(cfg, 5, episode, task_episode=0) for episode in range(4)]
    for episode, inst in enumerate(fixed):
        assert same_tasks(inst, generate(cfg, 5, 0))
        np.testing.assert_array_equal(inst.agent_pos, generate(cfg, 5, episode).agent_pos)
    assert len({inst.agent_pos.tobytes() for inst in fixed}) == 4


# --------------------------------------------------------------------------- horizon and name


@pytest.mark.parametrize(
    ("agents", "tasks", "horizon"),
    [(4, 20, 364), (10, 20, 208), (20, 20, 156), (4, 1000, 13300), (20, 1000, 2740)],
)
def test_horizon__default_is_100_plus_4_ceil_m_s_bar_over_a(agents, tasks, horizon):
    assert EnvConfig(num_agents=agents, num_tasks=tasks).horizon == horizon


def test_horizon__formula_holds_exactly_across_sizes():
    for width, height in [(10, 10), (5, 3), (2, 1)]:
        s_bar = exact_mean_service_steps(width, height)
        for agents, tasks in itertools.product([1, 3, 4, 7, 10], [1, 5, 20, 33]):
            cfg = EnvConfig(width=width, height=height, num_agents=agents, num_tasks=tasks)
            assert cfg.horizon == 100 + 4 * math.ceil(tasks * s_bar / agents)


def test_horizon__explicit_max_steps_wins():
    assert EnvConfig(max_steps=17).horizon == 17


def test_generate__instance_is_named_after_the_run():
    assert generate(EnvConfig(), 0).name == "4A20T_K5_N0"
    cfg = EnvConfig(num_agents=10, num_tasks=1000, lookahead=20, queue=3)
    assert cfg.run_name == "10A1000T_K20_N3"
    assert EnvConfig(name="custom").run_name == "custom"
