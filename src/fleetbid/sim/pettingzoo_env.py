"""PettingZoo ``ParallelEnv`` adapter over the reference simulator (SPEC §8).

Per-agent dicts exist only here, at the edge; underneath, :class:`ReferenceSim` keeps the
stacked ``(A, …)`` state and :func:`fleetbid.core.observation.observe` computes the stacked
``(A, K, F)`` features that this adapter splits by agent.
"""

from __future__ import annotations

import secrets
from pathlib import Path
from typing import Any, ClassVar

import gymnasium
import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from pettingzoo import ParallelEnv

from fleetbid.core.auction import MAX_LEVEL, NUM_LEVELS
from fleetbid.core.observation import FEATURES, NUM_FEATURES, SLACK_CLIP, observe
from fleetbid.sim.generator import generate, load_scenario, scenario_config
from fleetbid.sim.metrics import reference_metrics
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import EnvConfig, Instance
from fleetbid.sim.viewer import FleetViewer

AgentObs = dict[str, npt.NDArray[Any]]
Action = npt.NDArray[np.int64]

ENV_NAME = "fleetbid_v0"


def agent_name(j: int) -> str:
    """PettingZoo name of agent ``j``: ``robot_j``."""
    return f"robot_{j}"


class MaskedMultiDiscrete(spaces.MultiDiscrete):
    """``MultiDiscrete([11] * K)`` whose ``sample`` also takes the ``(K, 11)`` action-mask array.

    Gymnasium's ``MultiDiscrete.sample`` wants a tuple with one mask per dimension; the
    observation carries the mask as one ``(K, 11)`` int8 array (what a learner stacks), so
    this subclass splits the array into rows. Everything else is plain ``MultiDiscrete``.
    """

    def sample(
        self,
        mask: tuple[npt.NDArray[np.int8], ...] | npt.NDArray[np.int8] | None = None,
        probability: tuple[npt.NDArray[np.int8], ...] | None = None,
    ) -> npt.NDArray[Any]:
        if isinstance(mask, np.ndarray):
            mask = tuple(np.asarray(mask, dtype=np.int8))
        return super().sample(mask=mask, probability=probability)


def _feature_bounds(num_slots: int) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    low = np.zeros(NUM_FEATURES, dtype=np.float32)
    high = np.ones(NUM_FEATURES, dtype=np.float32)
    slack = FEATURES.index("task_slack")
    low[slack], high[slack] = SLACK_CLIP
    return np.tile(low, (num_slots, 1)), np.tile(high, (num_slots, 1))


