"""Peak resident memory of one training run, phase by phase (docs/scaling.md).

    python benchmarks/peak_memory.py [--rollouts 2] [--threads 1] [failmem train options ...]
    python benchmarks/peak_memory.py --growth N [--trim] [failmem train options ...]

Builds a scratch trainer (the CPU preset unless the train options say otherwise), fills the banks of the
tasks its next rollouts draw to capacity (the steady state of a long run), then runs rollouts and PPO
updates, then the final held-out evaluation (``--eval.tasks`` tasks in parallel), and reads this
process's peak resident set (VmHWM) after each phase, resetting it before the next
(Linux: ``/proc/self/clear_refs``). Also prints the sizes of what the phases hold: the banks' stored arrays,
one rollout's record and its tensors (the distinct-frame table and the bank snapshots it indexes). One JSON
object on stdout.

``--growth N`` instead trains N rollouts from scratch (the banks fill as in a real run) and prints the
resident set (VmRSS) and its peak (VmHWM) after every fifth; ``--trim`` calls glibc's ``malloc_trim(0)``
after each rollout (what the allocator keeps of freed memory).

To measure another tree of this project with the same script: ``PYTHONPATH=OTHER/src python
benchmarks/peak_memory.py`` (trees from 2026-12-21 on, where the train options are parsed in
``failmem.config``).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from failmem.bench import fill_banks
from failmem.config import parse_train_config
from failmem.train import Trainer

MB = 1 << 20


def status_mb(field: str) -> float:
    """A field of /proc/self/status (VmRSS, VmHWM) in MiB."""
    for line in open("/proc/self/status"):
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    raise KeyError(field)


def reset_peak() -> None:
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # VmHWM := VmRSS


def nbytes(obj) -> int:
    """Bytes of the numpy arrays and tensors an object holds (one level of attributes and lists)."""
    total, seen = 0, set()

    def add(x):
        nonlocal total
        if isinstance(x, np.ndarray) and id(x) not in seen:
            seen.add(id(x))
            total += x.nbytes
        elif isinstance(x, torch.Tensor) and id(x) not in seen:
            seen.add(id(x))
            total += x.element_size() * x.nelement()
        elif isinstance(x, (list, tuple)):
            for y in x:
                add(y)
        elif isinstance(x, dict):
            for y in x.values():
                add(y)
        elif hasattr(x, "__dict__") and not isinstance(x, type):
            for y in vars(x).values():
                if isinstance(y, (np.ndarray, torch.Tensor, list, tuple, dict)):
                    add(y)
                elif hasattr(y, "__dict__") and not isinstance(y, (type, torch.nn.Module)):
                    for z in vars(y).values():
                        if isinstance(z, (np.ndarray, torch.Tensor)):
                            add(z)

    add(obj)
    return total


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rollouts", type=int, default=2)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--growth", type=int, default=0, help="rollouts from scratch, the resident set every 5")
    p.add_argument("--trim", action="store_true", help="with --growth: malloc_trim(0) after each rollout")
    args, train_args = p.parse_known_args()
    torch.set_num_threads(args.threads)
    cfg = parse_train_config(train_args + ["--threads", str(args.threads)], prog="peak_memory.py")
    if args.growth:
        return growth(cfg, args.growth, args.trim)
    out = {"memory_length": cfg.memory.length, "capacity": cfg.memory.capacity, "agent": cfg.agent}
    out["rss_at_start_mb"] = status_mb("VmRSS")
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(replace(cfg, run_dir=Path(tmp)), quiet=True)
        out["rss_after_build_mb"] = status_mb("VmRSS")
        try:
            fill_banks(trainer, args.rollouts)
        except TypeError:  # an older tree: every training task's banks
            fill_banks(trainer)
        out["banks_stored_mb"] = sum(b.nbytes() for b in trainer.banks) / MB
        out["rss_after_filling_banks_mb"] = status_mb("VmRSS")
        peaks = {"rollout": [], "tensors": [], "update": []}
        for _ in range(args.rollouts):
            reset_peak()
            batch = trainer.collect()
            peaks["rollout"].append(status_mb("VmHWM"))
            reset_peak()
            data = trainer.rollout_tensors(batch)
            peaks["tensors"].append(status_mb("VmHWM"))
            out["rollout_record_mb"] = nbytes(batch) / MB
            out["rollout_tensors_mb"] = nbytes(data) / MB
            reset_peak()
            trainer.ppo.update(data, trainer.gen)
            peaks["update"].append(status_mb("VmHWM"))
            del batch, data
        out.update({f"peak_{k}_mb": max(v) for k, v in peaks.items()})
        reset_peak()
        trainer.evaluate(cfg.eval.tasks, cfg.eval.episodes)
        out["eval_tasks"] = cfg.eval.tasks
        out["peak_eval_mb"] = status_mb("VmHWM")
        out["rss_at_end_mb"] = status_mb("VmRSS")
    print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in out.items()}))


def growth(cfg, rollouts: int, trim: bool) -> None:
    import ctypes

    libc = ctypes.CDLL("libc.so.6") if trim else None
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(replace(cfg, run_dir=Path(tmp)), quiet=True)
        for i in range(rollouts):
            trainer.iterate()
            if libc is not None:
                libc.malloc_trim(0)
            if i % 5 == 4:
                rows.append([i + 1, round(status_mb("VmRSS")), round(status_mb("VmHWM"))])
    out = {"memory_length": cfg.memory.length, "trim": trim}
    out["onednn_primitive_cache_capacity"] = os.environ.get("ONEDNN_PRIMITIVE_CACHE_CAPACITY", "default")
    print(json.dumps({**out, "rollout_rss_mb_hwm_mb": rows}))


if __name__ == "__main__":
    main()
