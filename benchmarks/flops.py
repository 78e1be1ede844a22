"""FLOPs per env step of a training preset, and the ratio of the measured speed to this CPU's matmul peak.

    python benchmarks/flops.py --preset cpu [--agent memory] [--steps-per-s 3000]

Counts with torch.utils.flop_counter (matmuls and convolutions; elementwise ops are not counted) over one
real update of the preset, with the bank filled as in a run that has trained a while (every task's bank
full), then divides by the env steps. The rollout's count is that of one forward pass over the same
trials (the incremental path does the same matmuls, step by step; the counter cannot hook the no-grad
rollout itself). The matmul peak is measured here, fp32 and bf16,
with the same thread count.
"""

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

from failmem.bench import fill_banks
from failmem.config import parse_train_config
from failmem.train import Trainer


def matmul_peak(dtype, n=2048, reps=10) -> float:
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    a @ b
    start = time.perf_counter()
    for _ in range(reps):
        a @ b
    return 2 * n**3 * reps / (time.perf_counter() - start)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--agent", default="memory")
    parser.add_argument("--steps-per-s", type=float, default=None, help="measured env-steps/s to compare with the peak")
    args = parser.parse_args()
    cfg = parse_train_config(["--preset", args.preset, "--agent", args.agent])
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(replace(cfg, run_dir=Path(tmp)), quiet=True)
        fill_banks(trainer, 1)  # a full bank for every task of the rollout, as late in training
        batch = trainer.collect()
        data = trainer.rollout_tensors(batch)
        with FlopCounterMode(display=False) as rollout_counter:
            trainer.net(
                data.obs, data.prev_actions, data.prev_rewards, data.episode_start, data.memory, frames=data.frames
            )
        with FlopCounterMode(display=False) as update_counter:
            trainer.ppo.update(data, trainer.gen)
    steps = cfg.ppo.num_trials * cfg.ppo.trial_steps
    rollout, update = rollout_counter.get_total_flops() / steps, update_counter.get_total_flops() / steps
    out = {
        "preset": args.preset,
        "agent": args.agent,
        "threads": torch.get_num_threads(),
        "rollout_flops_per_step": rollout,
        "update_flops_per_step": update,
        "total_flops_per_step": rollout + update,
        "fp32_matmul_flops_per_s": matmul_peak(torch.float32),
        "bf16_matmul_flops_per_s": matmul_peak(torch.bfloat16),
    }
    if args.steps_per_s:
        out["achieved_flops_per_s"] = args.steps_per_s * out["total_flops_per_step"]
        out["fraction_of_fp32_peak"] = out["achieved_flops_per_s"] / out["fp32_matmul_flops_per_s"]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
