"""``failmem compare``: agents x seeds on one env and preset, trained side by side, into one results folder.

A comparison is a :class:`CompareSpec` (the paper's figures at CPU scale are named specs in ``SPECS``). Each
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
    OUT/runs.md                      per run: the final evaluation, the later success after a failed first
                                     test episode, held-out Success at every evaluation during training, and
                                     the training statistics of its last ``window`` rollouts (progress.csv)
    OUT/learning_curves.csv          per variant and env step: training success, mean and 95% interval
    OUT/error_modes_during.csv       per variant and env step: the error modes on held-out tasks (the
                                     evaluations during training, then each finished run's final one)
    OUT/claims.md, OUT/claims.json   the paper's claims C1, C3, C4 of ``claims_of`` against each baseline in
                                     ``claims_against``, marked held / not held / not decided
                                     (:mod:`failmem.eval.claims`)
    OUT/learning_curves.png, OUT/success_by_episode.png, OUT/error_modes.png
"""

from __future__ import annotations

import csv
import json
import os
import sys
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from failmem.errors import ConfigError, RunsFailed, check_choice
from failmem.eval.metrics import ERROR_MODES, evaluations, flat_scores, mean_ci, summary_columns
from failmem.eval.report import runs_markdown, summary_markdown, training_end


@dataclass(frozen=True)
class Variant:
    """One compared agent: a name, the ``--agent`` and any further ``failmem train`` flags."""

    name: str
    agent: str
    args: tuple[str, ...] = ()
    total_steps: int | None = None
    """This variant's env-step budget; None: the spec's (``--total-steps`` on the command line sets every
    variant's)."""


@dataclass(frozen=True)
class CompareSpec:
    """A comparison: variants x seeds, the same env, preset and env-step budget for all."""

    variants: tuple[Variant, ...]
    seeds: tuple[int, ...] = (0, 1, 2)
    env: str = "gridworld"
    preset: str = "cpu-paper-rule"
    """Every spec measured before 2026-12-17 ran on what is now ``cpu-paper-rule`` (then ``cpu``): its
    variants name the options beyond the paper they add."""
    total_steps: int = 1_000_000
    eval_every_steps: int = 250_000
    """Held-out evaluations during training (the error modes over training)."""
    eval_during_tasks: int = 200
    eval_tasks: int = 500
    """Held-out tasks of the final evaluation."""
    extra_args: tuple[str, ...] = ()
    """Flags given to every run."""
    description: str = ""
    claims_of: str | None = "memory"
    """The variant whose claims against the baselines (``failmem.eval.claims``: C1, C3, C4) go to claims.md;
    None: no claims."""
    claims_against: tuple[str, ...] = ("snail", "rl2")
    """The baselines of those claims, each trained the paper's way like ``claims_of``."""


PAPER_GRIDWORLD = (
    Variant("memory", "memory"),
    Variant("snail", "snail"),
    Variant("snail-cat", "snail-cat"),
    Variant("ppo-finetune", "ppo-finetune"),
    Variant("ppo-finetune-attn", "ppo-finetune-attn"),
    Variant("memory-sf", "memory-sf"),
    Variant("memory-sf-mix", "memory-sf-mix"),
    Variant("rl2", "rl2"),
    Variant("memory-L80", "memory", ("--memory.length", "80")),
)

#: The auxiliary heads of issue 15: the goal's colour from the trunk and the failed block from v_tau.
AUX = ("--ppo.goal-coef", "0.5", "--ppo.hit-coef", "0.5")
#: Training as it is tested (docs/presets.md, "Training beyond the paper").
TESTED = ("--memory.write", "episode", "--train-context", "episode")
#: The CPU preset of the evening of 2026-12-18 (before the distillation), as flags over the paper's rule.
UNTRIED_LR5E4 = (*TESTED, *AUX, "--ppo.path-coef", "0.5", "--ppo.path-target", "untried", "--ppo.lr", "5e-4")

