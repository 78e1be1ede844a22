"""Plots of evaluation results (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def reference_curve(env_cfg, n_tasks: int, episodes: int) -> list[float] | None:
    """The scripted oracle's success by episode on the same held-out tasks (gridworld), else None."""
    if env_cfg.name != "gridworld":
        return None
    from failmem.eval.runner import evaluate_scripted_cfg

    return evaluate_scripted_cfg("oracle", env_cfg, n_tasks, episodes)["success_by_episode"]


def plot_success_by_episode(summaries: dict[str, dict], oracle: list[float] | None, path: Path) -> None:
    """Success by test episode with 95% intervals, one line per agent, beside the oracle's curve."""
    fig, ax = plt.subplots(figsize=(5, 3.5), dpi=120)
    for name, s in summaries.items():
        k = range(1, len(s["success_by_episode"]) + 1)
        lo = [c[0] for c in s["success_by_episode_ci95"]]
        hi = [c[1] for c in s["success_by_episode_ci95"]]
        ax.plot(k, s["success_by_episode"], marker="o", label=name)
        ax.fill_between(k, lo, hi, alpha=0.2)
    if oracle is not None:
        ax.plot(range(1, len(oracle) + 1), oracle, "k--", marker="x", label="oracle")
    ax.set_xlabel("test episode")
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1.02)
    n = next(iter(summaries.values()))["n_tasks"] if summaries else 0
    ax.set_title(f"success by episode on {n} held-out tasks")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
