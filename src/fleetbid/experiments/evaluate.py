"""Side-by-side evaluation of dispatchers on common random numbers (SPEC §4, §5, §8).

Episode ``e`` of seed ``s`` is the same instance for every dispatcher; a dispatcher's own
randomness (only ``random`` has any) comes from the separate stream ``(s, e, 3)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from fleetbid.contracts.errors import ConfigError
from fleetbid.core.dispatchers import DISPATCHERS, get_dispatcher
from fleetbid.sim.generator import generate, scenario_config, traffic_seed
from fleetbid.sim.metrics import METRICS, reference_metrics, summarize
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import EnvConfig, Instance

DISPATCH_STREAM = 3

#: Dispatchers that need something more than a name (the learned bidder needs a policy file).
LEARNED_DISPATCHERS = ("dqn",)


@dataclass(frozen=True)
class EvalSetup:
    """What to evaluate on: a generated family (config) or one fixed scenario."""

    config: EnvConfig
    episodes: int
    seed: int
    scenario: Instance | None = None

    @property
    def name(self) -> str:
        return self.scenario.name if self.scenario is not None else self.config.run_name

    def instance(self, episode: int) -> Instance:
        if self.scenario is not None:
            return self.scenario
        return generate(self.config, self.seed, episode)


def make_setup(
    config: EnvConfig, episodes: int, seed: int, scenario: Instance | None = None
) -> EvalSetup:
    """Validate and build an :class:`EvalSetup`; for a scenario, sizes come from the file."""
    if episodes < 1:
        raise ConfigError("episodes", f"must be >= 1, got {episodes}")
    if scenario is not None:
        traffic = config.traffic
        config = scenario_config(scenario, config.lookahead, config.queue, config.max_steps)
        if traffic:
            if scenario.floor is None:
                raise ConfigError(
                    "traffic", "needs a layout scenario (a grid scenario places robots on cells)"
                )
            config = config.with_(traffic=True)
    return EvalSetup(config=config, episodes=episodes, seed=seed, scenario=scenario)


def parse_dispatchers(text: str, policy: Any = None) -> list[str]:
    """``"a,b"`` → ``["a", "b"]``; unknown or duplicate names raise ``ConfigError``.

    ``dqn`` is known when a loaded ``policy`` (:func:`fleetbid.core.policy.load_policy`) is given.
    """
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise ConfigError("--dispatcher", "expected one name or a comma-separated list")
    known = sorted(DISPATCHERS)
    for n in names:
        if n in LEARNED_DISPATCHERS:
            if policy is None:
                raise ConfigError(
                    "--dispatcher",
                    f"{n!r} needs a trained policy: --policy DIR (a fleetbid train folder)",
                )
            continue
        if n not in DISPATCHERS:
            raise ConfigError(
                "--dispatcher", f"unknown dispatcher {n!r} (known: {', '.join(known)})"
            )
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ConfigError("--dispatcher", f"listed twice: {', '.join(sorted(dup))}")
    return names


def run_episode(
    inst: Instance,
    config: EnvConfig,
    dispatcher: str,
    seed: int,
    episode: int,
    policy: Any = None,
) -> ReferenceSim:
    """One episode of ``dispatcher`` on ``inst`` (``dqn``: the loaded ``policy``, ε = 0)."""
    bidder = policy if dispatcher in LEARNED_DISPATCHERS else get_dispatcher(dispatcher)
    rng = np.random.default_rng([seed, episode, DISPATCH_STREAM])
    sim = ReferenceSim(
        inst,
        config.lookahead,
        config.queue,
        config.horizon,
        traffic=config.traffic,
        traffic_seed=traffic_seed(seed, episode),
    )
    sim.run(lambda view: bidder(view, rng))
    return sim


@dataclass
class DispatcherResult:
    dispatcher: str
    per_episode: list[dict[str, float]] = field(default_factory=list)

    @property
    def summary(self) -> dict[str, dict[str, float]]:
        return summarize(self.per_episode)


def evaluate(
    setup: EvalSetup,
    dispatchers: Sequence[str],
    on_episode: Callable[[str, int], None] | None = None,
    policy: Any = None,
) -> list[DispatcherResult]:
    """Run every dispatcher on episodes ``0 … E-1`` of ``setup`` (common random numbers)."""
    results = []
    for name in dispatchers:
        res = DispatcherResult(name)
        for e in range(setup.episodes):
            sim = run_episode(setup.instance(e), setup.config, name, setup.seed, e, policy)
            res.per_episode.append(reference_metrics(sim))
            if on_episode is not None:
                on_episode(name, e)
        results.append(res)
    return results


def _clean(x: Any) -> Any:
    """JSON-ready: NaN/inf → None, NumPy scalars → Python."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def config_dict(setup: EvalSetup) -> dict[str, Any]:
    cfg = asdict(setup.config)
    if not cfg["traffic"]:  # runs without traffic store the configuration they always stored
        del cfg["traffic"]
    cfg["max_steps"] = setup.config.horizon
    cfg["initial_tasks"] = setup.config.n_initial
    cfg["arrival_rate"] = setup.config.rate
    if setup.scenario is not None:
        cfg["scenario_file"] = setup.scenario.name
    return cfg