SPECS: dict[str, CompareSpec] = {
    "gridworld-cpu": CompareSpec(
        PAPER_GRIDWORLD,
        total_steps=3_000_000,
        eval_every_steps=1_000_000,
        description="the paper's Figures 3, 4a, 4b and 6 on the gridworld at the CPU preset "
        "(27 runs of 3M steps, held-out error modes at 1M, 2M and 3M: about 12 hours of this 2-core "
        "machine, two at a time; resumable)",
    ),
    "gridworld-paper": CompareSpec(
        PAPER_GRIDWORLD,
        preset="paper",
        total_steps=100_000_000,
        eval_every_steps=10_000_000,
        description="the paper's gridworld comparison at its own scale: the paper preset (64x64 pixels, "
        "IMPALA-CNN, 40,000 training tasks), 9 agents x 3 seeds, 100M steps each, for a cluster "
        "(--backend ray, docs/scaling.md)",
    ),
    "gridworld-cpu-speed": CompareSpec(
        (Variant("memory", "memory"), Variant("snail", "snail")),
        total_steps=3_000_000,
        eval_every_steps=1_000_000,
        description="the learning check of the faster training loop (docs/performance.md): the memory agent "
        "with 3 seeds and SNAIL with seed 0 at the CPU preset, 3M steps, against gridworld-cpu's runs "
        "(run with --variants memory --seeds 0,1,2 and --variants snail --seeds 0)",
    ),
    "gridworld-8x8": CompareSpec(
        (
            Variant("memory", "memory"),
            Variant("memory-tested", "memory", TESTED),
            Variant("snail", "snail"),
            Variant("rl2", "rl2"),  # issue 15, part 2: memory against SNAIL and RL^2, each the paper's way
            Variant(
                "memory-tested-aux",
                "memory",
                (*TESTED, *AUX),
            ),
            Variant("memory-aux", "memory", AUX),
            Variant(
                "memory-tested-hit",
                "memory",
                (*TESTED, "--ppo.hit-coef", "0.5"),
            ),
            Variant(
                "memory-tested-aux-lr5e-4",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4"),
            ),
            Variant(
                "memory-tested-aux-lr5e-4-path",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4", "--ppo.path-coef", "0.5"),
            ),
            Variant(
                "memory-tested-aux-lr5e-4-anneal",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4", "--ppo.anneal-lr"),
            ),
            Variant(
                "memory-tested-aux-lr5e-4-10M",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4"),
                total_steps=10_000_000,
            ),
            Variant(
                "memory-tested-aux-lr5e-4-trunk2",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4", "--model.trunk-layers", "2"),
            ),
            Variant(
                "memory-tested-aux-lr5e-4-trunk2-anneal-10M",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4", "--model.trunk-layers", "2", "--ppo.anneal-lr"),
                total_steps=10_000_000,
            ),
            Variant(
                "memory-tested-aux-lr5e-4-film",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4", "--model.read-film"),
            ),
            Variant(
                "memory-tested-aux-lr5e-4-forget0.25",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4", "--memory.forget", "0.25"),
            ),
            Variant(
                "memory-tested-aux-lr5e-4-forget0.1",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4", "--memory.forget", "0.1"),
            ),
            Variant(
                "memory-tested-aux-lr5e-4-gamma0.99",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4", "--ppo.gamma", "0.99"),
            ),
            Variant(
                "memory-tested-aux-lr1e-3",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "1e-3"),
            ),
            Variant(
                "memory-tested-aux-lr1e-3-pool",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "1e-3", "--model.read-pool", "max"),
            ),
        ),
        total_steps=5_000_000,
        eval_every_steps=1_000_000,
        extra_args=("--gridworld.size", "8"),
        description="the ladder's first rung of the paper's central result (issue 15): the 8x8 grid with 3 "
        "blocks, the memory agent trained by the paper's rule and as it is tested, against SNAIL, 5M steps",
    ),
    "gridworld-cpu-tested": CompareSpec(
        (
            Variant("memory", "memory"),
            Variant(
                "memory-tested-aux",
                "memory",
                (*TESTED, *AUX),
            ),
            Variant(
                "memory-tested-aux-lr1e-3",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "1e-3"),
            ),
            Variant(
                "memory-tested-aux-lr5e-4",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4"),
            ),
            Variant(
                "memory-tested-aux-gamma0.99",
                "memory",
                (*TESTED, *AUX, "--ppo.gamma", "0.99"),
            ),
            Variant(
                "memory-tested-aux-path",
                "memory",
                (*TESTED, *AUX, "--ppo.path-coef", "0.5"),
            ),
            Variant(  # the CPU preset with 2 optimiser epochs instead of 3: a faster loop, is it as good?
                "memory-tested-aux-path-epochs2",
                "memory",
                (*TESTED, *AUX, "--ppo.path-coef", "0.5", "--ppo.epochs", "2"),
            ),
            Variant(  # the CPU preset with the path head weighted 1.0 instead of 0.5
                "memory-tested-aux-path1",
                "memory",
                (*TESTED, *AUX, "--ppo.path-coef", "1.0"),
            ),
            Variant(  # the CPU preset with the learning rate 5e-4 (8x8's) instead of 2.5e-4
                "memory-tested-aux-path-lr5e-4",
                "memory",
                (*TESTED, *AUX, "--ppo.path-coef", "0.5", "--ppo.lr", "5e-4"),
            ),
            Variant(  # the CPU preset with the path head's label the oracle's move (the nearest untried block)
                "memory-tested-aux-untried",
                "memory",
                (*TESTED, *AUX, "--ppo.path-coef", "0.5", "--ppo.path-target", "untried"),
            ),
            Variant(  # lr 5e-4 with the path head's label the oracle's move (the default until the distillation)
                "memory-tested-aux-untried-lr5e-4",
                "memory",
                UNTRIED_LR5E4,
            ),
            Variant(  # the default since 2026-12-18 (night): the path head distilled into the policy (KL weight 0.5)
                "memory-tested-aux-untried-lr5e-4-distil0.5",
                "memory",
                (*UNTRIED_LR5E4, "--ppo.distil-coef", "0.5"),
            ),
        ),
        total_steps=6_000_000,
        eval_every_steps=1_000_000,
        description="issue 15 on the 16x16 grid at the CPU preset's budget (6M steps): the memory agent trained "
        "by the paper's rule against trained as it is tested with the auxiliary heads (goal, hit and, in the "
        "-path and -untried variants, a path head: the way to the goal, or in -untried the oracle's move to the "
        "nearest block not shown to be a trap; memory-tested-aux-untried-lr5e-4-distil0.5, which also distils the path "
        "head into the policy, is the default `failmem train`)",
    ),
    "gridworld-recovery": CompareSpec(
        (
            Variant("memory", "memory"),  # the default `failmem train`
            Variant("snail", "snail"),
            Variant("rl2", "rl2"),
            Variant("snail-cat", "snail-cat"),
            Variant("memory-nogoal", "memory", ("--ppo.goal-coef", "0")),
        ),
        preset="cpu",
        total_steps=6_000_000,
        eval_every_steps=1_000_000,
        description="issue 37: who recovers on the 16x16 grid at the default's sizes and 6M steps when every "
        "agent gets the recovery training (the cpu preset, config.RECOVERY_TRAINING) as far as it applies: "
        "memory (the default) gets all of it; snail and rl2 get the goal head, the path head (the oracle's move "
        "given the trial's own failures, which their context holds), its distillation into the policy, lr 5e-4 and "
        "their test context (the whole trial: the same as the paper's), but no hit head and no bank writes (no "
        "memory reader, no bank); snail-cat gets the goal and path heads, the distillation and lr 5e-4, but keeps "
        "the paper's context and bank rule (its bank is the start of its context, which a per-episode context or "
        "per-episode bank writes would cut) and has no hit head (no reader); memory-nogoal is the default without "
        "the goal head, the only label computed from hidden state",
        claims_against=("snail", "rl2"),
    ),
    "smoke": CompareSpec(
        (
            Variant("memory", "memory"),
            Variant("snail", "snail"),
            Variant("memory-L20", "memory", ("--memory.length", "20")),
        ),
        seeds=(0, 1),
        preset="smoke",
        total_steps=160,
        eval_every_steps=80,
        eval_during_tasks=8,
        eval_tasks=16,
        description="a tiny comparison that checks the pipeline in seconds",
    ),
}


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

    from failmem.cli import parse_train_config
    from failmem.config import validate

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
) -> list[Run]:
    """Train every unfinished run on the backend (``parallel`` at a time locally). Returns the runs that
    failed, each reported with the end of its log."""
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
    by_name = {r.name: r for r in runs}
    return [by_name[f.name] for f in failures]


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
    run_rows, curves, during, task_ci, held_out, training = [], {}, {}, {}, {}, {}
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
            held_out.setdefault((run.variant.name, run.seed), {})[ev["env_steps"]] = values["Success"]
    _write_csv(out / "runs.csv", run_rows)
    if run_rows:
        names = [v.name for v in spec.variants]
        (out / "runs.md").write_text(runs_markdown(run_rows, held_out, k, names, training, window))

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
    _write_csv(out / "summary.csv", summary)
    if summary:
        (out / "summary.md").write_text(summary_markdown(summary, k))

    curve_rows = []
    for name, per_seed in curves.items():
        longest = max(per_seed, key=lambda c: len(c[0]))[0]
        for i, step in enumerate(longest):
            # Every run logs at the same env steps; a run still training enters as far as it got.
            reached = [y[i] for s, y in per_seed if len(s) > i]
            m, lo, hi = mean_ci(reached)
            lo, hi = max(lo, 0.0), min(hi, 1.0)
            curve_rows.append(
                {
                    "variant": name,
                    "env_steps": int(step),
                    "seeds": len(reached),
                    "train_success": round(m, 4),
                    "lo": round(lo, 4),
                    "hi": round(hi, 4),
                }
            )
    _write_csv(out / "learning_curves.csv", curve_rows)

    during_rows = []
    for name, by_step in during.items():
        for step in sorted(by_step):
            rows = by_step[step]
            row = {"variant": name, "env_steps": step, "seeds": len(rows)}
            for mode in ERROR_MODES:
                row[mode] = round(mean_ci(float(r[mode]) for r in rows)[0], 4)
            during_rows.append(row)
    _write_csv(out / "error_modes_during.csv", during_rows)
    write_claims(spec, finished, out)
    from failmem.config import preset
    from failmem.eval.plots import plot_comparison  # matplotlib only when there is something to draw

    plot_comparison(
        [v.name for v in spec.variants],
        preset(spec.preset, spec.env).env_config,
        spec.eval_tasks,
        spec.eval_during_tasks,
        out,
        summary,
        curve_rows,
        during_rows,
        k,
    )
    return {"runs": len(run_rows), "planned": len(planned), "summary": summary, "k": k}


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


