"""The configuration of a training run: :class:`DQNConfig`, its presets and their parsing.

Imports neither JAX nor the networks (the network spec is built on demand), so the command line
can read the fields' help texts without starting JAX.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fleetbid.contracts.errors import ConfigError
from fleetbid.contracts.runs import CHECKPOINT as CHECKPOINT  # re-exported: the run folder's
from fleetbid.contracts.runs import CONFIG as CONFIG
from fleetbid.contracts.runs import SUMMARY as SUMMARY
from fleetbid.core import policy as core_policy
from fleetbid.sim.types import EnvConfig

if TYPE_CHECKING:
    from fleetbid.learn import networks as nets


def _opt(default: Any, help: str) -> Any:
    return dataclasses.field(default=default, metadata={"help": help})


@dataclasses.dataclass(frozen=True)
class DQNConfig:
    """Everything that fixes a training run. Defaults are ``--preset report`` on 4A20T_K5_N0."""

    preset: str = _opt("report", "report (SPEC §6, faithful) or fleetbid (improved).")
    # the environment (SPEC §2)
    agents: int = _opt(4, "Number of robots A.")
    tasks: int = _opt(20, "Tasks per episode M.")
    lookahead: int = _opt(5, "Look-ahead K.")
    queue: int = _opt(0, "Individual queue length N.")
    width: int = _opt(10, "Grid width W.")
    height: int = _opt(10, "Grid height H.")
    layout: str | None = _opt(
        None, "Floor layout (SPEC §10): grid:WxH, a shipped name or a file; default the W x H grid."
    )
    load: float = _opt(0.8, "Offered load (arrivals λ = load·A/s̄).")
    # the run
    episodes: int = _opt(
        1000, "Episodes (default: the preset's; report: 1000 for 20 tasks, 50 for 1000)."
    )
    seeds: tuple[int, ...] = _opt((0,), "Independent seeds, trained side by side (vmap).")
    same_task_set: bool = _opt(
        True, "Same task set every episode, fresh initial positions (report §3.2.1)."
    )
    num_envs: int = _opt(1, "Episodes run side by side per seed; one update step serves all.")
    # the network
    network: str = _opt("mlp", "mlp (default) or cnn (the report's CNN).")
    hidden: tuple[int, ...] = _opt((64, 64), "MLP hidden widths.")
    channels: tuple[int, int] = _opt((16, 32), "CNN channels of the two Conv2D layers.")
    dropout: float = _opt(0.2, "CNN dropout rate after each pooling (training only).")
    observation: str = _opt(
        "features", "features (SPEC §6), features+context or features+context+match."
    )
    decoding: str = _opt(
        "slot", "slot: argmax level per (agent, slot), as the report; joint: best (slot, level)."
    )
    # learning
    gamma: float = _opt(0.99, "Discount per step γ.")
    learning_rate: float = _opt(1e-3, "Adam learning rate.")
    adam_b1: float = _opt(0.9, "Adam β1.")
    adam_b2: float = _opt(0.999, "Adam β2.")
    adam_eps: float = _opt(1e-7, "Adam ε.")
    max_grad_norm: float = _opt(0.0, "Clip gradients to this global norm (0 = off).")
    buffer_size: int = _opt(1000, "Replay memory: the last this many transitions.")
    batch_size: int = _opt(64, "Minibatch size of a gradient step.")
    learning_starts: int = _opt(1000, "Transitions in memory before the first gradient step.")
    updates_per_step: int = _opt(1, "Gradient steps per environment step.")
    target_update_episodes: int = _opt(5, "Copy the target network every this many episodes.")
    target_update_steps: int = _opt(0, "…or every this many gradient steps (0 = off).")
    eps_start: float = _opt(1.0, "ε of the first episode.")
    eps_end: float = _opt(0.01, "Final ε.")
    eps_decay_fraction: float = _opt(
        0.8, "ε decays exponentially, once per episode, to eps_end at this fraction of episodes."
    )
    double_dqn: bool = _opt(False, "Double DQN target (online argmax, target value).")
    loss: str = _opt("mse", "mse (report) or huber.")
    reward_scale: float = _opt(1.0, "Rewards are multiplied by this before learning.")
    reward_mode: str = _opt(
        "agent",
        "agent: each agent's own SPEC §3 reward (report); team: the team's mean step reward; "
        "own: the agent's reward without the +50 for other agents' completions.",
    )
    wait_penalty: float = _opt(
        0.0, "Learning-only cost per step an agent leaves biddable tasks without a bid."
    )
    regret_penalty: float = _opt(
        0.0,
        "Learning-only cost per cell a winner is farther from the task than the best-placed "
        "agent (an eligible one, or a busy one plus busy_offset).",
    )
    busy_offset: float = _opt(4.0, "Steps a busy agent is assumed to need before it is free.")
    match_penalty: float = _opt(
        0.0,
        "Learning-only cost per round an agent's decision (a task or no bid) differs from what "
        "the busy-aware matching of the round gives it (a prior the learner may overrule).",
    )
    wait_rule: str = _opt(
        "any",
        "When wait_penalty applies: any (whenever the agent could bid) or matched (only when the "
        "busy-aware matching of the round gives the agent a task).",
    )
    bid_cost: float = _opt(
        0.0, "Learning-only price per bid level a winner pays (a first-price auction)."
    )
    # bookkeeping
    chunk: int = _opt(10, "Episodes per compiled call (progress, logs, checkpoints between).")
    checkpoint_every: int = _opt(1, "Write the checkpoint every this many chunks.")
    val_episodes: int = _opt(32, "Greedy validation episodes per seed at the end (0 = off).")
    val_seed: int = _opt(10_000, "Seed of the validation episodes (not an evaluation seed).")

    def __post_init__(self) -> None:
        checks: list[tuple[str, bool, str]] = [
            (
                "preset",
                self.preset in PRESETS,
                f"unknown preset {self.preset!r} (known: report, fleetbid)",
            ),
            ("agents", 1 <= self.agents <= 100, f"A must lie in 1..100, got {self.agents}"),
            ("tasks", 1 <= self.tasks <= 5000, f"M must lie in 1..5000, got {self.tasks}"),
            ("lookahead", 1 <= self.lookahead <= 50, f"K must lie in 1..50, got {self.lookahead}"),
            ("queue", 0 <= self.queue <= 10, f"N must lie in 0..10, got {self.queue}"),
            ("episodes", self.episodes >= 1, f"must be >= 1, got {self.episodes}"),
            ("seeds", len(self.seeds) >= 1, "give at least one seed"),
            ("seeds", len(set(self.seeds)) == len(self.seeds), "a seed is listed twice"),
            ("num_envs", self.num_envs >= 1, f"must be >= 1, got {self.num_envs}"),
            (
                "network",
                self.network in core_policy.ARCHITECTURES,
                f"unknown network {self.network!r} (known: mlp, cnn)",
            ),
            (
                "observation",
                self.observation in core_policy.OBSERVATIONS,
                f"unknown observation {self.observation!r}",
            ),
            ("hidden", len(self.hidden) >= 1 and min(self.hidden) >= 1, "needs widths >= 1"),
            ("channels", len(self.channels) == 2 and min(self.channels) >= 1, "needs two >= 1"),
            ("gamma", 0.0 <= self.gamma <= 1.0, f"must lie in [0, 1], got {self.gamma}"),
            ("learning_rate", self.learning_rate > 0, "must be > 0"),
            ("buffer_size", self.buffer_size >= self.batch_size, "must be >= batch_size"),
            ("batch_size", self.batch_size >= 1, "must be >= 1"),
            ("learning_starts", self.learning_starts >= 1, "must be >= 1"),
            ("updates_per_step", self.updates_per_step >= 1, "must be >= 1"),
            ("eps_start", 0.0 <= self.eps_start <= 1.0, "must lie in [0, 1]"),
            ("eps_end", 0.0 <= self.eps_end <= self.eps_start, "must lie in [0, eps_start]"),
            ("eps_decay_fraction", 0.0 < self.eps_decay_fraction <= 1.0, "must lie in (0, 1]"),
            ("loss", self.loss in ("mse", "huber"), f"unknown loss {self.loss!r} (mse, huber)"),
            (
                "wait_rule",
                self.wait_rule in ("any", "matched"),
                f"unknown wait_rule {self.wait_rule!r} (any, matched)",
            ),
            (
                "decoding",
                self.decoding in core_policy.DECODINGS,
                f"unknown decoding {self.decoding!r} (known: slot, joint)",
            ),
            ("chunk", self.chunk >= 1, "must be >= 1"),
            ("checkpoint_every", self.checkpoint_every >= 1, "must be >= 1"),
            ("val_episodes", self.val_episodes >= 0, "must be >= 0"),
        ]
        for name, ok, reason in checks:
            if not ok:
                raise ConfigError(name, reason)
        if self.network == "cnn" and (self.width < 4 or self.height < 4):
            raise ConfigError("network", "the CNN needs a grid of at least 4 x 4")
        env_cfg = self.env_config()  # grid, layout and load checks
        if self.network == "cnn" and env_cfg.layout is not None:
            raise ConfigError(
                "network",
                "the CNN reads the report's grid encoding: only on grid:WxH, "
                f"not on {env_cfg.layout} (use the mlp)",
            )

    def env_config(self) -> EnvConfig:
        from fleetbid.core.layout import LayoutError

        cfg = EnvConfig(
            width=self.width,
            height=self.height,
            num_agents=self.agents,
            num_tasks=self.tasks,
            lookahead=self.lookahead,
            queue=self.queue,
            load=self.load,
            layout=self.layout,
        )
        try:
            cfg.floor  # noqa: B018 - loads and checks the layout now
        except LayoutError as exc:
            raise ConfigError(f"layout: {exc.field}", exc.reason) from None
        return cfg

    def net_spec(self) -> nets.NetSpec:
        from fleetbid.learn import networks as nets

        return nets.NetSpec(
            architecture=self.network,
            observation=self.observation,
            lookahead=self.lookahead,
            grid=(self.width, self.height),
            hidden=tuple(self.hidden),
            channels=(int(self.channels[0]), int(self.channels[1])),
            dropout=self.dropout,
            decoding=self.decoding,
        )

    @property
    def run_name(self) -> str:
        return self.env_config().run_name

    def to_json(self) -> dict[str, Any]:
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> DQNConfig:
        names = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise ConfigError("config.json", f"unknown fields {', '.join(unknown)}")
        values: dict[str, Any] = {
            k: tuple(v) if isinstance(v, list) else v for k, v in data.items()
        }
        return cls(**values)


#: What each preset sets on top of the field defaults (which are the report's values).
PRESETS: dict[str, dict[str, Any]] = {
    "report": {},
    "fleetbid": {
        "observation": "features+context+match",
        "decoding": "joint",
        "reward_mode": "own",
        "gamma": 0.95,
        "match_penalty": 100.0,
        "same_task_set": False,
        "num_envs": 16,
        "hidden": (128, 128),
        "buffer_size": 50_000,
        "batch_size": 256,
        "learning_starts": 2_000,
        "target_update_episodes": 0,
        "target_update_steps": 500,
        "double_dqn": True,
        "loss": "huber",
        "reward_scale": 0.01,
        "max_grad_norm": 10.0,
        "learning_rate": 3e-4,
        "eps_start": 1.0,
        "eps_end": 0.02,
        "eps_decay_fraction": 0.5,
        "episodes": 300,
        "chunk": 10,
        "checkpoint_every": 5,
    },
}


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``["gamma=0.99", "hidden=128,128", "double_dqn=false"]`` → typed config values."""
    fields = {f.name: f for f in dataclasses.fields(DQNConfig)}
    out: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip().replace("-", "_")
        if not sep or name not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(
                "--set", f"expected FIELD=VALUE with a field of: {known}; got {item!r}"
            )
        default = getattr(DQNConfig(), name)
        try:
            if isinstance(default, bool):
                if text.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(text)
                value: Any = text.lower() in ("true", "1")
            elif isinstance(default, int):
                value = int(text)
            elif isinstance(default, float):
                value = float(text)
            elif isinstance(default, tuple):
                value = tuple(int(v) for v in text.split(",") if v.strip())
            else:
                value = text
        except ValueError:
            raise ConfigError(
                "--set", f"{name}: cannot read {text!r} as {type(default).__name__}"
            ) from None
        out[name] = value
    return out


