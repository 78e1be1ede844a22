"""Success by episode, returns, and the four error modes of the paper's Figure 3, with 95% intervals."""

from __future__ import annotations

import functools
import math

import numpy as np

ERROR_MODES = ("Success", "EndDiff", "EndSame", "NoHit")
Z95 = 1.959963984540054


def summary_columns(k: int) -> list[tuple[str, str]]:
    """The columns of a comparison table, as (key, heading): success in test episodes 1..K, then the error
    modes. One list for summary.csv, summary.md and the printed table."""
    return [(f"success_ep{i + 1}", f"ep {i + 1}") for i in range(k)] + [(m, m) for m in ERROR_MODES]


def flat_scores(report: dict) -> tuple[dict, dict]:
    """An evaluation report (``summarize``) flattened to the summary columns: (values, 95% intervals)."""
    keys = [key for key, _ in summary_columns(len(report["success_by_episode"]))]
    values = list(report["success_by_episode"]) + [report["error_modes"][m] for m in ERROR_MODES]
    cis = list(report["success_by_episode_ci95"]) + [report["error_modes_ci95"][m] for m in ERROR_MODES]
    return dict(zip(keys, values)), dict(zip(keys, (tuple(c) for c in cis)))


def wilson_interval(successes: float, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def mean_interval(x: np.ndarray, z: float = Z95) -> tuple[float, float]:
    """Normal interval of a mean (x along axis 0)."""
    x = np.asarray(x, float)
    if len(x) < 2:
        return (float(x.mean()) if len(x) else 0.0,) * 2
    half = z * x.std(ddof=1) / math.sqrt(len(x))
    return (float(x.mean() - half), float(x.mean() + half))


def error_modes(success: np.ndarray, hit: np.ndarray) -> np.ndarray:
    """Classify each task's K test episodes (the caption of the paper's Figure 3).

    Args:
        success: bool [n, K], episode k of task i succeeded.
        hit: int [n, K], object the episode ended on, -1 if none.

    Returns:
        object array [n] of mode names: ``Success`` if any episode succeeded; otherwise ``NoHit`` if no
        episode hit an object, ``EndSame`` if every episode ended on the same object, else ``EndDiff``.
    """
    success, hit = np.asarray(success, bool), np.asarray(hit)
    modes = np.full(len(success), "EndDiff", dtype=object)
    no_hit = (hit < 0).all(1)
    same = (hit >= 0).all(1) & (hit == hit[:, :1]).all(1)
    modes[same] = "EndSame"
    modes[no_hit] = "NoHit"
    modes[success.any(1)] = "Success"
    return modes


def evaluations(during: list[dict], final: dict) -> list[dict]:
    """A run's held-out evaluations in env-step order: the rows of ``eval_during.csv``, then its final
    ``eval.json`` (as a row of its error modes and ``env_steps``) where it lies past them, so that a step
    evaluated both during training and at the end counts once."""
    last = max((int(r["env_steps"]) for r in during), default=-1)
    rows = list(during)
    if final["env_steps"] > last:
        rows.append(dict(final["error_modes"], env_steps=final["env_steps"]))
    return rows


def summarize(success: np.ndarray, returns: np.ndarray, lengths: np.ndarray, hit: np.ndarray) -> dict:
    """The evaluation report: every figure with its 95% interval. ``solved_within`` [k]: the share of tasks
    solved in at least one of their first k episodes (the measure fair to an agent whose success by episode
    is not cumulative, such as SNAIL's; its last entry is the error mode Success).

    Args:
        success: bool [n, K]; returns, lengths: [n, K]; hit: int [n, K].
    """
    n, k = success.shape
    modes = error_modes(success, hit)
    counts = {m: int((modes == m).sum()) for m in ERROR_MODES}
    solved = np.cumsum(success, 1) > 0  # [n, K]: the task solved in at least one of its first k episodes
    return {
        "n_tasks": n,
        "episodes": k,
        "success_by_episode": [float(success[:, j].mean()) for j in range(k)],
        "success_by_episode_ci95": [wilson_interval(float(success[:, j].sum()), n) for j in range(k)],
        "solved_within": [float(solved[:, j].mean()) for j in range(k)],
        "solved_within_ci95": [wilson_interval(float(solved[:, j].sum()), n) for j in range(k)],
        "return_by_episode": [float(returns[:, j].mean()) for j in range(k)],
        "return_by_episode_ci95": [mean_interval(returns[:, j]) for j in range(k)],
        "length_by_episode": [float(lengths[:, j].mean()) for j in range(k)],
        "length_by_episode_ci95": [mean_interval(lengths[:, j]) for j in range(k)],
        "error_modes": {m: counts[m] / n for m in ERROR_MODES},
        "error_modes_ci95": {m: wilson_interval(counts[m], n) for m in ERROR_MODES},
    }


def beta_inc(a: float, b: float, x: float) -> float:
    """The regularized incomplete beta function I_x(a, b), by its continued fraction (modified Lentz)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    if x > (a + 1.0) / (a + b + 2.0):  # the fraction converges fast below the mean; use the symmetry above it
        return 1.0 - beta_inc(b, a, 1.0 - x)
    log_front = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    tiny = 1e-300
    c, d = 1.0, 1.0 - (a + b) * x / (a + 1.0)
    d = 1.0 / (d if abs(d) > tiny else tiny)
    frac = d
    for m in range(1, 500):
        for num in (m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
                    -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1))):  # fmt: skip
            d = 1.0 + num * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + num / c
            c = c if abs(c) > tiny else tiny
            frac *= c * d
        if abs(c * d - 1.0) < 1e-15:
            break
    return math.exp(log_front) * frac / a


@functools.cache
def f_quantile(p: float, d1: float, d2: float) -> float:
    """The ``p`` quantile of the F distribution with ``d1`` and ``d2`` degrees of freedom (bisection on its
    CDF, I_{d1 f / (d1 f + d2)}(d1 / 2, d2 / 2), to a relative 1e-10). Cached: ``aggregate`` asks for the
    same few seed counts thousands of times (through ``t975`` in ``mean_ci``), about 0.7 ms each."""

    def cdf(f: float) -> float:
        return beta_inc(d1 / 2.0, d2 / 2.0, d1 * f / (d1 * f + d2))

    lo, hi = 0.0, 1.0
    while cdf(hi) < p:
        lo, hi = hi, hi * 2.0
    while hi - lo > 1e-10 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if cdf(mid) < p else (lo, mid)
    return 0.5 * (lo + hi)


def t975(df: float) -> float:
    """Student's t 97.5% quantile at ``floor(df)`` degrees of freedom (rounding down: a wider interval);
    t^2 has the F(1, df) distribution, so this is the square root of F's 95% point."""
    d = max(1, int(math.floor(df + 1e-9)))
    return math.sqrt(f_quantile(0.95, 1, d))


def mean_ci(values) -> tuple[float, float, float]:
    """Mean and 95% t-interval across seeds; the interval is the mean itself for one seed."""
    v = np.asarray([x for x in values if x == x], float)
    if len(v) == 0:
        return float("nan"), float("nan"), float("nan")
    m = float(v.mean())
    if len(v) == 1:
        return m, m, m
    half = t975(len(v) - 1) * float(v.std(ddof=1)) / math.sqrt(len(v))
    return m, m - half, m + half
