"""The engine of ``failmem compare``: agents x seeds on one env and preset, trained side by side, into one
results folder.

A comparison is a :class:`~failmem.experiments.specs.CompareSpec` (the catalogue of named specs is
:data:`failmem.experiments.specs.SPECS`; the command's flags are :func:`failmem.cli.compare_command`). Each
run is a plain ``failmem train`` in a subprocess with one torch thread, seed-major (every variant's seed 0
first), its log in ``OUT/runs/NAME-sSEED/train.log``; ``parallel`` at a time on this machine, or as Ray
tasks on a cluster (:mod:`failmem.experiments.backends`). Every run's flags are parsed and checked before
any starts. Stopping the comparison (Ctrl-C, a kill, the end of a session) loses at most each run's
progress since its last checkpoint: running it again skips the finished runs and resumes the others
(``failmem train --resume auto``).

The results folder::

    OUT/compare.json                 the spec as run
    OUT/runs/NAME-sSEED/             every run directory (progress.csv, eval_during.csv, eval.json, ...)
    OUT/runs.csv                     one row per finished run: final held-out evaluation
    OUT/summary.csv                  per variant: mean and 95% interval across seeds (with one seed: the
                                     Wilson interval over its held-out tasks; column ``interval`` says which)
    OUT/summary.md                   the same as a Markdown table
    OUT/table.md                     the results page's opening table: per variant, success by test episode
                                     and EndSame (mean [95% interval]), seeds, env steps, minutes of training
                                     loop per run (rollouts and updates, progress.csv's last wall_s)
    OUT/runs.md                      per run: the final evaluation, the later success after a failed first
                                     test episode, held-out Success at every evaluation during training, and
                                     the training statistics of its last ``window`` rollouts (progress.csv)
    OUT/learning_curves.csv          per variant and env step: training success, mean and 95% interval
    OUT/error_modes_during.csv       per variant and env step: the error modes on held-out tasks (the
                                     evaluations during training, then each finished run's final one)
    OUT/claims.md, OUT/claims.json   the paper's claims C1, C3, C4 of ``claims_of`` against each baseline in
                                     ``claims_against``, marked held / not held / not decided
                                     (:mod:`failmem.report.claims`)
    OUT/learning_curves.png, OUT/success_by_episode.png, OUT/error_modes.png
"""

from __future__ import annotations

import csv
import json
import os
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from failmem.errors import ConfigError
from failmem.eval.metrics import ERROR_MODES, evaluations, flat_scores, mean_ci, summary_columns
from failmem.eval.report import results_table, runs_markdown, summary_markdown, training_end
from failmem.experiments.specs import CompareSpec, Variant
from failmem.report.claims import write_claims

if TYPE_CHECKING:
    from failmem.experiments.backends import Failure


@dataclass
class Run:
    variant: Variant
    seed: int
    run_dir: Path
    log: Path = field(init=False)

    def __post_init__(self):
        self.log = self.run_dir / "train.log"

    @property
    def name(self) -> str:
        return f"{self.variant.name}-s{self.seed}"

    def budget(self, spec: CompareSpec) -> int:
        """The run's env-step budget: its variant's, else the spec's."""
        return self.variant.total_steps or spec.total_steps

    def done(self, spec: CompareSpec) -> bool:
        """Whether the run's final evaluation exists and is at its budget."""
        path = self.run_dir / "eval.json"
        return path.is_file() and json.loads(path.read_text()).get("env_steps", 0) >= self.budget(spec)

    def train_args(self, spec: CompareSpec, threads: int) -> list[str]:
        """The run's ``failmem train`` arguments."""
        return [
            "--preset",
            spec.preset,
            "--recipe",
            spec.recipe,
            "--env",
            spec.env,
            "--agent",
            self.variant.agent,
            "--seed",
            str(self.seed),
            "--run-dir",
            str(self.run_dir),
            "--total-steps",
            str(self.budget(spec)),
            "--eval-every-steps",
            str(spec.eval_every_steps),
            "--eval-during-tasks",
            str(spec.eval_during_tasks),
            "--eval.tasks",
            str(spec.eval_tasks),
            "--threads",
            str(threads),
            *spec.extra_args,
            *self.variant.args,
        ]


