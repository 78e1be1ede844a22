"""What does a trained agent take from its memory bank? (a diagnostic)

    python benchmarks/bank_ablation.py RUN_DIR [--tasks 512] [--threads 1]

Runs training trials of a run's checkpoint, weights frozen, banks as saved and not written, on the same
training tasks three ways: with each task's own bank, with an empty bank, and with the bank of another
task (the snapshots shuffled across trials). Own >> shuffled means the agent reads what is in its bank;
shuffled ~ own >> empty means it only needs *some* bank (a distribution shift between an empty and a
filled bank, which the evaluation meets at every first episode). An agent with several banks (Memory
S&F) also runs with each bank emptied alone (``empty_failures_bank``, ``empty_successes_bank``). For an
agent without banks it runs the "own" condition only, as a reference. Prints one JSON object: per condition the
mean trial return, the success rate of ended episodes and of the trial's first episode.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from run_cli import emit, parse, run_parser

from failmem.algos.agents import NetAgent
from failmem.memory.bank import MemoryRead
from failmem.train import trainer_from_run
from failmem.trials import Outcome, run_trials


def first_episode_success(batch) -> float:
    first = {}
    for b, _, _, outcome in batch.episodes():
        first.setdefault(b, outcome == Outcome.SUCCESS)
    return float(np.mean(list(first.values())))


def main():
    args = parse(run_parser(__doc__, tasks=512))
    trainer = trainer_from_run(args.run_dir)
    cfg = trainer.cfg
    b, t = cfg.ppo.num_trials, cfg.ppo.trial_steps
    rng = np.random.default_rng(0)
    if trainer.banks:
        stored = [tid for tid in trainer.env.train_tasks if trainer.banks[0].count(tid) > 0]
    else:  # an agent without banks: only the "own" condition, for reference
        stored = list(trainer.env.train_tasks)
    tasks_all = rng.choice(stored, (args.tasks // b, b), replace=False)

    def shuffled(read: MemoryRead) -> MemoryRead:
        return read.index(np.roll(np.arange(read.slot_mask.shape[0]), 1))  # trial b gets trial b-1's bank

    def empty(read: MemoryRead) -> MemoryRead:
        out = read.index(slice(None))
        return dataclasses.replace(out, step_mask=np.zeros_like(out.step_mask), slot_mask=np.zeros_like(out.slot_mask))

    out = {"run": str(args.run_dir), "env_steps": trainer.env_steps, "tasks": int(tasks_all.size)}

    def keep(read: MemoryRead) -> MemoryRead:
        return read

    # Per condition, one change per bank. With several banks (Memory S&F), also each bank emptied alone.
    n_banks = len(trainer.banks)
    conditions = [("own", [keep] * n_banks)]
    if n_banks:
        conditions += [("empty", [empty] * n_banks), ("shuffled", [shuffled] * n_banks)]
    if n_banks > 1:
        for i, bank in enumerate(trainer.banks):
            conditions.append((f"empty_{bank.admit}_bank", [empty if j == i else keep for j in range(n_banks)]))
    for name, changes in conditions:
        torch.manual_seed(0)
        gen = torch.Generator().manual_seed(0)
        rets, succ, first = [], [], []
        for tasks in tasks_all:
            reads = [bank.read(tasks, trainer.env.render_states) for bank in trainer.banks]
            memory = [change(read) for change, read in zip(changes, reads)]
            batch = run_trials(trainer.env, NetAgent(trainer.net, b, t, gen), tasks, t, memory)
            rets.append(batch.trial_return())
            succ.append(batch.success_rate())
            first.append(first_episode_success(batch))
        out[name] = {
            "trial_return": round(float(np.mean(rets)), 3),
            "success": round(float(np.mean(succ)), 3),
            "first_episode_success": round(float(np.mean(first)), 3),
        }
    emit(out, args.out)


if __name__ == "__main__":
    main()
