"""A user's task without a teacher (tests/corridor.py) trained by each rule: how near its optimum it gets.

    python benchmarks/corridor_rules.py [--recipes paper,label-free] [--agents memory] [--steps 300000]
        [--seed 0] [--threads 1] [--out FILE] [-- FAILMEM TRAIN FLAGS]

For each agent and recipe: ``failmem train --env corridor:make --agent A --recipe R`` for ``--steps`` env
steps (the cpu preset, validation curves every 100k steps), then the held-out evaluation (200 tasks, 5
episodes). Prints one JSON object: per run, success by test episode against the optimum's on the same
tasks, the gap by the third episode, and the minutes (issue 53 part 4: within 0.1 of the optimum by the
third episode, in a few minutes). A benchmark, not a test: its minutes depend on the machine.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the user's module, as a user's package would be importable

import corridor  # noqa: E402
from run_cli import emit  # noqa: E402

from failmem.config import parse_train_config  # noqa: E402
from failmem.train import Trainer  # noqa: E402


def train_one(agent: str, recipe: str, steps: int, seed: int, threads: int, run_dir: Path, extra: list[str]) -> dict:
    flags = ["--env", "corridor:make", "--agent", agent, "--recipe", recipe, "--total-steps", str(steps)]
    flags += ["--seed", str(seed), "--threads", str(threads), "--run-dir", str(run_dir), "--eval.tasks", "200"]
    flags += ["--eval-every-steps", "100000", "--eval-during-tasks", "100", *extra]
    cfg = parse_train_config(flags)
    start = time.perf_counter()
    trainer = Trainer(cfg, quiet=True)
    summary = trainer.run()
    best = corridor.optimal_curve(trainer.env.test_tasks[: cfg.eval.tasks], cfg.eval.episodes)  # the tasks it read
    got = summary["success_by_episode"]
    return {
        "agent": agent,
        "recipe": recipe,
        "env_steps": trainer.env_steps,
        "minutes": round((time.perf_counter() - start) / 60, 2),
        "success_by_episode": [round(s, 3) for s in got],
        "optimum": [round(s, 3) for s in best],
        "gap_ep3": round(best[2] - got[2], 3),
        "solved_within": [round(s, 3) for s in summary["solved_within"]],
        "error_modes": summary["error_modes"],
    }


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--recipes", default="paper,label-free")
    p.add_argument("--agents", default="memory")
    p.add_argument("--steps", type=int, default=300_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--runs", type=Path, default=None, help="where the run directories go (default: a temporary one)")
    p.add_argument("--out", type=Path, default=None)
    args, extra = p.parse_known_args(argv)
    extra = [a for a in extra if a != "--"]
    runs = args.runs or Path(tempfile.mkdtemp())
    results = []
    for agent in args.agents.split(","):
        for recipe in args.recipes.split(","):
            run_dir = runs / f"{agent}-{recipe}-s{args.seed}"
            results.append(train_one(agent, recipe, args.steps, args.seed, args.threads, run_dir, extra))
            print(json.dumps(results[-1]), flush=True)
    out = {"runs": results, "extra_flags": extra}
    emit(out, args.out, indent=2)
    return out


if __name__ == "__main__":
    main()
