"""Where does a trained run's evaluation spend its time? (a diagnostic)

    python benchmarks/profile_eval.py RUN_DIR [--tasks 10] [--episodes 5] [--threads 1] [--top 12]

Runs the held-out evaluation of ``failmem eval RUN_DIR`` under cProfile and prints one JSON object: the
wall time, and the cumulative seconds and share of the evaluation of the failmem functions that take the
most of it (``module:function``). For the PPO-finetune agents it splits the time between the per-task
fine-tuning (``finetune:_finetune``) and acting (``finetune:act``).
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import time
from pathlib import Path

import torch

from failmem.report.trained import evaluate_checkpoint


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--tasks", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--top", type=int, default=12)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    profiler = cProfile.Profile()
    start = time.perf_counter()
    profiler.enable()
    summary = evaluate_checkpoint(args.run_dir, args.tasks, args.episodes, context=None, device="cpu")
    profiler.disable()
    wall = time.perf_counter() - start
    stats = pstats.Stats(profiler).stats  # (file, line, name) -> (calls, primitive calls, tottime, cumtime, ...)
    ours = {}
    for (path, _, name), (_, _, _, cumulative, _) in stats.items():
        if "/failmem/" in path:
            key = f"{Path(path).stem}:{name}"
            ours[key] = max(ours.get(key, 0.0), cumulative)
    if "trained:evaluate_policy" not in ours:  # the profile must hold the evaluation, or the shares mean nothing
        raise SystemExit("the profile has no failmem.report.trained.evaluate_policy: was the evaluation renamed?")
    total = ours["trained:evaluate_policy"]
    top = sorted(ours.items(), key=lambda item: -item[1])[: args.top]
    print(
        json.dumps(
            {
                "run": str(args.run_dir),
                "agent": summary["agent"],
                "tasks": args.tasks,
                "episodes": args.episodes,
                "wall_s": round(wall, 2),
                "evaluate_policy_s": round(total, 2),
                "top": {key: {"s": round(s, 2), "share": round(s / total, 3)} for key, s in top},
            }
        )
    )


if __name__ == "__main__":
    main()
