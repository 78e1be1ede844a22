"""Printing an evaluation summary."""

from __future__ import annotations

import numpy as np
from rich.console import Console
from rich.table import Table

from failmem.eval.metrics import ERROR_MODES, summary_columns


def print_table(summary: dict, title: str | None = None, console: Console | None = None) -> None:
    """Success, return and length by test episode, then the error modes, each with its 95% interval."""
    console = console or Console()
    table = Table(title=title or f"evaluation on {summary['n_tasks']} held-out tasks")
    for col in ("episode", "success", "95% CI", "return", "length"):
        table.add_column(col, justify="right")
    for k in range(summary["episodes"]):
        lo, hi = summary["success_by_episode_ci95"][k]
        table.add_row(
            str(k + 1),
            f"{summary['success_by_episode'][k]:.3f}",
            f"[{lo:.3f}, {hi:.3f}]",
            f"{summary['return_by_episode'][k]:+.2f}",
            f"{summary['length_by_episode'][k]:.1f}",
        )
    if "wall_s" in summary:
        table.caption = f"{summary['n_tasks']} tasks x {summary['episodes']} episodes in {summary['wall_s']:.1f} s"
    console.print(table)
    modes = Table(title="error modes (fraction of tasks)")
    for col in ("mode", "fraction", "95% CI"):
        modes.add_column(col, justify="right")
    for m in ERROR_MODES:
        lo, hi = summary["error_modes_ci95"][m]
        modes.add_row(m, f"{summary['error_modes'][m]:.3f}", f"[{lo:.3f}, {hi:.3f}]")
    console.print(modes)


def print_comparison(summary: list[dict], k: int, console: Console | None = None) -> None:
    """One row per variant: success by each of the ``k`` test episodes and the error modes, means across seeds."""
    console = console or Console()
    if not console.is_terminal:
        console.width = max(console.width, 140)
    if not summary:
        console.print("no finished runs yet")
        return
    columns = summary_columns(k)
    table = Table(
        title="held-out evaluation: mean across seeds ± half of its 95% interval (over tasks for a single seed)"
    )
    for col in ["variant", "seeds"] + [heading for _, heading in columns]:
        table.add_column(col, justify="right")
    for row in summary:
        cells = [row["variant"], str(row["seeds"])]
        for key, _ in columns:
            cells.append(f"{row[key]:.2f}±{(row[key + '_hi'] - row[key + '_lo']) / 2:.2f}")
        table.add_row(*cells)
    console.print(table)


TRAINING_COLUMNS = {
    "train_success": ".3f",
    "trial_return": ".2f",
    "entropy": ".3f",
    "approx_kl": ".4f",
    "explained_variance": ".2f",
}
"""The progress.csv columns that runs.md reports at the end of training (their mean over the last rollouts),
with their number formats."""


def training_end(progress: list[dict], window: int) -> dict[str, float]:
    """The mean of each of TRAINING_COLUMNS over the last ``window`` rows of a run's progress.csv (a column
    the file lacks is left out; empty for an empty file)."""
    last = progress[-window:]
    return {key: float(np.mean([float(r[key]) for r in last])) for key in TRAINING_COLUMNS if last and key in last[0]}