def plan(spec: CompareSpec, out: Path) -> list[Run]:
    """Every run, seed-major."""
    return [Run(v, s, out / "runs" / f"{v.name}-s{s}") for s in spec.seeds for v in spec.variants]


def select(spec: CompareSpec, variants: str | None, seeds: str | None, total_steps: int | None) -> CompareSpec:
    """The spec restricted to some variants / seeds, or with another budget (command-line overrides)."""
    if variants:
        names = [n.strip() for n in variants.split(",") if n.strip()]
        known = {v.name: v for v in spec.variants}
        bad = [n for n in names if n not in known]
        if bad:
            raise ConfigError(f"--variants: unknown {', '.join(bad)}; this spec has {', '.join(known)}")
        spec = replace(spec, variants=tuple(known[n] for n in names))
    if seeds:
        try:
            spec = replace(spec, seeds=tuple(int(s) for s in seeds.split(",")))
        except ValueError:
            raise ConfigError(f"--seeds must be comma-separated integers (got {seeds!r})") from None
    if total_steps is not None:
        if total_steps < 1:
            raise ConfigError(f"--total-steps must be positive (got {total_steps})")
        spec = replace(
            spec,
            total_steps=total_steps,
            variants=tuple(replace(v, total_steps=None) for v in spec.variants),
        )
    return spec


def check_runs(spec: CompareSpec, runs: list[Run], threads: int) -> None:
    """Parse and check every run's ``failmem train`` flags, before any run starts: ConfigError naming the
    first run whose flags are bad (a bad flag in a spec is one line now, not a failed run hours later)."""
    import contextlib
    import io

    from failmem.config import parse_train_config, validate

    for run in runs:
        printed = io.StringIO()
        try:
            with contextlib.redirect_stderr(printed), contextlib.redirect_stdout(printed):
                cfg = parse_train_config(run.train_args(spec, threads))
            validate(cfg)
        except SystemExit:  # tyro's message: a box whose first line of text is the error
            lines = [ln.strip() for ln in printed.getvalue().splitlines() if ln.strip().strip("-")]
            why = lines[1] if len(lines) > 1 else " ".join(lines)
            raise ConfigError(f"run {run.name} of the spec: {why}") from None
        except ConfigError as err:
            raise ConfigError(f"run {run.name} of the spec: {err}") from None


def run_all(
    spec: CompareSpec,
    out: Path,
    parallel: int,
    threads: int,
    quiet: bool = False,
    backend: str = "local",
    address: str | None = None,
    cpus_per_run: float = 1.0,
    gpus_per_run: float = 0.0,
) -> list[Failure]:
    """Train every unfinished run on the backend (``parallel`` at a time locally). Returns the runs that
    did not finish (failed, or stopped from outside), each reported with the end of its log."""
    from failmem.experiments.backends import Job, run_local, run_ray, sigterm_as_interrupt

    planned = plan(spec, out)
    check_runs(spec, planned, threads)
    runs = [r for r in planned if not r.done(spec)]

    def say(line: str, error: bool = False) -> None:
        if error:
            print(line, file=sys.stderr, flush=True)
        elif not quiet:
            print(line, flush=True)

    where = f"{parallel} at a time" if backend == "local" else f"as Ray tasks of {cpus_per_run:g} CPUs"
    say(f"{len(planned) - len(runs)} runs finished, {len(runs)} to train, {where}")
    jobs = [Job(r.name, r.train_args(spec, threads), r.log) for r in runs]
    with sigterm_as_interrupt():  # a stopped comparison (Ctrl-C or SIGTERM) stops its runs and names them
        if backend == "local":
            failures = run_local(jobs, parallel, say)
        else:
            failures = run_ray(jobs, parallel, say, address, cpus_per_run, gpus_per_run)
    return failures


