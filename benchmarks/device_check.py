"""The checks to run on a GPU machine, as one script: correctness of the fast loop there, then its speed.

    python benchmarks/device_check.py [--device cuda] [--configs memory:cpu,snail:cpu,memory:paper] [--rollouts 3]

On ``--device`` (default cuda; cpu runs the same checks here, which CI does at the smoke preset):

1. the first epoch's probability ratio of a real rollout and update (``first_ratio_dev``: the rollout's
   cached steps against the update's full pass, bf16 convolutions included where the device has them);
2. the loss and its gradients with each distinct frame encoded once against every frame encoded;
3. ``failmem bench train --device DEVICE --json`` for each config (every bank full).

Prints one JSON document; exits 1 if a check fails (ratio deviation above 1e-2, or loss or gradients
differing beyond 1e-3 relative).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import torch


def correctness(device: str, preset: str) -> dict:
    from failmem.bench import fill_banks
    from failmem.config import parse_train_config
    from failmem.train import Trainer

    cfg = parse_train_config(["--preset", preset, "--device", device, "--threads", "1"])
    trainer = Trainer(replace(cfg, run_dir=Path(tempfile.mkdtemp()) / "run"), quiet=True)
    fill_banks(trainer, 2)
    first_ratio_dev = trainer.iterate()["first_ratio_dev"]
    batch = trainer.collect()
    idx = torch.arange(min(cfg.ppo.minibatch_trials, cfg.ppo.num_trials), device=trainer.device)
    results = []
    for share in (True, False):
        data = trainer.rollout_tensors(batch, share_frames=share)
        trainer.net.zero_grad(set_to_none=True)
        loss, _ = trainer.ppo.loss(data, idx)
        loss.backward()
        grads = torch.cat([p.grad.flatten() for p in trainer.net.parameters() if p.grad is not None])
        results.append((loss.detach(), grads))
    (l1, g1), (l2, g2) = results
    return {
        "preset": preset,
        "first_ratio_dev": first_ratio_dev,
        "loss_rel_diff": float((l1 - l2).abs() / l2.abs().clamp_min(1e-8)),
        "grad_rel_diff": float((g1 - g2).abs().max() / g2.abs().max().clamp_min(1e-8)),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--configs", default="memory:cpu,snail:cpu,memory:paper", help="agent:preset,... to time")
    parser.add_argument("--rollouts", type=int, default=3)
    parser.add_argument("--check-preset", default="cpu", help="preset of the correctness checks")
    args = parser.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        raise SystemExit("--device cuda: torch sees no CUDA device here")
    from failmem.bench import bench_train
    from failmem.config import parse_train_config

    check = correctness(args.device, args.check_preset)
    speed = []
    for item in args.configs.split(","):
        agent, preset = item.split(":")
        cfg = parse_train_config(["--preset", preset, "--agent", agent, "--device", args.device])
        speed.append(bench_train(cfg, args.rollouts))
    doc = {
        "device": torch.cuda.get_device_name() if args.device == "cuda" else args.device,
        "torch": torch.__version__,
        "correctness": check,
        "speed": speed,
    }
    print(json.dumps(doc))
    ok = check["first_ratio_dev"] < 1e-2 and check["loss_rel_diff"] < 1e-3 and check["grad_rel_diff"] < 1e-3
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
