"""The executable specification: one episode of SPEC §3, in plain Python.

This module is written to be read next to SPEC §3, not to be fast; the JAX simulator in
:mod:`fleetbid.sim.env` is tested step by step against it.

Ordering note: SPEC §3 processes step ``t`` as arrival, dispatch, start, move, ``t ← t+1``.
This class performs the *arrival* of step ``t`` at the end of the previous step (and in
``__init__`` for ``t = 0``), so that between two calls of :meth:`ReferenceSim.step` the state
is exactly what the dispatch of the coming step sees (:meth:`ReferenceSim.view`). Nothing
observable changes: no decision happens between arrival and dispatch.

On a layout (SPEC §10, traffic off) positions are node indices kept as 1-tuples ``(node,)``,
and a move is one step along the route: a robot on a node takes the route's next edge
(:attr:`Floor.next_hop`) and stays on it for its :attr:`Floor.hop_steps` steps, reaching the
next node at the last of them; pickup and completion happen on reaching the target node. On
``grid:*`` every edge takes one step and the route is §3's x-then-y path, so both worlds agree.

With ``traffic = on`` (SPEC §10) the move of §3.4 is the traffic planner's
(:class:`fleetbid.core.traffic.Traffic`, PIBT): every robot with a task asks for its target,
idle robots for nothing, and the planner moves them all at once with no two robots on one node
or edge. A robot that stands still because of traffic neither moves nor pays the move cost;
it counts a wait step. An idle robot pushed aside moves (and pays) like any other. Pickup and
completion happen on reaching the target node, as without traffic.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from fleetbid.core.auction import lookahead_auction
from fleetbid.core.dispatchers import mask_bids
from fleetbid.core.traffic import Traffic, TrafficEvent
from fleetbid.core.types import AuctionView, IntArray
from fleetbid.sim.types import Instance

COMPLETE_REWARD = 100.0
LATE_PENALTY = -60.0
MOVE_COST = -1.0
TEAM_REWARD = 50.0

UNSET = -1


@dataclass
class TaskRecord:
    """A task's fields (report Eq. 2) and what happened to it."""

    index: int  # position in queue order (internal)
    id: int
    start: tuple[int, ...]  # a cell (x, y); a node (n,) on a layout
    end: tuple[int, ...]
    create: int
    deadline: int
    ability: int
    assign: int = UNSET
    pickup: int = UNSET
    complete: int = UNSET
    agent: int = UNSET  # the winner
    agent_pos: tuple[int, ...] | None = None  # the winner's cell at assignment (report Table 9)


@dataclass
class AgentRecord:
    pos: tuple[int, ...]  # a cell; on a layout the last node reached
    ability: int
    current: int | None = None  # task index
    loaded: bool = False  # heading for the end cell (picked up)
    queue: list[int] = field(default_factory=list)  # individual queue, task indices
    distance: int = 0
    next: int = -1  # on a layout: the node at the end of the edge it is on (-1: on a node)
    left: int = 0  # on a layout: steps left to reach ``next``

    def held(self) -> int:
        return (self.current is not None) + len(self.queue)


def step_toward(pos: tuple[int, int], target: tuple[int, int]) -> tuple[int, int]:
    """One cell toward ``target``: first along x until it matches, then along y (report Fig. 7)."""
    x, y = pos
    tx, ty = target
    if x != tx:
        return (x + (1 if tx > x else -1), y)
    if y != ty:
        return (x, y + (1 if ty > y else -1))
    return pos


