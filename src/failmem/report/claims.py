"""The paper's claims about the memory agent against a baseline, each marked held / not held / not decided.

A claim compares one number per seed (the same number for both agents, over the same env steps) between
the memory agent (``ours``) and a baseline. Its 95% interval of the difference of the two means over seeds
(Welch's t) decides the mark: **held** when the whole interval lies on the claimed side of 0, **not held**
when it lies on the other side, **not decided** when it contains 0 or a side has fewer than 2 seeds. A
claim with several parts is held when every part is, not held when any part is, and not decided otherwise.

The claims (the paper's section 5.1, gridworld):

- **C1**, learns faster (Figure 3a): the mean training success over the run (the area under the
  learning curve divided by its length), higher.
- **C3**, better test success by episode, with lower variance (Figure 3b): the mean success over test
  episodes 2..K on the held-out tasks (those after the first, the episodes a bank can help), higher;
  and the spread over seeds of the held-out Success, lower (the variance ratio and its 95% interval from
  the F distribution of the two seed counts).
- **C4**, fewer EndDiff and EndSame during training (Figures 3c, 3d): each mode's share of the held-out
  tasks averaged over the evaluations during training (up to the shortest compared run's end) and the
  final one, lower.

Per-seed inputs are each run's ``progress.csv`` rows, ``eval_during.csv`` rows and ``eval.json``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from failmem.eval.metrics import evaluations, f_quantile, t975

HELD, NOT_HELD, NOT_DECIDED = "held", "not held", "not decided"


@dataclass(frozen=True)
class Part:
    """One compared number of a claim: its per-seed values for ours and the baseline, and the mark."""

    claim: str
    part: str
    better: str  # "higher" or "lower"
    ours: tuple[float, ...]
    base: tuple[float, ...]
    diff: float  # mean(ours) - mean(base); for a variance part, the ratio var(ours) / var(base)
    lo: float
    hi: float
    mark: str
    kind: str = "difference"  # or "ratio": a variance part


def welch_interval(a, b) -> tuple[float, float, float]:
    """Difference of means ``mean(a) - mean(b)`` and its 95% Welch interval (needs 2 or more values each)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    d = float(a.mean() - b.mean())
    se2 = va + vb
    if se2 == 0.0:
        return d, d, d
    df = se2**2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    half = t975(df) * math.sqrt(se2)
    return d, d - half, d + half


def _mark(lo: float, hi: float, better: str) -> str:
    if lo > 0 or hi < 0:
        above = lo > 0
        return HELD if above == (better == "higher") else NOT_HELD
    return NOT_DECIDED


def mean_part(claim: str, part: str, better: str, ours, base) -> Part:
    """A part that compares means over seeds."""
    ours, base = tuple(float(x) for x in ours), tuple(float(x) for x in base)
    if len(ours) < 2 or len(base) < 2:
        d = (np.mean(ours) - np.mean(base)) if ours and base else float("nan")
        return Part(claim, part, better, ours, base, float(d), float("nan"), float("nan"), NOT_DECIDED)
    d, lo, hi = welch_interval(ours, base)
    return Part(claim, part, better, ours, base, d, lo, hi, _mark(lo, hi, better))


def variance_part(claim: str, part: str, ours, base) -> Part:
    """A part that asks for a lower spread over seeds: var(ours) / var(base) and its 95% F interval."""
    ours, base = tuple(float(x) for x in ours), tuple(float(x) for x in base)
    if len(ours) < 2 or len(base) < 2:
        return Part(claim, part, "lower", ours, base, float("nan"), float("nan"), float("nan"), NOT_DECIDED, "ratio")
    d_ours, d_base = len(ours) - 1, len(base) - 1
    vo, vb = np.var(ours, ddof=1), np.var(base, ddof=1)
    ratio = float(vo / vb) if vb > 0 else (float("inf") if vo > 0 else float("nan"))
    # (vo / vb) / (s_o^2 / s_b^2) has the F(d_ours, d_base) distribution: the ratio of the true variances lies in
    # ratio / F_975(d_ours, d_base) .. ratio * F_975(d_base, d_ours). Below 1 throughout: held; above 1: not held.
    lo, hi = ratio / f_quantile(0.975, d_ours, d_base), ratio * f_quantile(0.975, d_base, d_ours)
    mark = NOT_DECIDED if ratio != ratio else HELD if hi < 1 else NOT_HELD if lo > 1 else NOT_DECIDED
    return Part(claim, part, "lower", ours, base, ratio, lo, hi, mark, kind="ratio")


