"""Printing an evaluation summary."""

from __future__ import annotations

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