# -- aggregation ---------------------------------------------------------------------------------------
def _read_csv(path: Path) -> list[dict]:
    return list(csv.DictReader(open(path))) if path.is_file() else []


def _write_csv(path: Path, rows: list[dict]) -> None:
    if not rows:
        return
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _smooth(y: np.ndarray, window: int) -> np.ndarray:
    if len(y) == 0:
        return y
    c = np.cumsum(np.insert(y, 0, 0.0))
    out = np.empty(len(y))
    for i in range(len(y)):
        lo = max(0, i + 1 - window)
        out[i] = (c[i + 1] - c[lo]) / (i + 1 - lo)
    return out


def aggregate(spec: CompareSpec, out: Path, window: int = 20, finished_only: bool = False) -> dict:
    """Write runs.csv, summary.csv, learning_curves.csv, error_modes_during.csv and the plots; return the
    summary rows and ``k``, the test episodes per task (None before a run has finished). Unfinished runs enter
    the curves as far as they got (column ``seeds`` counts the runs at each step; none with ``finished_only``),
    and the final tables not at all."""
    planned = plan(spec, out)
    runs = [run for run in planned if run.done(spec)] if finished_only else planned
    k = None
    run_rows, curves, during, task_ci, held_out, training, loop_s = [], {}, {}, {}, {}, {}, {}
    finished: dict[str, list[tuple[list[dict], list[dict], dict]]] = {}  # variant: (progress, evals, eval.json)
    for run in runs:
        progress = _read_csv(run.run_dir / "progress.csv")
        training[(run.variant.name, run.seed)] = training_end(progress, window)
        if progress:
            steps = np.array([int(r["env_steps"]) for r in progress])
            succ = _smooth(np.array([float(r["train_success"]) for r in progress]), window)
            curves.setdefault(run.variant.name, []).append((steps, succ))
        evals = _read_csv(run.run_dir / "eval_during.csv")
        for r in evals:
            held_out.setdefault((run.variant.name, run.seed), {})[int(r["env_steps"])] = float(r["Success"])
        ev = json.loads((run.run_dir / "eval.json").read_text()) if run.done(spec) else None
        for r in evaluations(evals, ev) if ev else evals:  # the final evaluation is the curve's last point
            during.setdefault(run.variant.name, {}).setdefault(int(r["env_steps"]), []).append(r)
        if ev:
            finished.setdefault(run.variant.name, []).append((progress, evals, ev))
            k = len(ev["success_by_episode"])
            values, ci = flat_scores(ev)
            row = {
                "variant": run.variant.name,
                "seed": run.seed,
                "env_steps": ev["env_steps"],
                "n_tasks": ev["n_tasks"],
            }
            run_rows.append(row | values)
            task_ci[(run.variant.name, run.seed)] = ci
            last = progress[-1] if progress else {}
            loop_s[(run.variant.name, run.seed)] = float(last.get("wall_s") or "nan")  # nan: not logged
            held_out.setdefault((run.variant.name, run.seed), {})[ev["env_steps"]] = values["Success"]
    _write_csv(out / "runs.csv", run_rows)
    if run_rows:
        names = [v.name for v in spec.variants]
        (out / "runs.md").write_text(runs_markdown(run_rows, held_out, k, names, training, window))

    summary = _summary_rows(spec, run_rows, task_ci, k)
    _write_csv(out / "summary.csv", summary)
    if summary:
        (out / "summary.md").write_text(summary_markdown(summary, k))
        table = []
        for row in summary:
            mine = [r for r in run_rows if r["variant"] == row["variant"]]
            minutes = [loop_s[(row["variant"], r["seed"])] / 60 for r in mine]
            table.append(row | {"env_steps": float(np.mean([r["env_steps"] for r in mine])), "minutes": minutes})
        (out / "table.md").write_text(results_table(table, k))
    curve_rows = _curve_rows(curves)
    _write_csv(out / "learning_curves.csv", curve_rows)
    during_rows = _during_rows(during)
    _write_csv(out / "error_modes_during.csv", during_rows)
    write_claims(spec.claims_of, spec.claims_against, finished, out)
    from failmem.config import preset
    from failmem.eval.plots import plot_comparison  # matplotlib only when there is something to draw

    plot_comparison(
        [v.name for v in spec.variants],
        preset(spec.preset, spec.env, recipe="paper").env_config,
        spec.eval_tasks,
        spec.eval_during_tasks,
        out,
        summary,
        curve_rows,
        during_rows,
        k,
    )
    return {"runs": len(run_rows), "planned": len(planned), "summary": summary, "k": k}


