"""Time to a bar: train a config and stop when its validation curve first meets the bar, then read the test once.

    python benchmarks/time_to_bar.py [--every 250000] [--val-tasks 200] [--bar 0.30,0.60,0.85,0.90,0.90]
        [--end-same 0.05] [--test-tasks 500] [--to-budget] [--out FILE] -- FAILMEM TRAIN FLAGS

trains ``failmem train FLAGS`` (its run directory, its budget as the most it may take), evaluates every
``--every`` env steps on the first ``--val-tasks`` tasks of the env's validation split (the test split is
never read while training), and stops at the first evaluation where success by test episode is at or above
the bar in every episode and EndSame at or below ``--end-same``. Prints one JSON object: the minutes, env
steps, PPO rollouts and gradient steps to the bar (training only, and with the evaluations, whose cost it
reports apart), every evaluation on the way, then the held-out (test) result of the weights that met it, on
``--test-tasks`` tasks, read once. ``--to-budget`` trains on to the budget instead (the whole ``failmem
train`` run): ``met`` is then the first evaluation that met the bar, the minutes and steps those of the
whole run, and the test that of its final weights. Run it alone on the machine: its minutes are the figure
(issue 55).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from run_cli import emit

from failmem.config import parse_train_config
from failmem.envs.base import val_tasks_of
from failmem.runs import RunLog
from failmem.train import Trainer


def meets(summary: dict, bar: list[float], end_same: float) -> bool:
    """Whether an evaluation meets the bar: every episode's success at or above it, EndSame at or below."""
    by_episode = summary["success_by_episode"]
    return all(s >= b for s, b in zip(by_episode, bar)) and summary["error_modes"]["EndSame"] <= end_same


def gradient_steps(cfg, rollouts: int) -> int:
    """Adam steps of ``rollouts`` PPO updates: epochs x minibatches of whole trials per update."""
    per_update = cfg.ppo.epochs * -(-cfg.ppo.num_trials // min(cfg.ppo.minibatch_trials, cfg.ppo.num_trials))
    return rollouts * per_update


def time_to_bar(
    trainer: Trainer, every: int, val_tasks: int, bar, end_same: float, test_tasks: int, to_budget: bool = False
) -> dict:
    """Train ``trainer`` until its validation evaluation meets the bar (``to_budget``: on to the end of its
    budget) or its budget ends (see the module)."""
    cfg = trainer.cfg
    pool = val_tasks_of(trainer.env)
    if not len(pool):
        raise SystemExit(f"--env {cfg.env} has no validation split: this benchmark reads no test task while training")
    resumed = trainer.prepare_run_dir()
    log = RunLog(trainer.run_dir, cfg, quiet=True, resumed=resumed, start_steps=trainer.env_steps)  # progress.csv
    context = None  # the agent's own rule
    train_s = eval_s = 0.0
    evaluations, met = [], None
    next_eval = every
    while trainer.env_steps < cfg.total_steps:
        t0 = time.perf_counter()
        row = trainer.iterate()
        train_s += time.perf_counter() - t0
        log.progress(row)
        if trainer.env_steps < next_eval:
            continue
        next_eval += every
        t0 = time.perf_counter()
        summary = trainer.evaluate(min(val_tasks, len(pool)), cfg.eval.episodes, context, split="val")
        eval_s += time.perf_counter() - t0
        row = {
            "env_steps": trainer.env_steps,
            "rollouts": trainer.rollouts,
            "gradient_steps": gradient_steps(cfg, trainer.rollouts),
            "train_minutes": round(train_s / 60, 2),
            "eval_minutes": round(eval_s / 60, 2),  # the evaluations so far, this one included
            "success_by_episode": [round(s, 3) for s in summary["success_by_episode"]],
            "EndSame": summary["error_modes"]["EndSame"],
        }
        evaluations.append(row)
        print(json.dumps(row), flush=True)
        if met is None and meets(summary, bar, end_same):
            met = row
            if not to_budget:
                break
    log.close()
    trainer.save()
    test = trainer.evaluate(test_tasks, cfg.eval.episodes, context, split="test")
    return {
        "config": {"agent": cfg.agent, "recipe": cfg.recipe, "env": cfg.env, "seed": cfg.seed},
        "bar": {"success_by_episode": bar, "EndSame": end_same, "val_tasks": val_tasks, "every": every},
        "met": met is not None,
        "first_met": met,
        "to_budget": to_budget,
        "env_steps": trainer.env_steps,
        "rollouts": trainer.rollouts,
        "gradient_steps": gradient_steps(cfg, trainer.rollouts),
        "train_minutes": round(train_s / 60, 2),
        "eval_minutes": round(eval_s / 60, 2),
        "minutes": round((train_s + eval_s) / 60, 2),
        "evaluations": evaluations,
        "test": {
            "n_tasks": test["n_tasks"],
            "success_by_episode": test["success_by_episode"],
            "solved_within": test["solved_within"],
            "error_modes": test["error_modes"],
            "meets_bar": meets(test, bar, end_same),
        },
    }


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--every", type=int, default=250_000, help="env steps between validation evaluations")
    p.add_argument("--val-tasks", type=int, default=200)
    p.add_argument("--bar", default="0.30,0.60,0.85,0.90,0.90", help="success by test episode, comma-separated")
    p.add_argument("--end-same", type=float, default=0.05)
    p.add_argument("--test-tasks", type=int, default=500)
    p.add_argument("--to-budget", action="store_true", help="train the whole budget, not only to the bar")
    p.add_argument("--out", type=Path, default=None)
    args, train_flags = p.parse_known_args(argv)
    train_flags = [a for a in train_flags if a != "--"]
    cfg = parse_train_config(train_flags)
    bar = [float(x) for x in args.bar.split(",")]
    trainer = Trainer(cfg, quiet=True)
    result = time_to_bar(trainer, args.every, args.val_tasks, bar, args.end_same, args.test_tasks, args.to_budget)
    emit(result, args.out, indent=2)
    return result


if __name__ == "__main__":
    main()
