"""Every kept checkpoint of a run, on the same held-out tasks (issue 15: how far one run's result moves).

    python benchmarks/eval_checkpoints.py RUN_DIR [--tasks 500] [--threads 1] [--from-step 0] [--out FILE.json]

The test protocol (``failmem eval``: greedy actions, K episodes, an empty bank at the start) on each
``checkpoints/step_*.pt`` of the run from ``--from-step`` on, in order of env steps, plus ``latest.pt`` when
it is newer than every kept one. Prints one line per checkpoint, then one line of JSON keyed by env steps
(with ``--out``, written there, indented): success by test episode, the error modes and the 95% interval of Success over
tasks. Two checkpoints 1M steps apart of one run can differ by more than that interval (the 8x8 grid:
0.702 and 0.788 at 8M and 9M, 0.690 at 10M), so a single final figure is read with the spread of its
neighbours beside it.
"""

from __future__ import annotations

import re
from pathlib import Path

from run_cli import emit, parse, run_parser

from failmem.errors import ConfigError
from failmem.report.trained import evaluate_checkpoint
from failmem.runs import load_checkpoint

KEPT = re.compile(r"step_(\d+)\.pt$")


def kept_checkpoints(run_dir: Path, from_step: int = 0) -> list[tuple[int, Path]]:
    """(env steps, path) of the run's checkpoints from ``from_step`` on, oldest first; ``latest.pt`` joins
    when no kept checkpoint has its step. ConfigError for a directory without checkpoints."""
    folder = Path(run_dir) / "checkpoints"
    found = sorted((int(m.group(1)), p) for p in folder.glob("step_*.pt") if (m := KEPT.search(p.name)))
    latest = folder / "latest.pt"
    if latest.is_file():
        step = int(load_checkpoint(latest)["env_steps"])
        if step not in {s for s, _ in found}:
            found.append((step, latest))
    found = [(s, p) for s, p in found if s >= from_step]
    if not found:
        raise ConfigError(f"{run_dir} has no checkpoint from step {from_step} on (looked in {folder})")
    return found


def main():
    p = run_parser(__doc__, tasks=500)
    p.add_argument("--from-step", type=int, default=0, help="skip checkpoints before this many env steps")
    args = parse(p)
    try:
        found = kept_checkpoints(args.run_dir, args.from_step)
    except ConfigError as e:
        raise SystemExit(str(e)) from None
    result = {}
    for step, path in found:
        s = evaluate_checkpoint(path, tasks=args.tasks, episodes=5, context=None, device="cpu")
        result[str(step)] = {
            "checkpoint": path.name,
            "success_by_episode": s["success_by_episode"],
            "error_modes": s["error_modes"],
            "n_tasks": s["n_tasks"],
            "Success_ci95": s["error_modes_ci95"]["Success"],
        }
        by_ep = " / ".join(f"{x:.3f}" for x in s["success_by_episode"])
        modes = ", ".join(f"{k} {v:.3f}" for k, v in s["error_modes"].items())
        print(f"{step:>11,d}  {by_ep}  ({modes})", flush=True)
    emit(result, args.out, indent=1)


if __name__ == "__main__":
    main()