def _summary_rows(spec: CompareSpec, run_rows: list[dict], task_ci: dict, k: int | None) -> list[dict]:
    """Per variant with a finished run: the mean of each final figure over its seeds and its 95% interval
    (over the seeds; with one seed, the Wilson interval over its held-out tasks)."""
    summary = []
    for v in spec.variants:
        mine = [r for r in run_rows if r["variant"] == v.name]
        if not mine:
            continue
        row = {"variant": v.name, "seeds": len(mine), "interval": "seeds" if len(mine) > 1 else "tasks"}
        for key, _ in summary_columns(k):
            m, lo, hi = mean_ci(r[key] for r in mine)
            if len(mine) == 1:  # one seed: the 95% Wilson interval over its held-out tasks
                lo, hi = task_ci[(v.name, mine[0]["seed"])][key]
            lo, hi = max(lo, 0.0), min(hi, 1.0)  # proportions
            row.update({key: round(m, 4), f"{key}_lo": round(lo, 4), f"{key}_hi": round(hi, 4)})
        summary.append(row)
    return summary


def _curve_rows(curves: dict) -> list[dict]:
    """Per variant and logged env step: the smoothed training success over the seeds that reached it."""
    rows = []
    for name, per_seed in curves.items():
        longest = max(per_seed, key=lambda c: len(c[0]))[0]
        for i, step in enumerate(longest):
            # Every run logs at the same env steps; a run still training enters as far as it got.
            reached = [y[i] for s, y in per_seed if len(s) > i]
            m, lo, hi = mean_ci(reached)
            lo, hi = max(lo, 0.0), min(hi, 1.0)
            rows.append(
                {"variant": name, "env_steps": int(step), "seeds": len(reached), "train_success": round(m, 4)}
                | {"lo": round(lo, 4), "hi": round(hi, 4)}
            )
    return rows


def _during_rows(during: dict) -> list[dict]:
    """Per variant and evaluated env step: the mean of each error mode over the seeds evaluated there."""
    out = []
    for name, by_step in during.items():
        for step in sorted(by_step):
            rows = by_step[step]
            row = {"variant": name, "env_steps": step, "seeds": len(rows)}
            for mode in ERROR_MODES:
                row[mode] = round(mean_ci(float(r[mode]) for r in rows)[0], 4)
            out.append(row)
    return out


def oversubscription(
    backend: str, parallel: int, threads: int, cpus_per_run: float, cpus: int | None = None
) -> str | None:
    """Why the runs would ask for more cores than they hold, or None. Torch threads beyond the cores slow
    every run by far more than their share (on 2 cores, a 2-thread run beside one busy process kept 29% of
    its speed, a 1-thread run all of it: docs/performance.md, "A run that shares the machine")."""
    if backend == "ray":
        if threads > cpus_per_run:
            return (
                f"--threads {threads} torch threads per run on --cpus-per-run {cpus_per_run:g} CPUs per Ray task: "
                f"each run would use more cores than it holds (set --cpus-per-run {threads})"
            )
        return None
    cpus = cpus or os.cpu_count() or 1
    if parallel * threads > cpus:
        return (
            f"--parallel {parallel} x --threads {threads} = {parallel * threads} torch threads on {cpus} cores: "
            f"the runs would slow each other far more than in proportion (use --parallel x --threads <= {cpus})"
        )
    return None