def write_claims(spec: CompareSpec, finished: dict[str, list[tuple[list[dict], list[dict], dict]]], out: Path) -> None:
    """claims.md and claims.json: ``spec.claims_of`` against each of ``spec.claims_against`` with finished runs,
    over the env steps every one of those runs reached."""
    from failmem.eval.claims import claims_markdown, judge, seed_numbers

    against = [name for name in spec.claims_against if finished.get(name)]
    if spec.claims_of is None or not finished.get(spec.claims_of) or not against:
        return
    compared = [spec.claims_of, *against]
    horizon = min(ev["env_steps"] for name in compared for _, _, ev in finished[name])
    numbers = {name: [seed_numbers(*run, horizon) for run in finished[name]] for name in compared}
    by_baseline = {name: judge(numbers[spec.claims_of], numbers[name]) for name in against}
    final_steps = [n["final_env_steps"] for name in compared for n in numbers[name]]
    (out / "claims.md").write_text(claims_markdown(spec.claims_of, by_baseline, horizon, final_steps))
    (out / "claims.json").write_text(
        json.dumps(
            {
                "ours": spec.claims_of,
                "horizon_env_steps": horizon,
                "per_seed": numbers,
                "parts": {name: [asdict(p) for p in parts] for name, parts in by_baseline.items()},
            },
            indent=2,
        )
    )


