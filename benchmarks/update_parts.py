"""Where one PPO minibatch of the training loop spends its time, part by part.

    python benchmarks/update_parts.py [--repeats 5] [--compile-core] [failmem train options,
                                      e.g. --preset cpu --threads 2]

Builds a scratch run of the given config, fills the banks of its next rollout (as ``failmem bench train``
does), collects one rollout and times, on its first minibatch: the whole loss forward and forward+backward
(each distinct frame encoded once, as the update does, and every frame encoded where it occurs, as before
2026-12-15), the CNN on the minibatch's distinct frames, SNAIL, the memory reader's trajectory embedding,
the optimizer step and the gradient clipping. Prints one JSON document (milliseconds, medians).
``--compile-core`` then wraps the history core's forward in ``torch.compile`` and times the whole loss
forward+backward again (and how long the first, compiling call took).
"""

from __future__ import annotations

import json
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch


def median_ms(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return round(statistics.median(times) * 1e3, 2)


def main():
    argv = sys.argv[1:]
    repeats = 5
    compile_core = "--compile-core" in argv
    argv = [a for a in argv if a != "--compile-core"]
    if "--repeats" in argv:
        i = argv.index("--repeats")
        repeats = int(argv[i + 1])
        argv = argv[:i] + argv[i + 2 :]
    from failmem.bench import fill_banks
    from failmem.config import parse_train_config
    from failmem.train import Trainer

    cfg = parse_train_config(argv)
    trainer = Trainer(replace(cfg, run_dir=Path(tempfile.mkdtemp()) / "run"), quiet=True)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    fill_banks(trainer, 1)
    batch = trainer.collect()
    shared = trainer.rollout_tensors(batch)
    plain = trainer.rollout_tensors(batch, share_frames=False)
    net, ppo = trainer.net, trainer.ppo
    idx = torch.arange(min(cfg.ppo.minibatch_trials, cfg.ppo.num_trials))

    def loss_backward(data):
        net.zero_grad(set_to_none=True)
        loss, _ = ppo.loss(data, idx)
        loss.backward()

    memory = [m.index(idx) for m in shared.memory]
    parts = [shared.obs[:, idx].reshape(-1)] + [m.obs[m.step_mask] for m in memory]
    distinct = torch.unique(torch.cat(parts))
    frames = shared.frames[distinct]
    feats = net.encode_frames(plain.obs[:, idx]).detach()
    x = net._step_inputs(feats, plain.prev_actions[:, idx], plain.prev_rewards[:, idx], plain.episode_start[:, idx])
    x = x.detach().requires_grad_()
    out = {
        "config": {"preset": cfg.preset, "agent": cfg.agent, "threads": torch.get_num_threads()},
        "minibatch_trials": len(idx),
        "frames_in_minibatch": int(sum(len(p) for p in parts)),
        "distinct_frames_in_minibatch": len(distinct),
        "distinct_frames_in_rollout": len(shared.frames),
        "loss_forward_ms": median_ms(lambda: ppo.loss(shared, idx), repeats),
        "loss_forward_backward_ms": median_ms(lambda: loss_backward(shared), repeats),
        "loss_forward_backward_every_frame_ms": median_ms(lambda: loss_backward(plain), repeats),
        "cnn_distinct_frames_forward_backward_ms": median_ms(lambda: net.encoder(frames).sum().backward(), repeats),
        "core_forward_backward_ms": median_ms(lambda: net.core(x).sum().backward(), repeats),
        "optimizer_step_ms": median_ms(ppo.optimizer.step, repeats),
        "clip_grad_norm_ms": median_ms(lambda: torch.nn.utils.clip_grad_norm_(net.parameters(), 0.5), repeats),
    }
    if net.memory.read_dim:  # memory readers
        stored = net.encode_by_id(shared.frames, shared.obs[:, idx], memory)[1]
        stored = [s.detach() for s in stored]
        out["memory_embedding_forward_backward_ms"] = median_ms(
            lambda: net.embed_memory(memory, stored)[0][0].sum().backward(), repeats
        )
    if compile_core:
        net.core.forward = torch.compile(net.core.forward)
        start = time.perf_counter()
        loss_backward(shared)
        out["compile_s"] = round(time.perf_counter() - start, 1)
        out["loss_forward_backward_core_compiled_ms"] = median_ms(lambda: loss_backward(shared), repeats)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