class FleetParallelEnv(ParallelEnv[str, AgentObs, Action]):
    """Look-ahead auction dispatching of transport tasks to a robot fleet (SPEC §2–§3, §6).

    **Description.** ``A`` robots on a ``W × H`` grid serve ``M`` transport tasks that
    arrive over time. Every step is one auction round: each eligible robot bids a level
    ``0 … 10`` on each of the first ``K`` tasks of the global queue, keeps only its highest
    bid, and each task goes to its highest bidder; then robots move one cell toward their
    current task (x first, then y)::

        global queue  [T3 T4 T5 T6 ...]      robot_0 ──bids──▶ slot 0..K-1
                       └─ K slots ─┘         robot_1 ──bids──▶ slot 0..K-1
                                               ...      award ▶ individual queues (≤ N)

    **Actions.** Per agent ``MultiDiscrete([11] * K)``: one bid level per look-ahead slot
    (0 = no bid, 10 = 1.0). Bids on slots the agent cannot bid on (not eligible, empty slot,
    ability too low) count as 0. A missing agent in ``actions`` bids 0 everywhere.

    **Observations.** Per agent a ``Dict``:

    - ``"observation"``: ``Box(K, NUM_FEATURES)`` float32, row ``j`` of
      :func:`fleetbid.core.observation.observe` (features in
      :data:`fleetbid.core.observation.FEATURES`; ``task_slack`` lies in ``[-1, 4]``, the
      rest in ``[0, 1]``);
    - ``"action_mask"``: ``MultiBinary((K, 11))`` int8; row ``k`` allows all 11 levels when
      the agent may bid on slot ``k`` and only level 0 otherwise. ``action_space.sample``
      accepts this array directly as its ``mask``.

    **Rewards.** Each agent's rewards of the step (SPEC §3): −1 per move, +100 for a
    completed task, −60 more if it is late, and +50 to every agent whenever any task
    completes.

    **Episode end.** ``terminations`` are all ``True`` once all ``M`` tasks are complete;
    ``truncations`` are all ``True`` at ``max_steps`` otherwise. Then ``agents`` is empty and
    every agent's info carries ``"metrics"``, the SPEC §4 metrics of the episode. Each
    info also has ``t``, ``eligible`` (for the coming round), ``held``, ``queue`` (its
    individual queue length), ``won_slot`` (slot won this step, or −1) and
    ``global_queue``; reset infos add ``seed`` and ``episode``.

    **Arguments.**

    - ``config``: an :class:`EnvConfig` (default: the report's ``4A20T_K5_N0``);
    - ``scenario``: a fixed :class:`Instance` used in every episode instead of the generator;
      its grid, agents and tasks override the config's sizes, while ``lookahead``, ``queue``
      and ``max_steps`` still come from ``config``;
    - ``seed``: the seed for a ``reset()`` without one before any seeded reset (default:
      fresh OS entropy, reported in the reset infos);
    - ``task_episode``: if given, every episode keeps this episode's task set and only draws
      fresh initial positions (the report preset, SPEC §6);
    - ``render_mode``: ``None`` or ``"rgb_array"`` (a ``(500, 500, 3)`` uint8 frame of
      :mod:`fleetbid.sim.viewer`).

    ``reset(seed=s, options={"episode": e})`` plays episode ``e`` of seed ``s`` (common random
    numbers, SPEC §4); ``reset(seed=s)`` is episode 0, and a ``reset()`` without a seed plays
    the next episode of the current seed. ``options={"task_episode": e}`` overrides
    ``task_episode`` for one reset; other option keys are ignored. With a ``scenario`` the
    seed only seeds the spaces.

    Example::

        >>> env = FleetParallelEnv(EnvConfig(num_agents=2, num_tasks=3, lookahead=2))
        >>> obs, infos = env.reset(seed=0, options={"episode": 1})
        >>> obs["robot_0"]["observation"].shape, obs["robot_0"]["action_mask"].shape
        ((2, 15), (2, 11))
        >>> while env.agents:
        ...     actions = {a: env.action_space(a).sample(obs[a]["action_mask"]) for a in env.agents}
        ...     obs, rewards, terms, truncs, infos = env.step(actions)
        >>> sorted(infos["robot_0"]["metrics"])[:3]
        ['completed', 'delay_mean', 'delay_sum']
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": ENV_NAME,
        "render_modes": ["rgb_array"],
        "render_fps": 4,
    }

    def __init__(
        self,
        config: EnvConfig | None = None,
        scenario: Instance | None = None,
        *,
        seed: int | None = None,
        task_episode: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        cfg = config if config is not None else EnvConfig()
        if scenario is not None:
            cfg = scenario_config(scenario, cfg.lookahead, cfg.queue, cfg.max_steps)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: expected one of {self.metadata['render_modes']} or None, "
                f"got {render_mode!r}"
            )
        self.config = cfg
        self.scenario = scenario
        self.render_mode = render_mode
        self.task_episode = task_episode
        self.max_steps = cfg.horizon
        self.possible_agents: list[str] = [agent_name(j) for j in range(cfg.num_agents)]
        self.agents: list[str] = []

        k = cfg.lookahead
        low, high = _feature_bounds(k)
        # One space object per agent, so that seeding one agent's space does not seed another's.
        self.observation_spaces: dict[str, gymnasium.spaces.Space[Any]] = {
            a: spaces.Dict(
                {
                    "observation": spaces.Box(low=low, high=high, dtype=np.float32),
                    "action_mask": spaces.MultiBinary([k, NUM_LEVELS]),
                }
            )
            for a in self.possible_agents
        }
        self.action_spaces: dict[str, gymnasium.spaces.Space[Any]] = {
            a: MaskedMultiDiscrete([NUM_LEVELS] * k, dtype=np.int64) for a in self.possible_agents
        }

        self._default_seed = seed
        self._seed: int | None = None
        self._episode = -1
        self._sim: ReferenceSim | None = None
        self._viewer: FleetViewer | None = None

    # ------------------------------------------------------------------ PettingZoo API

    def observation_space(self, agent: str) -> gymnasium.spaces.Space[Any]:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Space[Any]:
        return self.action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, AgentObs], dict[str, dict[str, Any]]]:
        options = options or {}
        if seed is not None:
            self._seed = int(seed)
            episode = int(options.get("episode", 0))
            self._seed_spaces(self._seed)
        else:
            if self._seed is None:
                self._seed = (
                    self._default_seed if self._default_seed is not None else secrets.randbits(31)
                )
                self._seed_spaces(self._seed)
            episode = int(options.get("episode", self._episode + 1))
        self._episode = episode
        task_episode = options.get("task_episode", self.task_episode)

        if self.scenario is not None:
            inst = self.scenario
        else:
            inst = generate(
                self.config,
                self._seed,
                episode,
                task_episode=None if task_episode is None else int(task_episode),
            )
        self._sim = ReferenceSim(inst, self.config.lookahead, self.config.queue, self.max_steps)
        self.agents = list(self.possible_agents)
        obs = self._observations()
        infos = self._infos()
        for info in infos.values():
            info["seed"] = self._seed
            info["episode"] = episode
        return obs, infos

    def step(
        self, actions: dict[str, Action]
    ) -> tuple[
        dict[str, AgentObs],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        sim = self.sim
        if not self.agents:
            raise RuntimeError("episode is over; call reset()")
        bids = self._stack_actions(actions)
        reward = sim.step(bids)
        names = self.possible_agents
        obs = self._observations()
        rewards = {a: float(reward[j]) for j, a in enumerate(names)}
        terminations = dict.fromkeys(names, sim.terminated)
        truncations = dict.fromkeys(names, sim.truncated)
        infos = self._infos()
        if sim.done:
            metrics = reference_metrics(sim)
            for info in infos.values():
                info["metrics"] = dict(metrics)
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def render(self) -> npt.NDArray[np.uint8] | None:
        if self.render_mode is None:
            gymnasium.logger.warn(
                "You are calling render without a render_mode; use render_mode='rgb_array'."
            )
            return None
        if self._viewer is None:
            self._viewer = FleetViewer(self.sim.inst)
        return self._viewer.draw(self.sim)

    def close(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None

    def state(self) -> npt.NDArray[np.float32]:
        """The global state: every agent's observation stacked, ``(A, K, NUM_FEATURES)``."""
        return observe(self.sim.view())

    # ------------------------------------------------------------------ helpers

    @property
    def sim(self) -> ReferenceSim:
        """The underlying reference episode (after ``reset``)."""
        if self._sim is None:
            raise RuntimeError("call reset() before using the environment")
        return self._sim

    @property
    def episode_seed(self) -> int | None:
        """The seed of the current episode (``None`` before the first reset)."""
        return self._seed

    @property
    def episode(self) -> int:
        """The episode index of the current episode (−1 before the first reset)."""
        return self._episode

    def _seed_spaces(self, seed: int) -> None:
        for j, a in enumerate(self.possible_agents):
            action_seed, obs_seed = np.random.SeedSequence([seed, j]).generate_state(2)
            self.action_spaces[a].seed(int(action_seed))
            self.observation_spaces[a].seed(int(obs_seed))

    def _stack_actions(self, actions: dict[str, Action]) -> npt.NDArray[np.int64]:
        k = self.config.lookahead
        bids = np.zeros((len(self.possible_agents), k), dtype=np.int64)
        for j, a in enumerate(self.possible_agents):
            if a not in actions:
                continue
            row = np.asarray(actions[a])
            if row.shape != (k,):
                raise ValueError(f"actions[{a!r}]: expected {k} bid levels, got shape {row.shape}")
            if row.size and (row.min() < 0 or row.max() > MAX_LEVEL):
                raise ValueError(f"actions[{a!r}]: levels must lie in 0..{MAX_LEVEL}, got {row}")
            bids[j] = row
        unknown = set(actions) - set(self.possible_agents)
        if unknown:
            raise ValueError(f"actions: unknown agents {sorted(unknown)}")
        return bids

    def _observations(self) -> dict[str, AgentObs]:
        view = self.sim.view()
        features = observe(view)  # (A, K, F)
        masks = np.zeros((view.num_agents, view.num_slots, NUM_LEVELS), dtype=np.int8)
        masks[:, :, 0] = 1
        masks[view.biddable()] = 1  # all levels on biddable (agent, slot) pairs
        return {
            a: {"observation": features[j], "action_mask": masks[j]}
            for j, a in enumerate(self.possible_agents)
        }

    def _infos(self) -> dict[str, dict[str, Any]]:
        sim = self.sim
        slot_of = {int(w): s for s, w in enumerate(sim.last_winners) if w >= 0}
        return {
            a: {
                "t": sim.t,
                "eligible": sim.eligible(j),
                "held": sim.agents[j].held(),
                "queue": len(sim.agents[j].queue),
                "won_slot": slot_of.get(j, -1),
                "global_queue": len(sim.queue),
            }
            for j, a in enumerate(self.possible_agents)
        }


def make_env(
    config: EnvConfig | None = None,
    *,
    scenario: Instance | str | Path | None = None,
    seed: int | None = None,
    task_episode: int | None = None,
    render_mode: str | None = None,
    **overrides: Any,
) -> FleetParallelEnv:
    """A :class:`FleetParallelEnv`; ``overrides`` change config fields (``num_agents=10``, …).

    ``scenario`` may be an :class:`Instance` or the path of a scenario JSON file (SPEC §2).

    >>> env = make_env(num_agents=3, num_tasks=5, lookahead=2)
    >>> env.possible_agents
    ['robot_0', 'robot_1', 'robot_2']
    """
    cfg = config if config is not None else EnvConfig()
    if overrides:
        cfg = cfg.with_(**overrides)
    inst = load_scenario(scenario) if isinstance(scenario, str | Path) else scenario
    return FleetParallelEnv(
        cfg, inst, seed=seed, task_episode=task_episode, render_mode=render_mode
    )
