"""Minibatches of K-episode trials, random against by length, on one rollout of a trained run.

    python benchmarks/minibatch_fill.py RUN_DIR [--repeats 3] [--threads 1] [--out FILE]

Loads the run's latest checkpoint, collects one training rollout and runs the PPO update on it
``--repeats`` times each way, alternately from the same weights and optimiser state: with random
minibatches of ``--ppo.minibatch-trials`` trials (the default) and with ``--ppo.minibatch-by-length``.
A minibatch is computed over its longest trial's steps; ``fill`` is the share of the computed steps that
lie inside a trial (the rest is padding), averaged over 50 draws of one epoch's minibatches. Prints one
JSON object: the rollout's trial lengths (percentiles), each way's fill and update seconds, their
medians' ratio. Only runs with ``--ppo.trial-episodes`` have trials of different lengths.
"""

from __future__ import annotations

import copy
import statistics
import time

import numpy as np
import torch
from run_cli import emit, parse, run_parser

from failmem.algos.ppo import minibatch_indices
from failmem.runs import find_checkpoint
from failmem.train import trainer_from_run


def fill(lengths: torch.Tensor, mb: int, by_length: bool, draws: int = 50) -> float:
    """Share of the steps computed (each minibatch over its longest trial) that lie inside a trial."""
    gen = torch.Generator().manual_seed(0)
    computed = [
        sum(
            int(lengths[i].max()) * len(i)
            for i in minibatch_indices(len(lengths), mb, gen, lengths if by_length else None)
        )
        for _ in range(draws)
    ]
    return int(lengths.sum()) / float(np.mean(computed))


def main() -> dict:
    p = run_parser(__doc__)
    p.add_argument("--repeats", type=int, default=3)
    args = parse(p)
    trainer = trainer_from_run(find_checkpoint(args.run_dir))
    if trainer.cfg.ppo.trial_episodes <= 0:
        raise SystemExit(f"{args.run_dir} trains on trials of --ppo.trial-steps steps: all have the same length")
    data = trainer.rollout_tensors(trainer.collect())
    lengths = data.valid.sum(0)
    weights = copy.deepcopy(trainer.net.state_dict())
    optimiser = copy.deepcopy(trainer.ppo.optimizer.state_dict())
    seconds: dict[str, list[float]] = {"random": [], "by_length": []}
    for rep in range(args.repeats):
        for way in seconds:
            trainer.net.load_state_dict(weights)
            trainer.ppo.optimizer.load_state_dict(optimiser)
            trainer.ppo.cfg.minibatch_by_length = way == "by_length"
            t0 = time.perf_counter()
            trainer.ppo.update(data, torch.Generator().manual_seed(rep))
            seconds[way].append(round(time.perf_counter() - t0, 3))
    mb = trainer.cfg.ppo.minibatch_trials
    result = {
        "run_dir": str(args.run_dir),
        "env_steps": trainer.env_steps,
        "trials": len(lengths),
        "minibatch_trials": mb,
        "valid_steps": int(lengths.sum()),
        "length_percentiles_10_50_90_100": np.percentile(lengths.numpy(), [10, 50, 90, 100]).tolist(),
        "threads": torch.get_num_threads(),
    }
    for way, secs in seconds.items():
        result[way] = {"fill": round(fill(lengths, mb, way == "by_length"), 3), "update_s": secs}
    result["update_speedup"] = round(statistics.median(seconds["random"]) / statistics.median(seconds["by_length"]), 2)
    emit(result, args.out, indent=2)
    return result


if __name__ == "__main__":
    main()