class ReferenceSim:
    """One episode on an :class:`Instance` with look-ahead ``K`` and individual queue ``N``."""

    def __init__(
        self,
        inst: Instance,
        lookahead: int,
        queue: int,
        max_steps: int,
        *,
        traffic: bool = False,
        traffic_seed: int = 0,
        staging: int | None = None,
    ) -> None:
        if lookahead < 1:
            raise ValueError(f"lookahead: K must be >= 1, got {lookahead}")
        if queue < 0:
            raise ValueError(f"queue: N must be >= 0, got {queue}")
        self.inst = inst
        self.floor = inst.floor
        self.K = lookahead
        self.N = queue
        self.max_steps = max_steps
        self.t = 0
        self.tasks = [
            TaskRecord(
                index=i,
                id=int(inst.task_id[i]),
                start=tuple(int(v) for v in inst.task_start[i]),
                end=tuple(int(v) for v in inst.task_end[i]),
                create=int(inst.task_create[i]),
                deadline=int(inst.task_deadline[i]),
                ability=int(inst.task_ability[i]),
            )
            for i in range(inst.num_tasks)
        ]
        self.agents = [
            AgentRecord(pos=tuple(int(v) for v in p), ability=int(a))
            for p, a in zip(inst.agent_pos, inst.agent_ability, strict=True)
        ]
        self.queue: list[int] = []  # global queue, task indices in queue order
        self.reward = np.zeros(inst.num_agents)  # episode total per agent
        self.last_reward = np.zeros(inst.num_agents)  # rewards of the last step
        self.completed = 0
        self.last_winners: IntArray = np.full(lookahead, -1, dtype=np.int64)
        self.last_slots: list[int] = []
        self.traffic: Traffic | None = None
        self.wait_steps = 0  # steps robots with a target stood still because of traffic
        self.events: list[TrafficEvent] = []
        self.positions: list[np.ndarray] = []  # with traffic: each step's (A, 3) positions
        self.plan_seconds: list[float] = []  # with traffic: the planner's time of each step
        if traffic:
            if self.floor is None:
                raise ValueError("traffic: needs a layout (use layout grid:WxH for the grid)")
            spots = len(self.agents) // 2 if staging is None else staging
            self.traffic = Traffic(
                self.floor, inst.agent_pos[:, 0], seed=traffic_seed, staging=spots
            )
            self.positions.append(self.traffic.position())
        self._arrive()

    # ------------------------------------------------------------------ state queries

    @property
    def terminated(self) -> bool:
        return self.completed == len(self.tasks)

    @property
    def truncated(self) -> bool:
        return not self.terminated and self.t >= self.max_steps

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated

    def effective_position(self, j: int) -> tuple[int, ...]:
        """End cell of the last task agent ``j`` holds, or its own cell if it holds none."""
        agent = self.agents[j]
        if agent.queue:
            return self.tasks[agent.queue[-1]].end
        if agent.current is not None:
            return self.tasks[agent.current].end
        if agent.next >= 0:  # an idle robot pushed onto an edge (traffic on): where it arrives
            return (agent.next,)
        return agent.pos

    def eligible(self, j: int) -> bool:
        return self.agents[j].held() < self.N + 1

    def lookahead_set(self) -> list[int]:
        return self.queue[: self.K]

    def view(self) -> AuctionView:
        """What the coming dispatch round sees (SPEC §5)."""
        slots = self.lookahead_set()
        k = self.K
        c = self.inst.agent_pos.shape[1]  # 2 coordinates of a cell, 1 of a node
        valid = np.zeros(k, dtype=bool)
        start = np.zeros((k, c), dtype=np.int64)
        end = np.zeros((k, c), dtype=np.int64)
        ability = np.zeros(k, dtype=np.int64)
        deadline = np.zeros(k, dtype=np.int64)
        create = np.zeros(k, dtype=np.int64)
        for s, i in enumerate(slots):
            task = self.tasks[i]
            valid[s] = True
            start[s] = task.start
            end[s] = task.end
            ability[s] = task.ability
            deadline[s] = task.deadline
            create[s] = task.create
        num_agents = len(self.agents)
        return AuctionView(
            grid=self.inst.grid,
            t=self.t,
            queue_capacity=self.N,
            agent_pos=np.asarray(
                [self.effective_position(j) for j in range(num_agents)], dtype=np.int64
            ).reshape(-1, c),
            agent_ability=np.asarray([a.ability for a in self.agents], dtype=np.int64),
            agent_held=np.asarray([a.held() for a in self.agents], dtype=np.int64),
            agent_eligible=np.asarray([self.eligible(j) for j in range(num_agents)], dtype=bool),
            slot_valid=valid,
            task_start=start,
            task_end=end,
            task_ability=ability,
            task_deadline=deadline,
            task_create=create,
            max_steps=self.max_steps,
            floor=self.floor,
        )

    # ------------------------------------------------------------------ the step of §3

    def _arrive(self) -> None:
        """§3.1: tasks with ``create == t`` join the tail of the global queue."""
        for task in self.tasks:
            if task.create == self.t:
                self.queue.append(task.index)

    def _dispatch(self, bids: IntArray) -> None:
        """§3.2: one auction round on the look-ahead set."""
        slots = self.lookahead_set()
        view = self.view()
        winners = lookahead_auction(mask_bids(view, bids))
        self.last_winners = winners
        self.last_slots = list(slots)
        for s, i in enumerate(slots):
            j = int(winners[s])
            if j < 0:
                continue  # stays in the queue, in place
            task = self.tasks[i]
            task.assign = self.t
            task.agent = j
            task.agent_pos = self.agents[j].pos
            self.agents[j].queue.append(i)
        awarded = {slots[s] for s in range(len(slots)) if winners[s] >= 0}
        self.queue = [i for i in self.queue if i not in awarded]

    def _start(self) -> None:
        """§3.3: idle agents take the head of their queue; pickup now if on the start cell."""
        for agent in self.agents:
            if agent.current is None and agent.queue:
                agent.current = agent.queue.pop(0)
                agent.loaded = False
                task = self.tasks[agent.current]
                if agent.pos == task.start and agent.next < 0:
                    task.pickup = self.t
                    agent.loaded = True

    def _target(self, agent: AgentRecord) -> tuple[int, ...] | None:
        if agent.current is None:
            return None
        task = self.tasks[agent.current]
        return task.end if agent.loaded else task.start

    def _move(self, reward: np.ndarray) -> None:
        """§3.4: one cell toward the target; pickup and completion on arrival."""
        if self.traffic is not None:
            self._move_in_traffic(reward)
            return
        for j, agent in enumerate(self.agents):
            target = self._target(agent)
            if target is None:
                continue
            agent.pos = self._advance(agent, target)
            agent.distance += 1
            reward[j] += MOVE_COST
            if agent.pos == target:
                self._reach(j, reward)

    def _move_in_traffic(self, reward: np.ndarray) -> None:
        """§3.4 with traffic on: the planner moves every robot; pickup and completion when a
        robot reaches its target node."""
        traffic = self.traffic
        assert traffic is not None
        targets = [self._target(a) for a in self.agents]
        goal = np.asarray([-1 if q is None else q[0] for q in targets], dtype=np.int64)
        began = time.perf_counter()
        moves = traffic.step(goal, [a.loaded and a.current is not None for a in self.agents])
        self.plan_seconds.append(time.perf_counter() - began)
        self.events.extend(moves.events)
        self.wait_steps += int(moves.waited.sum())
        self.positions.append(traffic.position())
        for j, agent in enumerate(self.agents):
            agent.pos = (int(traffic.node[j]),)
            agent.next, agent.left = int(traffic.next[j]), int(traffic.left[j])
            if moves.moved[j]:
                agent.distance += 1
                reward[j] += MOVE_COST
            if moves.arrived[j] and targets[j] is not None and agent.pos == targets[j]:
                self._reach(j, reward)

    def _reach(self, j: int, reward: np.ndarray) -> None:
        """Agent ``j`` has reached its target: pickup, or completion and its rewards."""
        agent = self.agents[j]
        assert agent.current is not None
        task = self.tasks[agent.current]
        if not agent.loaded:
            task.pickup = self.t + 1
            agent.loaded = True
            return
        task.complete = self.t + 1
        reward[j] += COMPLETE_REWARD
        if task.complete > task.deadline:
            reward[j] += LATE_PENALTY
        reward += TEAM_REWARD
        agent.current = None
        agent.loaded = False
        self.completed += 1

    def _advance(self, agent: AgentRecord, target: tuple[int, ...]) -> tuple[int, ...]:
        """Where one move takes ``agent`` toward ``target``: the next cell (x, then y) on the
        grid; on a layout one step along the route's edge, its node only once reached."""
        if self.floor is None:
            return step_toward(agent.pos, target)  # type: ignore[arg-type]
        if agent.left == 0:  # on a node: take the route's next edge
            u, q = agent.pos[0], target[0]
            agent.next = int(self.floor.next_hop[u, q])
            agent.left = int(self.floor.hop_steps[u, q])
        agent.left -= 1
        if agent.left > 0:
            return agent.pos
        reached, agent.next = agent.next, -1
        return (reached,)

    def loaded_lengths(self) -> list[int]:
        """Each task's ``d(start, end)`` (Manhattan on the grid, travel time on a layout)."""
        return [int(v) for v in self.inst.task_lengths()]

    def step(self, bids: IntArray) -> np.ndarray:
        """Dispatch, start and move with ``bids`` (``A x K`` levels); returns the step's rewards."""
        if self.done:
            raise RuntimeError("episode is over")
        reward = np.zeros(len(self.agents))
        self._dispatch(np.asarray(bids, dtype=np.int64))
        self._start()
        self._move(reward)
        self.t += 1
        self.reward += reward
        self.last_reward = reward
        if not self.terminated:
            self._arrive()
        return reward

    def run(self, bidder: Callable[[AuctionView], IntArray]) -> None:
        """Step until the episode terminates or is truncated, asking ``bidder`` for bids."""
        while not self.done:
            self.step(bidder(self.view()))

    @property
    def distance(self) -> int:
        return sum(a.distance for a in self.agents)
