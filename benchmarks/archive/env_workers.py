"""Scaling of the Python-stepped envs (MiniWorld, the UR5 reacher) with subprocess workers.

For each env and 0 (in-process), 1 and 2 workers: env-steps/s of the env alone (``failmem bench env``,
random actions) and of the whole training loop with the learner running (``failmem bench train`` at the
env's CPU preset, banks full). Each figure is one run of the command shown; run this with the machine
otherwise idle.

    python benchmarks/archive/env_workers.py [--envs miniworld,reacher] [--workers 0,1,2] [--num-envs 16]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys


def run(args: list[str]) -> dict:
    out = subprocess.run(
        [sys.executable, "-m", "failmem.cli", *args, "--json"], capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", default="miniworld,reacher")
    p.add_argument("--workers", default="0,1,2")
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--rollouts", type=int, default=3)
    a = p.parse_args()
    print("| env | workers | env alone (env-steps/s) | training loop (env-steps/s) | rollout share |")
    print("| --- | --- | --- | --- | --- |")
    for env in a.envs.split(","):
        for w in (int(x) for x in a.workers.split(",")):
            alone = run(
                [
                    "bench",
                    "env",
                    "--env",
                    env,
                    "--workers",
                    str(w),
                    "--num-envs",
                    str(a.num_envs),
                    "--steps",
                    str(a.steps),
                ]
            )
            loop = run(
                [
                    "bench",
                    "train",
                    "--env",
                    env,
                    "--env-workers",
                    str(w),
                    "--rollouts",
                    str(a.rollouts),
                    "--threads",
                    "2",
                ]
            )
            rates = f"{alone['env_steps_per_s']:,.0f} | {loop['env_steps_per_s']:,.0f}"
            print(f"| {env} | {w} | {rates} | {loop['rollout_share']:.0%} |", flush=True)


if __name__ == "__main__":
    main()
