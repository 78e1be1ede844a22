"""Training rollouts of a run's checkpoint with its weights frozen: how much of the rollout-to-rollout
swing of the training return is the tasks drawn, and how much is the policy? (a diagnostic)

    python benchmarks/archive/fixed_weight_rollouts.py RUN_DIR [--rollouts 6] [--threads 1]

First it draws fresh tasks for each rollout (as training does, banks as saved, not written); then it
repeats one draw of tasks. For each rollout it prints the mean trial return and how many of the B trials
returned more than 5 (more than one goal hit).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/, for run_cli

from run_cli import emit, parse, run_parser  # noqa: E402

from failmem.algos.agents import NetAgent
from failmem.train import trainer_from_run
from failmem.trials import run_trials


def main():
    p = run_parser(__doc__)
    p.add_argument("--rollouts", type=int, default=6)
    args = parse(p)
    trainer = trainer_from_run(args.run_dir)
    cfg = trainer.cfg
    b, t = cfg.ppo.num_trials, cfg.ppo.trial_steps

    def rollout(tasks):
        memory = [bank.read(tasks, trainer.env.render_states) for bank in trainer.banks]
        batch = run_trials(trainer.env, NetAgent(trainer.net, b, t, trainer.gen), tasks, t, memory)
        ret = batch.rewards.sum(0)
        return {"mean_trial_return": round(float(ret.mean()), 3), "trials_over_5": int((ret > 5).sum())}

    out = {"run": str(args.run_dir), "env_steps": trainer.env_steps, "trials": b, "fresh_tasks": [], "same_tasks": []}
    for _ in range(args.rollouts):
        out["fresh_tasks"].append(rollout(trainer.sampler.choice(trainer.env.train_tasks, b)))
    tasks = trainer.sampler.choice(trainer.env.train_tasks, b)
    for _ in range(args.rollouts):
        out["same_tasks"].append(rollout(tasks))
    emit(out, args.out)


if __name__ == "__main__":
    main()