def default_episodes(preset: str, tasks: int) -> int:
    """Report: 1000 episodes for 20-task runs, 50 for 1000-task runs (SPEC §6)."""
    if preset == "report":
        return 50 if tasks >= 1000 else 1000
    return int(PRESETS[preset].get("episodes", 1000))


def make_config(preset: str = "report", **overrides: Any) -> DQNConfig:
    """The preset's values with ``overrides`` (``None`` values are ignored)."""
    if preset not in PRESETS:
        raise ConfigError("--preset", f"unknown preset {preset!r} (known: {', '.join(PRESETS)})")
    values: dict[str, Any] = {"preset": preset, **PRESETS[preset]}
    values.update({k: v for k, v in overrides.items() if v is not None})
    if overrides.get("episodes") is None:
        values["episodes"] = default_episodes(preset, int(values.get("tasks", 20)))
    return DQNConfig(**values)


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"0,1,2"`` → ``(0, 1, 2)``; ``ConfigError`` names ``--seeds`` otherwise."""
    try:
        seeds = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ConfigError("--seeds", f"expected a comma list of integers, got {text!r}") from None
    if not seeds:
        raise ConfigError("--seeds", "give at least one seed")
    if any(s < 0 for s in seeds):
        raise ConfigError("--seeds", f"seeds must be >= 0, got {text!r}")
    return seeds


def mergeable_key(config: DQNConfig) -> str:
    """Runs with equal keys differ at most in N: :func:`fleetbid.learn.runner.run_group`
    trains them together."""
    data = config.to_json()
    data.pop("queue")
    return json.dumps(data, sort_keys=True)


def load_config(folder: Path, episodes: int | None = None) -> DQNConfig:
    """The configuration of the run in ``folder`` (for ``--resume``), with a new total."""
    path = folder / CONFIG
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError("--resume", f"{path} is missing (not a fleetbid train folder)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError("--resume", f"{path} cannot be read ({exc})") from None
    if not isinstance(data, dict):
        raise ConfigError("--resume", f"{path} is not a configuration object")
    if episodes is not None:
        data["episodes"] = episodes
    try:
        return DQNConfig.from_json(data)
    except TypeError as exc:
        raise ConfigError("--resume", f"{path}: {exc}") from None