def result_json(setup: EvalSetup, res: DispatcherResult) -> dict[str, Any]:
    """The SPEC §8 object for one dispatcher."""
    summary = res.summary
    return _clean(
        {
            "scenario": setup.name,
            "dispatcher": res.dispatcher,
            "episodes": setup.episodes,
            "seed": setup.seed,
            "metrics": {k: v["mean"] for k, v in summary.items()},  # §4, and §10's with traffic
            "ci95": {k: v["ci95"] for k, v in summary.items()},
            "per_episode": res.per_episode,
            "config": config_dict(setup),
        }
    )


def results_json(
    setup: EvalSetup, results: Sequence[DispatcherResult], offline: dict[str, Any] | None = None
) -> dict[str, Any]:
    """One dispatcher: its §8 object; several: ``{"scenario": …, "results": […]}``."""
    if len(results) == 1:
        out = result_json(setup, results[0])
    else:
        out = {
            "scenario": setup.name,
            "episodes": setup.episodes,
            "seed": setup.seed,
            "results": [result_json(setup, r) for r in results],
        }
    if offline is not None:
        out["offline"] = _clean(offline)
    return out


def offline_comparison(
    setup: EvalSetup,
    results: Sequence[DispatcherResult],
    episodes: int,
    time_limit_s: float,
    on_episode: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """The offline reference (solver upper bound, provable lower bound) on episodes ``0 … B-1``,
    next to each dispatcher's figures on the same episodes."""
    from fleetbid.experiments.bound import lower_bound, solve_offline

    n = min(episodes, setup.episodes)
    upper: list[dict[str, float]] = []
    lower: list[dict[str, float]] = []
    for e in range(n):
        inst = setup.instance(e)
        sol = solve_offline(inst, time_limit_s=time_limit_s)
        lb = lower_bound(inst)
        upper.append({**sol.metrics, "travel": float(sol.travel), "lateness_sum": sol.lateness_sum})
        lower.append(
            {
                "travel": float(lb.travel_lb),
                "norm_distance": float(lb.norm_distance_lb),
                "lateness_sum": float(lb.lateness_lb),
            }
        )
        if on_episode is not None:
            on_episode(e)

    def mean_of(rows: Sequence[dict[str, float]], key: str) -> float:
        vals = [r[key] for r in rows if r.get(key) is not None and math.isfinite(r[key])]
        return float(np.mean(vals)) if vals else math.nan

    same = {r.dispatcher: {k: mean_of(r.per_episode[:n], k) for k in METRICS} for r in results}
    return {
        "episodes": n,
        "time_limit_s": time_limit_s,
        "upper": {k: mean_of(upper, k) for k in (*METRICS, "travel", "lateness_sum")},
        "lower": {k: mean_of(lower, k) for k in ("travel", "norm_distance", "lateness_sum")},
        "dispatchers_same_episodes": same,
    }