def seed_numbers(progress: list[dict], during: list[dict], final: dict, horizon: int) -> dict[str, float]:
    """The per-seed numbers the claims compare, over env steps up to ``horizon`` (the shortest compared run),
    and the final evaluation.

    Args:
        progress: ``progress.csv`` rows (``env_steps``, ``train_success``).
        during: ``eval_during.csv`` rows (``env_steps`` and the error modes).
        final: ``eval.json`` (``env_steps``, ``success_by_episode``, ``error_modes``).
    """
    train = [float(r["train_success"]) for r in progress if int(r["env_steps"]) <= horizon]
    # the final evaluation always counts: every finished run's is at the end of the spec's budget, which
    # runs cross at different steps (a trial of K episodes pads its rollout), so the shortest one's end
    # must not drop the others' final evaluations from C4 as it drops their later progress rows
    evals = evaluations([r for r in during if int(r["env_steps"]) <= horizon], final)
    later = final["success_by_episode"][1:]
    return {
        "final_env_steps": int(final["env_steps"]),  # C3's numbers are from this final evaluation
        "train_success_mean": float(np.mean(train)) if train else float("nan"),
        "test_success_later": float(np.mean(later)) if later else float("nan"),
        "Success": float(final["error_modes"]["Success"]),
        "EndDiff_during": float(np.mean([float(r["EndDiff"]) for r in evals])) if evals else float("nan"),
        "EndSame_during": float(np.mean([float(r["EndSame"]) for r in evals])) if evals else float("nan"),
    }


def judge(ours: list[dict], base: list[dict]) -> list[Part]:
    """Every part of C1, C3 and C4, from ``seed_numbers`` of each seed of ours and of the baseline."""

    def col(rows, key):
        return [r[key] for r in rows]

    def both(key):
        return col(ours, key), col(base, key)

    return [
        mean_part("C1", "training success, mean over the run", "higher", *both("train_success_mean")),
        mean_part("C3", "test success, mean of episodes 2..K", "higher", *both("test_success_later")),
        variance_part("C3", "spread of test Success over seeds (variance ratio)", *both("Success")),
        mean_part("C4", "EndDiff during training", "lower", *both("EndDiff_during")),
        mean_part("C4", "EndSame during training", "lower", *both("EndSame_during")),
    ]


def claim_marks(parts: list[Part]) -> dict[str, str]:
    """One mark per claim: held if every part is held, not held if any part is not held, else not decided."""
    marks: dict[str, str] = {}
    for claim in dict.fromkeys(p.claim for p in parts):
        mine = [p.mark for p in parts if p.claim == claim]
        marks[claim] = HELD if all(m == HELD for m in mine) else NOT_HELD if NOT_HELD in mine else NOT_DECIDED
    return marks


def _fmt(values) -> str:
    return ", ".join(f"{v:.3f}" for v in values)


def claims_markdown(
    ours_name: str, by_baseline: dict[str, list[Part]], horizon: int, final_steps: list[int] | None = None
) -> str:
    """The claims table: one row per part and baseline, with the per-seed numbers behind each mark;
    ``final_steps``: the env steps of the compared final evaluations (named when they differ)."""
    lines = [
        f"Claims of `{ours_name}` against each baseline over the first {horizon:,} env steps "
        "(`failmem.report.claims`: 95% Welch interval of the difference of means over seeds; a variance part: "
        "the variance ratio and its 95% F interval).",
    ]
    if final_steps and len(set(final_steps)) > 1:
        lines.append(
            f"The final evaluations (C3) are at {', '.join(f'{s:,}' for s in sorted(set(final_steps)))} env steps."
        )
    lines += [
        "",
        "| claim | vs | part | better | ours (per seed) | baseline (per seed) | difference [95%] | mark |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, parts in by_baseline.items():
        for p in parts:
            interval = "" if p.lo != p.lo else f" [{p.lo:.3f}, {p.hi:.3f}]"
            value = "" if p.diff != p.diff else f"ratio {p.diff:.3f}" if p.kind == "ratio" else f"{p.diff:+.3f}"
            lines.append(
                f"| {p.claim} | {name} | {p.part} | {p.better} | {_fmt(p.ours)} | {_fmt(p.base)} | "
                f"{value}{interval} | {p.mark} |"
            )
    lines += ["", "| claim | " + " | ".join(by_baseline) + " |", "| --- |" + " --- |" * len(by_baseline)]
    marks = {name: claim_marks(parts) for name, parts in by_baseline.items()}
    for claim in dict.fromkeys(p.claim for parts in by_baseline.values() for p in parts):
        lines.append(f"| {claim} | " + " | ".join(marks[name].get(claim, "") for name in by_baseline) + " |")
    return "\n".join(lines) + "\n"


def write_claims(ours: str | None, against, finished: dict, out: Path) -> None:
    """claims.md and claims.json of a comparison's results folder ``out``: ``ours`` against each of ``against``
    with finished runs, over the env steps every one of those runs reached. ``finished`` maps a variant to
    its finished runs, each (progress rows, evaluations during training, final evaluation)."""
    import json
    from dataclasses import asdict

    against = [name for name in against if finished.get(name)]
    if ours is None or not finished.get(ours) or not against:
        return
    compared = [ours, *against]
    horizon = min(ev["env_steps"] for name in compared for _, _, ev in finished[name])
    numbers = {name: [seed_numbers(*run, horizon) for run in finished[name]] for name in compared}
    by_baseline = {name: judge(numbers[ours], numbers[name]) for name in against}
    final_steps = [n["final_env_steps"] for name in compared for n in numbers[name]]
    (out / "claims.md").write_text(claims_markdown(ours, by_baseline, horizon, final_steps))
    (out / "claims.json").write_text(
        json.dumps(
            {
                "ours": ours,
                "horizon_env_steps": horizon,
                "per_seed": numbers,
                "parts": {name: [asdict(p) for p in parts] for name, parts in by_baseline.items()},
            },
            indent=2,
        )
    )