def compare_command(
    spec: str = "gridworld-cpu",
    out: Path | None = None,
    variants: str | None = None,
    seeds: str | None = None,
    total_steps: int | None = None,
    env: str | None = None,
    parallel: int = 2,
    threads: int = 1,
    backend: str = "local",
    address: str | None = None,
    cpus_per_run: float = 1.0,
    gpus_per_run: float = 0.0,
    aggregate_only: bool = False,
    finished_only: bool = False,
    quiet: bool = False,
) -> dict:
    """Train agents x seeds side by side and aggregate their results into one folder (resumable).

    Args:
        spec: a named comparison: gridworld-cpu (the paper's gridworld figures at the CPU preset) or smoke.
        out: the results folder (default: runs/compare-SPEC).
        variants: comma-separated subset of the spec's variants (default: all).
        seeds: comma-separated seeds (default: the spec's).
        total_steps: env steps per run (default: the spec's); raising it later extends finished runs.
        env: the environment of every run instead of the spec's: a built-in name, ``package.module:factory``
            or an entry point of the ``failmem.envs`` group (docs/tasks.md).
        parallel: runs trained at once (with ``--backend ray`` and no address: the local Ray instance gets
            parallel * cpus_per_run CPUs).
        threads: torch threads per run.
        backend: ``local`` (subprocesses on this machine) or ``ray`` (a Ray task per run; ``pip install -e
            '.[ray]'``; docs/scaling.md). Either trains the same runs into the same folder.
        address: the Ray cluster to join (``ray://HOST:10001`` or ``auto``); default: a local instance.
            The run directories must be on storage every node can read (``--out`` on a shared file system).
        cpus_per_run: CPUs each Ray task holds.
        gpus_per_run: GPUs each Ray task holds (with ``--device cuda`` among the spec's flags, or ``auto``).
        aggregate_only: only rebuild the tables and plots from what the runs have written.
        finished_only: leave the runs still training out of the curves too, so that the folder can be rebuilt
            from its finished runs alone (what to commit while some runs are still training).
        quiet: no progress lines.

    The tables and plots cover every run of the spec in the folder (its variants, and its seeds with
    ``seeds``), not only the ones trained by this call.
    """
    if spec not in SPECS:
        raise ConfigError(f"--spec must be one of {', '.join(SPECS)} (got {spec!r})")
    if parallel < 1 or threads < 1:
        raise ConfigError(f"--parallel and --threads must be positive (got {parallel}, {threads})")
    from failmem.experiments.backends import BACKENDS

    check_choice("--backend", backend, BACKENDS)
    if cpus_per_run <= 0 or gpus_per_run < 0:
        raise ConfigError(
            f"--cpus-per-run must be positive and --gpus-per-run not negative (got {cpus_per_run}, {gpus_per_run})"
        )
    if backend == "local" and (address is not None or gpus_per_run > 0):
        raise ConfigError("--address and --gpus-per-run are options of --backend ray")
    warning = oversubscription(backend, parallel, threads, cpus_per_run)
    if warning and not aggregate_only:
        print(f"warning: {warning}", file=sys.stderr)
    chosen = select(SPECS[spec], variants, seeds, total_steps)
    if env is not None:
        from failmem.envs.registry import check_env_name

        check_env_name(env)  # before any run starts: a bad name is one line now, not one per run later
        chosen = replace(chosen, env=env)
    whole = replace(chosen, variants=SPECS[spec].variants, seeds=tuple(sorted({*SPECS[spec].seeds, *chosen.seeds})))
    out = Path(out) if out is not None else Path("runs") / f"compare-{spec}"
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.json").write_text(json.dumps({"spec": spec, **asdict(whole)}, indent=2, default=str))
    failed = (
        []
        if aggregate_only
        else run_all(chosen, out, parallel, threads, quiet, backend, address, cpus_per_run, gpus_per_run)
    )
    result = aggregate(whole, out, finished_only=finished_only)
    result["failed"] = [r.name for r in failed]
    if not quiet:
        from failmem.eval.report import print_comparison

        print_comparison(result["summary"], result["k"])
        print(f"results: {out} ({result['runs']} of {result['planned']} runs finished)")
    if failed:
        raise RunsFailed(f"{len(failed)} runs failed: {', '.join(r.name for r in failed)} (their train.log says why)")
    return result
