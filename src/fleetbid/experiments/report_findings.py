"""The report's findings (§4.3–4.5), each checked on this sweep's reward curves by the rule it
states."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fleetbid.experiments.report_data import FloatArray, RunData, seed_band, smoothed
from fleetbid.experiments.report_tables import RewardProgress, num, progress


@dataclass(frozen=True)
class Finding:
    """One statement of the report's results section, checked on this sweep's training curves."""

    key: str
    claim: str
    rule: str
    verdict: str  # "reproduces", "partly", "does not reproduce" or "not in this grid"
    numbers: list[str]


#: A gain (or a loss) counts only beyond this share of the initial value's magnitude, and beyond
#: the 95% half width over seeds where there are two or more: a flat curve neither improves
#: nor collapses.
GAIN_MARGIN = 0.01
#: Two Table 11 increases differ only when they lie this many percentage points apart.
INCREASE_MARGIN_PCT = 100.0 * GAIN_MARGIN
_MARGIN_RULE = "1% of |initial| and the 95% seed half width"


def _curve(run: RunData, alpha: float) -> tuple[FloatArray, FloatArray]:
    """The seed-mean of the per-seed reward EMAs (the curve the figures draw) and its 95% half
    width (NaN with one seed)."""
    return seed_band(smoothed(run, "reward", alpha))


def _margin(init: float, half: float) -> float:
    """How far a value must lie from ``init`` to differ from it beyond noise (see GAIN_MARGIN)."""
    return max(GAIN_MARGIN * abs(init), half if np.isfinite(half) else 0.0)


def _count_verdict(hits: int, total: int) -> str:
    if total == 0:
        return "not in this grid"
    if hits == total:
        return "reproduces"
    return "partly" if hits else "does not reproduce"


def findings(runs: Sequence[RunData], alpha: float) -> list[Finding]:
    """The six findings of report §4.3–4.5, each by the rule it states (on the reward curves)."""

    def pick(**want: int) -> list[RunData]:
        return [r for r in runs if all(getattr(r, k) == v for k, v in want.items())]

    def by_scenario(**want: int) -> dict[tuple[int, int], list[RunData]]:
        out: dict[tuple[int, int], list[RunData]] = {}
        for r in pick(**want):
            out.setdefault((r.agents, r.tasks), []).append(r)
        return dict(sorted(out.items()))

    def finals(rs: Sequence[RunData], key: str) -> dict[int, RewardProgress]:
        return {getattr(r, key): progress(r, alpha) for r in sorted(rs, key=lambda r: r.run)}

    def fmt(ps: dict[int, RewardProgress], key: str, field: str = "final") -> str:
        if field == "final":
            return ", ".join(f"{key}{v} {num(p.final)}" for v, p in sorted(ps.items()))
        return ", ".join(f"{key}{v} {num(p.increase_pct, 3)}%" for v, p in sorted(ps.items()))

    out = []
    # 1. K5 best for 4A20T_N0
    base = finals(pick(agents=4, tasks=20, queue=0), "lookahead")
    verdict = "not in this grid"
    if 5 in base and len(base) >= 2:
        best = max(base, key=lambda k: base[k].final)
        verdict = "reproduces" if best == 5 else "does not reproduce"
    out.append(
        Finding(
            "k5_best",
            "K5 performs best on 4A20T_N0",
            "K5 has the highest final reward among the K of 4A20T_N0",
            verdict,
            [f"4A20T_N0 final reward: {fmt(base, 'K')}"] if base else [],
        )
    )
    # 2. K1 peaks then deteriorates
    hits, nums = 0, []
    k1 = pick(lookahead=1, queue=0)
    for r in sorted(k1, key=lambda r: (r.tasks, r.agents)):
        c, half = _curve(r, alpha)
        i = int(np.nanargmax(c))
        init, peak, fin = float(c[0]), float(c[i]), float(c[-1])
        gain, margin = peak - init, _margin(init, float(half[i]))
        ok = i < 0.9 * (c.size - 1) and gain > margin and (peak - fin) >= 0.25 * gain
        hits += ok
        nums.append(
            f"{r.agents}A{r.tasks}T_K1_N0: initial {num(init)}, peak {num(peak)} at episode "
            f"{int(r.episodes[i])} of {c.size}, final {num(fin)}, gain {num(gain)} "
            f"(margin {num(margin)})" + (" ✓" if ok else "")
        )
    out.append(
        Finding(
            "k1_peaks",
            "K1 improves fastest, peaks and then deteriorates",
            "the seed-mean EMA peaks before the last 10% of episodes, the gain (peak − initial) "
            f"exceeds the larger of {_MARGIN_RULE} at the peak, and the final value has lost "
            "at least a quarter of that gain",
            _count_verdict(hits, len(k1)),
            nums,
        )
    )
    # 3. K20 grows least; 6. the number of agents does not change the picture
    hits = total = 0
    nums = []
    extremes: dict[int, list[tuple[int, int, int]]] = {}
    for (a, m), rs in by_scenario(queue=0).items():
        ps = finals(rs, "lookahead")
        if len(ps) < 2:
            continue
        least = min(ps, key=lambda k: ps[k].increase_pct)
        most = max(ps, key=lambda k: ps[k].final)
        extremes.setdefault(m, []).append((a, least, most))
        # the least growth only where it lies clearly below every other K's (not a tie of flat
        # curves), and only where some K grows beyond noise at all
        distinct = (
            all(
                ps[k].increase_pct - ps[least].increase_pct > INCREASE_MARGIN_PCT
                for k in ps
                if k != least
            )
            and max(ps[k].increase_pct for k in ps) > INCREASE_MARGIN_PCT
        )
        if 20 in ps:
            total += 1
            hits += least == 20 and distinct
        nums.append(
            f"{a}A{m}T_N0 increase: {fmt(ps, 'K', 'increase')} (least: K{least}"
            + ("" if distinct else ", within the margin")
            + ")"
        )
    out.append(
        Finding(
            "k20_least",
            "K20 shows the smallest growth of the reward",
            "K20 has the smallest Table 11 increase among the K of each {A}A{M}T_N0, more than "
            f"{INCREASE_MARGIN_PCT:g} percentage point below every other K's, and some K "
            f"increases by more than {INCREASE_MARGIN_PCT:g}%",
            _count_verdict(hits, total),
            nums,
        )
    )
    # 4. N0 beats longer queues; 5. N4 collapses
    hits = total = 0
    nums, n4_hits, n4_total, n4_nums = [], 0, 0, []
    for (a, m), rs in by_scenario(lookahead=5).items():
        ps = finals(rs, "queue")
        if 0 in ps and len(ps) >= 2:
            total += 1
            hits += max(ps, key=lambda n: ps[n].final) == 0
            nums.append(f"{a}A{m}T_K5 final reward: {fmt(ps, 'N')}")
        for r in rs:
            if r.queue == 4:
                c, half = _curve(r, alpha)
                i = int(np.nanargmax(c))
                init = float(c[0])
                ok = float(c[i]) - init > _margin(init, float(half[i])) and init - float(
                    c[-1]
                ) > _margin(init, float(half[-1]))
                n4_total += 1
                n4_hits += ok
                n4_nums.append(
                    f"{a}A{m}T_K5_N4: initial {num(float(c[0]))}, peak {num(float(c[i]))} at "
                    f"episode {int(r.episodes[i])}, final {num(float(c[-1]))}"
                    + (" ✓" if ok else "")
                )
    out.append(
        Finding(
            "n0_best",
            "N0 beats longer individual queues",
            "N0 has the highest final reward among the N of each {A}A{M}T_K5",
            _count_verdict(hits, total),
            nums,
        )
    )
    out.append(
        Finding(
            "n4_collapses",
            "N4 rises, then collapses below its initial reward",
            "the seed-mean EMA of {A}A{M}T_K5_N4 rises above its initial value and ends below "
            f"it, each by more than the larger of {_MARGIN_RULE}",
            _count_verdict(n4_hits, n4_total),
            n4_nums,
        )
    )
    nums = []
    same = 0
    for m, rows in sorted(extremes.items()):
        leasts = {least for _a, least, _most in rows}
        bests = {most for _a, _least, most in rows}
        same += (len(leasts) == 1) + (len(bests) == 1)
        nums.append(
            f"{m} tasks, N0: "
            + "; ".join(f"{a}A best K{most}, least growth K{least}" for a, least, most in rows)
        )
    multi = [m for m, rows in extremes.items() if len(rows) >= 2]
    verdict = "not in this grid"
    if multi:
        verdict = _count_verdict(same, 2 * len(extremes))
    out.append(
        Finding(
            "agents_same",
            "The number of agents does not change the picture",
            "for every agent count the same K has the highest final reward and the same K the "
            "smallest increase (N0); partly: one of the two holds",
            verdict,
            nums,
        )
    )
    return out


def findings_markdown(items: Sequence[Finding], alpha: float, seeds: Sequence[int]) -> str:
    out = [
        "# The report's findings on this sweep",
        "",
        f"Training curves of the reward, EMA α = {alpha:g}, seeds {', '.join(map(str, seeds))}; "
        "final and increase as in Table 11.",
        "",
    ]
    for f in items:
        out += [f"## {f.claim}: **{f.verdict}**", "", f"Rule: {f.rule}.", ""]
        out += [f"- {n}" for n in f.numbers] or ["- (no run of this grid applies)"]
        out.append("")
    return "\n".join(out)
