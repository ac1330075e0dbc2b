"""The §6 transition on a hand-made episode, with exact values.

Grid 5 × 1, two agents, K = 2, N = 0, γ = 0.5 (every sum below is exact in float32)::

    x:   0    1    2    3    4
        a0   T0s  T0e  T1s  T1e,a1        T2 (created at t = 1): start 2, end 0

Scripted bids: a0 bids [5, 3], a1 bids [2, 7] in every round.

- t = 0: both decide; a0 keeps slot 0 (T0) at 5, a1 slot 1 (T1) at 7; both win.
- t = 1: both pick up (−1 each); T2 arrives, nobody is eligible.
- t = 2 (step 1 finished both tasks): a0 +199 (−1, +100, +50·2), a1 +139 (T1 late: −60).
  Round t = 2: both eligible, the look-ahead set is [T2, empty]: a0 keeps slot 0 at 5 and
  wins, a1 keeps slot 0 at 2 and loses. Their first transitions close here:
  a0: R = −1 + ½·199 = 98.5, a1: R = −1 + ½·139 = 68.5, both γ² = 0.25, not done.
- t = 2..3: a0 picks T2 up on the spot and moves twice, completing at t = 4 (+100 + 50);
  a1 is idle, eligible at t = 3 but has no task to bid on (no decision).
  At the end: a0: R = −1 + ½·149 = 73.5, a1: R = 0 + ½·50 = 25, both γ² = 0.25, done.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from fleetbid.core.observation import observe as observe_np
from fleetbid.learn import shaping
from fleetbid.learn.replay import Pending, Transition, record_step, surviving_decision
from fleetbid.sim import env
from fleetbid.sim.reference import ReferenceSim

GAMMA = 0.5


def _instance(scenario):  # type: ignore[no-untyped-def]
    return scenario(
        agents=[((0, 0), 0), ((4, 0), 0)],
        tasks=[
            {"start": (1, 0), "end": (2, 0), "deadline": 100},
            {"start": (3, 0), "end": (4, 0), "deadline": 1},
            {"start": (2, 0), "end": (0, 0), "create": 1, "deadline": 100},
        ],
        grid=(5, 1),
    )


def _run(inst) -> tuple[Transition, int, list[np.ndarray]]:  # type: ignore[no-untyped-def]
    shape = env.EnvShape(num_agents=2, num_tasks=3, lookahead=2, queue=0)
    params = env.make_params(shape, 2, 0, 100)
    state = env.reset(env.pad_instance(inst, shape), params)
    bids = jnp.asarray([[[5, 3], [2, 7]]], dtype=jnp.int32)  # (E=1, A, K)
    rows = []
    observe = jax.jit(lambda s: shaping.observe(env.view(s), "features"))
    record = jax.jit(record_step, static_argnames="gamma")
    obs, ok = observe(state)
    pending = Pending(
        obs=jnp.zeros((1, 2, obs.shape[-1])),
        action=jnp.zeros((1, 2), jnp.int32),
        ret=jnp.zeros((1, 2)),
        disc=jnp.ones((1, 2)),
        active=jnp.zeros((1, 2), bool),
    )
    steps = 0
    while not bool(state.done):
        live = ~state.done[None]
        state2, reward = env.step(state, bids[0])
        obs2, ok2 = observe(state2)
        pending, tr, valid = record(
            pending,
            obs[None],
            ok[None],
            bids,
            reward[None],
            obs2[None],
            ok2[None],
            (state2.done & live[0])[None],
            state2.terminated[None],
            live,
            gamma=GAMMA,
        )
        rows.append(np.asarray(tr.pack())[np.asarray(valid)])
        state, obs, ok = state2, obs2, ok2
        steps += 1
    packed = np.concatenate(rows)
    return Transition.unpack(jnp.asarray(packed), 2, obs.shape[-1]), steps, rows


def test_record_step__hand_made_episode_gives_exact_transitions(scenario):  # type: ignore[no-untyped-def]
    inst = _instance(scenario)
    tr, steps, per_step = _run(inst)
    assert steps == 4
    assert [len(r) for r in per_step] == [0, 0, 2, 2]  # closed at round t = 2, then at the end
    np.testing.assert_array_equal(np.asarray(tr.action), [5, 7, 5, 2])
    np.testing.assert_array_equal(np.asarray(tr.reward), [98.5, 68.5, 73.5, 25.0])
    np.testing.assert_array_equal(np.asarray(tr.discount), [0.25, 0.25, 0.25, 0.25])
    np.testing.assert_array_equal(np.asarray(tr.done), [False, False, True, True])

    # observations: the NumPy §6 features of the reference simulator at t = 0 and t = 2
    ref = ReferenceSim(inst, lookahead=2, queue=0, max_steps=100)
    o0 = observe_np(ref.view())
    ref.step(np.asarray([[5, 3], [2, 7]]))
    ref.step(np.asarray([[5, 3], [2, 7]]))
    v2 = ref.view()
    o2 = observe_np(v2)
    obs = np.asarray(tr.obs)
    np.testing.assert_array_equal(obs[0], o0[0, 0])  # a0's decision: slot 0 at t = 0
    np.testing.assert_array_equal(obs[1], o0[1, 1])  # a1's decision: slot 1 at t = 0
    np.testing.assert_array_equal(obs[2], o2[0, 0])  # a0's second decision: slot 0 at t = 2
    np.testing.assert_array_equal(obs[3], o2[1, 0])  # a1's second decision: slot 0 at t = 2
    nxt, nok = np.asarray(tr.next_obs), np.asarray(tr.next_ok)
    np.testing.assert_array_equal(nxt[0], o2[0])  # closed at t = 2 with that round's view
    np.testing.assert_array_equal(nxt[1], o2[1])
    np.testing.assert_array_equal(nok[:2], v2.biddable())  # [[True, False], [True, False]]
    np.testing.assert_array_equal(nok[2:], False)  # terminated: nothing to bootstrap from


def test_surviving_decision__highest_biddable_bid_earliest_on_ties() -> None:
    bids = jnp.asarray([[0, 6, 6, 2], [9, 1, 1, 1], [0, 0, 0, 0], [3, 3, 3, 3]])
    ok = jnp.asarray(
        [
            [True, True, True, True],
            [False, True, True, True],  # slot 0 not biddable: its 9 does not count
            [False, True, True, False],  # bids 0 everywhere: "no bid" on the earliest slot
            [False, False, False, False],  # no slot to bid on: no decision
        ]
    )
    slot, decide = surviving_decision(bids, ok)
    assert slot[:3].tolist() == [1, 1, 1]
    assert decide.tolist() == [True, True, True, False]
