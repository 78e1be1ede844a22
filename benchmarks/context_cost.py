"""What remembering costs as failures pile up: the memory agent's bank against SNAIL's and RL²'s context.

    python benchmarks/context_cost.py [--agents memory,snail,rl2] [--episodes 5,10,20,40] [--blocks 8]
        [--tasks 32] [--trials 16] [--repeats 3] [--threads 1] [--out FILE] [-- FAILMEM TRAIN FLAGS]

Issue 54 part 3: the paper's case for the bank is that its cost per step stays the same however many
failures pile up, while a context's grows. For each agent and each K (episodes per trial), on the 16x16 grid
with ``--blocks`` objects (the cpu preset, ``--recipe label-free``, trials of K episodes of up to 80 steps:
``--ppo.trial-episodes K --ppo.trial-steps 80K``), in a fresh subprocess each so that every peak is its own:

- **test**: the protocol's K episodes on ``--tasks`` held-out tasks, greedy, by the untrained agent (which
  mostly times out, so its context is as long as K episodes make it): milliseconds per env step of the
  batch (all tasks step together) and the process's peak resident memory;
- **train**: PPO rollouts of ``--trials`` trials and their updates after one warm-up rollout: env-steps/s
  and the peak resident memory.

Each phase is timed ``--repeats`` times in its process and the median kept (the machine's noise between two
timings of a few seconds was 40% on 2026-12-24).

The memory agent's bank keeps the last N = 8 failures (``--memory.capacity``) whatever K is; SNAIL and RL²
see the whole trial. Prints one JSON object: per agent and K, both phases. A timing: run it alone on the
machine, and compare the rows of one run (docs/results/ names the machine and date of each run it cites).
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from run_cli import emit

MAX_EPISODE_STEPS = 80


def _peak_mb() -> float:
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)  # Linux: kilobytes


def measure(agent: str, episodes: int, phase: str, args, extra: list[str]) -> dict:
    """One agent, one K, one phase, in this process."""
    from failmem.config import parse_train_config
    from failmem.train import Trainer

    flags = ["--agent", agent, "--recipe", "label-free", "--gridworld.num-blocks", str(args.blocks)]
    flags += ["--ppo.trial-episodes", str(episodes), "--ppo.trial-steps", str(MAX_EPISODE_STEPS * episodes)]
    flags += ["--ppo.num-trials", str(args.trials), "--ppo.minibatch-trials", str(max(1, args.trials // 4))]
    flags += ["--threads", str(args.threads), "--run-dir", tempfile.mkdtemp(), "--eval-every-steps", "0", *extra]
    trainer = Trainer(parse_train_config(flags), quiet=True)
    if phase == "test":
        trainer.evaluate(2, 1)  # warm-up: allocations, the first calls
        times = []
        for _ in range(args.repeats):  # the same tasks and greedy actions: the same steps each time
            start = time.perf_counter()
            summary = trainer.evaluate(args.tasks, episodes)
            steps = round(sum(summary["length_by_episode"]) * args.tasks)
            times.append(round(1000 * (time.perf_counter() - start) / steps * args.tasks, 3))
        return {"ms_per_step": statistics.median(times), "each": times, "steps": steps, "peak_mb": _peak_mb()}
    last = trainer.iterate()["env_steps"]  # warm-up: allocations, the banks' first episodes
    rates, steps = [], []
    for _ in range(args.repeats):
        row = trainer.iterate()
        rates.append(round(row["env_steps_per_s"], 1))
        steps.append(row["env_steps"] - last)
        last = row["env_steps"]
    return {"env_steps_per_s": statistics.median(rates), "each": rates, "steps": steps, "peak_mb": _peak_mb()}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agents", default="memory,snail,rl2")
    p.add_argument("--episodes", default="5,10,20,40")
    p.add_argument("--blocks", type=int, default=8)
    p.add_argument("--tasks", type=int, default=32)
    p.add_argument("--trials", type=int, default=16)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=3, help="timed runs of each phase in its process (the median)")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--one", nargs=3, metavar=("AGENT", "K", "PHASE"), help=argparse.SUPPRESS)
    args, extra = p.parse_known_args(argv)
    extra = [a for a in extra if a != "--"]
    if args.one:
        print(json.dumps(measure(args.one[0], int(args.one[1]), args.one[2], args, extra)))
        return {}
    rows = []
    for agent in args.agents.split(","):
        for k in (int(k) for k in args.episodes.split(",")):
            row = {"agent": agent, "episodes": k}
            for phase in ("test", "train"):
                own = _strip_out(argv if argv is not None else sys.argv[1:])
                cmd = [sys.executable, __file__, "--one", agent, str(k), phase, *own]
                proc = subprocess.run(cmd, capture_output=True, text=True)
                if proc.returncode:
                    raise SystemExit(f"{agent} K={k} {phase}: {proc.stderr.strip().splitlines()[-1]}")
                row[phase] = json.loads(proc.stdout.strip().splitlines()[-1])
            print(json.dumps(row), flush=True)
            rows.append(row)
    out = {"rows": rows, "blocks": args.blocks, "tasks": args.tasks, "trials": args.trials, "threads": args.threads}
    emit(out, args.out, indent=2)
    return out


def _strip_out(argv: list[str]) -> list[str]:
    """argv without ``--out FILE`` (each subprocess prints; the parent writes)."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a == "--out":
            skip = True
        elif not a.startswith("--out="):
            out.append(a)
    return out


if __name__ == "__main__":
    main()