def summary_markdown(summary: list[dict], k: int) -> str:
    """summary.csv as a Markdown table: mean [95% interval] per column (over seeds, or over tasks for one)."""
    columns = summary_columns(k)
    head = ["variant", "seeds"] + [heading for _, heading in columns]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for row in summary:
        cells = [row["variant"], str(row["seeds"])]
        cells += [f"{row[key]:.3f} [{row[key + '_lo']:.3f}, {row[key + '_hi']:.3f}]" for key, _ in columns]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def results_table(rows: list[dict], k: int) -> str:
    """The opening table of a results page: per variant (``rows``: summary.csv's rows with ``env_steps``, the
    mean final env steps, and ``minutes``, each run's training-loop minutes), success by test episode and
    EndSame as mean [95% interval], seeds, env steps and minutes per run (the range over seeds)."""
    head = ["agent", *(f"ep {e}" for e in range(1, k + 1)), "EndSame", "seeds", "env steps", "minutes / run"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for row in rows:
        keys = [f"success_ep{e}" for e in range(1, k + 1)] + ["EndSame"]
        cells = [row["variant"]]
        cells += [f"{row[key]:.3f} [{row[key + '_lo']:.3f}, {row[key + '_hi']:.3f}]" for key in keys]
        minutes = [m for m in row["minutes"] if m == m]  # nan: a run without progress.csv
        lo, hi = (min(minutes), max(minutes)) if minutes else (None, None)
        span = "-" if lo is None else f"{lo:.0f}" if round(hi) == round(lo) else f"{lo:.0f}-{hi:.0f}"
        cells += [str(row["seeds"]), f"{row['env_steps'] / 1e6:.1f}M", span]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def runs_markdown(
    run_rows: list[dict],
    held_out: dict[tuple[str, int], dict[int, float]],
    k: int,
    variants: list[str],
    training: dict[tuple[str, int], dict[str, float]],
    window: int,
) -> str:
    """runs.csv as a Markdown table, each run's held-out Success at every evaluation, and each finished run's
    training statistics at its end; by variant, then seed.

    Args:
        run_rows: runs.csv's rows (finished runs).
        held_out: (variant, seed) -> env step -> Success (the evaluations during training, then the final one).
        k: test episodes per task.
        variants: the spec's variant names, in the order of the tables.
        training: (variant, seed) -> :func:`training_end` of its progress.csv.
        window: the rollouts ``training`` averages over (for the table's heading).
    """
    rank = {name: i for i, name in enumerate(variants)}
    run_rows = sorted(run_rows, key=lambda r: (rank[r["variant"]], r["seed"]))
    columns = summary_columns(k)
    head = ["run"] + [heading for _, heading in columns] + ["later success after a failed ep 1"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for row in run_rows:
        first, success = row["success_ep1"], row["Success"]
        later = f"{(success - first) / (1 - first):.3f}" if first < 1 else "-"  # (Success - ep 1) / (1 - ep 1)
        cells = [f"{row['variant']}-s{row['seed']}"] + [f"{row[key]:.3f}" for key, _ in columns] + [later]
        lines.append("| " + " | ".join(cells) + " |")
    steps = sorted({step for by_step in held_out.values() for step in by_step})
    lines += [
        "",
        "Success at each evaluation (env steps; during training on `--eval-during-tasks` tasks of the split its "
        "`eval_during.csv` names, the validation split since 2026-12-24, the held-out (test) split before; the final "
        "one on `--eval.tasks` held-out tasks, `eval.json`):",
        "",
        "| run | " + " | ".join(f"{step:,}" for step in steps) + " |",
        "|" + " --- |" * (len(steps) + 1),
    ]
    for (variant, seed), by_step in sorted(held_out.items(), key=lambda item: (rank[item[0][0]], item[0][1])):
        cells = [f"{by_step[s]:.3f}" if s in by_step else "" for s in steps]
        lines.append(f"| {variant}-s{seed} | " + " | ".join(cells) + " |")
    ended = [(r["variant"], r["seed"]) for r in run_rows if training.get((r["variant"], r["seed"]))]
    if ended:
        lines += [
            "",
            f"Training at the end (`progress.csv`, mean of the last {window} rollouts; training success is over "
            "the episodes that ended inside a trial):",
            "",
            "| run | " + " | ".join(TRAINING_COLUMNS) + " |",
            "|" + " --- |" * (len(TRAINING_COLUMNS) + 1),
        ]
        for variant, seed in ended:
            stats = training[(variant, seed)]
            cells = [format(stats[key], fmt) if key in stats else "" for key, fmt in TRAINING_COLUMNS.items()]
            lines.append(f"| {variant}-s{seed} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _seeds(n: int) -> str:
    return "1 seed" if n == 1 else f"{n} seeds"
