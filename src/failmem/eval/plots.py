"""Plots of evaluation results (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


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
    k = max((len(s["success_by_episode"]) for s in summaries.values()), default=len(oracle or []))
    ax.set_xticks(range(1, k + 1))  # episodes are whole numbers
    ax.set_xlabel("test episode")
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1.02)
    n = next(iter(summaries.values()))["n_tasks"] if summaries else 0
    ax.set_title(f"success by episode on {n} tasks")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_run(run_dir: Path, path: Path, smooth: int = 20) -> None:
    """Learning curve of one run: training success and trial return against env steps (rolling mean over
    ``smooth`` rollouts), and, if the run evaluated during training, held-out success by test episode and
    the error modes."""
    import csv

    run_dir = Path(run_dir)
    rows = list(csv.DictReader(open(run_dir / "progress.csv")))
    steps = np.array([int(r["env_steps"]) for r in rows])

    def rolling(key):
        x = np.array([float(r[key]) for r in rows])
        k = max(1, min(smooth, len(x)))
        return np.convolve(x, np.ones(k) / k, mode="valid"), steps[k - 1 :]

    during = run_dir / "eval_during.csv"
    panels = 3 if during.exists() else 2
    fig, axes = plt.subplots(1, panels, figsize=(4.2 * panels, 3.3), dpi=120)
    y, x = rolling("train_success")
    axes[0].plot(x, y, label="of ended episodes")
    if "train_success_all" in rows[0]:
        y, x = rolling("train_success_all")
        axes[0].plot(x, y, label="of all episodes (cut ones fail)")
        axes[0].legend(fontsize=7)
    y, x = rolling("trial_return")
    axes[1].plot(x, y)
    for ax, label in ((axes[0], "training success"), (axes[1], "trial return")):
        ax.set_xlabel("env steps")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    if during.exists():
        ev = list(csv.DictReader(open(during)))
        x = [int(r["env_steps"]) for r in ev]
        for key in [k for k in ev[0] if k.startswith("success_ep")]:
            axes[2].plot(x, [float(r[key]) for r in ev], marker=".", label=key.replace("success_", ""))
        axes[2].plot(x, [float(r["EndSame"]) for r in ev], "k:", label="EndSame")
        axes[2].plot(x, [float(r["NoHit"]) for r in ev], "k--", label="NoHit")
        on_val = ev[0].get("split") == "val"  # a file of before the column read the test split
        axes[2].set_title(f"{'validation' if on_val else 'held-out'} success by test episode")
        axes[2].set_xlabel("env steps")
        axes[2].set_ylim(0, 1)
        axes[2].grid(alpha=0.3)
        axes[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def distinct_colours(n: int) -> list:
    """``n`` colours, no two the same: tab10 up to 10, tab20 up to 20, else evenly spaced on turbo."""
    if n <= 10:
        return [plt.cm.tab10(i) for i in range(n)]
    if n <= 20:
        return [plt.cm.tab20(i) for i in range(n)]
    return [plt.cm.turbo(x) for x in np.linspace(0.05, 0.95, n)]


def plot_comparison(
    names: list[str],
    env_config,
    eval_tasks: int,
    eval_during_tasks: int,
    out: Path,
    summary,
    curve_rows,
    during_rows,
    k,
) -> None:
    """A comparison's learning_curves.png (small multiples), success_by_episode.png (beside the oracle's
    curve on ``eval_tasks`` tasks of ``env_config``, where there is one) and error_modes.png, from the rows
    of learning_curves.csv, summary.csv and error_modes_during.csv (``failmem.experiments.compare``)."""
    colours = dict(zip(names, distinct_colours(len(names))))
    _plot_learning_curves(names, colours, curve_rows, out)
    if summary and k:
        _plot_success_by_episode(colours, env_config, eval_tasks, summary, k, out)
    if during_rows:
        _plot_error_modes(names, colours, during_rows, eval_tasks, eval_during_tasks, out)


def _plot_learning_curves(names, colours, curve_rows, out: Path) -> None:
    from failmem.eval.report import _seeds

    shown = [n for n in names if any(r["variant"] == n for r in curve_rows)]
    if not shown:
        return
    # Small multiples: one panel per variant, the first variant (the memory agent in the paper's specs)
    # drawn in grey in every other panel for reference.
    cols = min(3, len(shown))
    rows_n = -(-len(shown) // cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(3.6 * cols, 2.7 * rows_n), sharex=True, sharey=True)
    axes = np.atleast_1d(axes).ravel()
    ref = shown[0]

    def curve(name):
        rows = [r for r in curve_rows if r["variant"] == name]
        return (
            [r["env_steps"] for r in rows], [r["train_success"] for r in rows],
            [r["lo"] for r in rows], [r["hi"] for r in rows], max(r["seeds"] for r in rows),
        )  # fmt: skip

    for ax, n in zip(axes, shown):
        if n != ref:
            x, y, _, _, _ = curve(ref)
            ax.plot(x, y, color="0.6", lw=1, label=ref)
        x, y, lo, hi, seeds = curve(n)
        ax.plot(x, y, color=colours[n], label=n)
        ax.fill_between(x, lo, hi, color=colours[n], alpha=0.2)
        ax.set_title(f"{n} ({_seeds(seeds)})", fontsize=9)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        if n != ref:
            ax.legend(fontsize=6, loc="upper left")
    for ax in axes[len(shown) :]:
        ax.set_visible(False)
    fig.supxlabel("env steps", fontsize=9)
    fig.supylabel("training success (ended episodes)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "learning_curves.png", dpi=120)
    plt.close(fig)


def _plot_success_by_episode(colours, env_config, eval_tasks: int, summary, k: int, out: Path) -> None:
    from failmem.eval.report import _seeds

    fig, ax = plt.subplots(figsize=(8.5, 4.5))
    episodes = np.arange(1, k + 1)
    # Each variant's points a little to the side of the episode, so that the intervals do not hide each other.
    dodge = np.linspace(-0.2, 0.2, len(summary)) if len(summary) > 1 else np.zeros(1)
    ref = reference_curve(env_config, eval_tasks, k)
    if ref is not None:
        ax.plot(episodes, ref, "k--", label="oracle")
    for row, dx in zip(summary, dodge):
        n = row["variant"]
        m = [row[f"success_ep{i}"] for i in episodes]
        err = [
            [a - row[f"success_ep{i}_lo"] for i, a in zip(episodes, m)],
            [row[f"success_ep{i}_hi"] - a for i, a in zip(episodes, m)],
        ]
        ax.errorbar(
            episodes + dx,
            m,
            yerr=err,
            color=colours[n],
            marker="o",
            capsize=3,
            label=f"{n} ({_seeds(row['seeds'])})",
        )
    ax.set(xlabel="test episode", ylabel="success", ylim=(0, 1.05), xticks=episodes, title="held-out tasks")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1))
    fig.tight_layout()
    fig.savefig(out / "success_by_episode.png", dpi=120)
    plt.close(fig)


def _plot_error_modes(names, colours, during_rows, eval_tasks: int, eval_during_tasks: int, out: Path) -> None:
    from failmem.eval.metrics import ERROR_MODES

    fig, axes = plt.subplots(1, len(ERROR_MODES), figsize=(15.5, 3.6), sharey=True)
    for ax, mode in zip(axes, ERROR_MODES):
        for n in names:
            rows = [r for r in during_rows if r["variant"] == n]
            if rows:
                ax.plot([r["env_steps"] for r in rows], [r[mode] for r in rows], color=colours[n], marker=".", label=n)
        ax.set(title=mode, xlabel="env steps", ylim=(0, 1))
    axes[0].set_ylabel(f"tasks ({eval_during_tasks} during training; final: {eval_tasks} held out)")
    axes[-1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1))
    fig.tight_layout()
    fig.savefig(out / "error_modes.png", dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    import sys

    plot_run(Path(sys.argv[1]), Path(sys.argv[2]))
