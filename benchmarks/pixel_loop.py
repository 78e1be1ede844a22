"""How fast the 3D room and the arm train, against the gridworld default, side by side (issue 38).

Each configuration is ``failmem bench train`` (the whole training loop, banks full: the steady state of a
long run) with the train options shown, run as its own process one after another, the list repeated
``--repeats`` times so that a slow spell of the shared machine falls on every configuration alike. The
table gives each configuration's median env-steps/s, its ratio to the gridworld default measured in the
same run, and the rollout's share of the time.

    python benchmarks/pixel_loop.py [--repeats 2] [--rollouts 3] [--threads 2] [--only miniworld]
                                    [--base OTHER_TREE/src]

Configurations: ``CONFIGS`` below (name -> train options); add one to measure a lever. ``--base`` also runs
the room and the arm at their presets with another source tree first on PYTHONPATH (``... (base)`` rows:
the code before a change, e.g. a ``git worktree`` of an earlier commit).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

#: name -> `failmem train` options. "gridworld" is the reference: the default `failmem train`.
CONFIGS = {
    "gridworld": [],
    "miniworld": ["--env", "miniworld"],
    "reacher": ["--env", "reacher"],
    "miniworld-32trials": ["--env", "miniworld", "--ppo.num-trials", "32", "--ppo.minibatch-trials", "8"],
    "miniworld-48px": ["--env", "miniworld", "--miniworld.obs-px", "48", "--ppo.num-trials", "32",
                       "--ppo.minibatch-trials", "8"],
    "miniworld-32px-small": ["--env", "miniworld", "--miniworld.obs-px", "32", "--model.encoder", "small",
                             "--ppo.num-trials", "32", "--ppo.minibatch-trials", "8"],
    "reacher-32trials": ["--env", "reacher", "--ppo.num-trials", "32", "--ppo.minibatch-trials", "8"],
    "reacher-48px": ["--env", "reacher", "--reacher.obs-px", "48", "--ppo.num-trials", "32",
                     "--ppo.minibatch-trials", "8"],
    "reacher-32px-small": ["--env", "reacher", "--reacher.obs-px", "32", "--model.encoder", "small",
                           "--ppo.num-trials", "32", "--ppo.minibatch-trials", "8"],
    "miniworld-48px-2workers": ["--env", "miniworld", "--miniworld.obs-px", "48", "--ppo.num-trials", "32",
                                "--ppo.minibatch-trials", "8", "--env-workers", "2"],
    "reacher-32px-small-0workers": ["--env", "reacher", "--reacher.obs-px", "32", "--model.encoder", "small",
                                    "--ppo.num-trials", "32", "--ppo.minibatch-trials", "8", "--env-workers", "0"],
    "reacher-48px-0workers": ["--env", "reacher", "--reacher.obs-px", "48", "--ppo.num-trials", "32",
                              "--ppo.minibatch-trials", "8", "--env-workers", "0"],
    "miniworld-redraw": ["--env", "miniworld", "--memory.frames-mb", "0"],  # the banks keep no frames
    "reacher-redraw": ["--env", "reacher", "--memory.frames-mb", "0"],
}  # fmt: skip


def bench(options: list[str], rollouts: int, threads: int, src: str | None = None) -> dict:
    cmd = [sys.executable, "-m", "failmem.cli", "bench", "train", *options, "--rollouts", str(rollouts)]
    cmd += ["--threads", str(threads), "--json"]
    env = dict(os.environ, PYTHONPATH=src + os.pathsep + os.environ.get("PYTHONPATH", "")) if src else None
    out = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if out.returncode:
        raise SystemExit(f"{' '.join(options)}: {out.stderr.strip().splitlines()[-1]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--rollouts", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--only", default="", help="comma-separated names of CONFIGS (the gridworld always runs)")
    p.add_argument("--json", action="store_true", help="also print every measurement as JSON")
    p.add_argument("--base", default=None, help="another source tree's src/ for the (base) rows")
    p.add_argument("--extra", default="", help="options added to every configuration (e.g. '--preset smoke')")
    a = p.parse_args()
    names = ["gridworld"] + [n for n in (a.only.split(",") if a.only else CONFIGS) if n and n != "gridworld"]
    extra = a.extra.split()
    configs = {n: (CONFIGS[n] + extra, None) for n in names}
    if a.base:
        for n in ("miniworld", "reacher"):
            configs[f"{n} (base)"] = (CONFIGS[n] + extra, a.base)
        names = [*names, "miniworld (base)", "reacher (base)"]
    rates: dict[str, list[float]] = {n: [] for n in names}
    shares: dict[str, list[float]] = {n: [] for n in names}
    for _ in range(a.repeats):
        for n in names:
            r = bench(*configs[n][:1], a.rollouts, a.threads, configs[n][1])
            rates[n].append(r["env_steps_per_s"])
            shares[n].append(r["rollout_share"])
            if a.json:
                print(json.dumps({"config": n, **r}), flush=True)
    ref = statistics.median(rates["gridworld"])
    print("| config | train options | env-steps/s (median) | vs gridworld | rollout share |")
    print("| --- | --- | --- | --- | --- |")
    for n in names:
        med = statistics.median(rates[n])
        opts = " ".join(configs[n][0]) or "(the default)"
        print(f"| {n} | `{opts}` | {med:,.0f} | {med / ref:.2f}x | {statistics.median(shares[n]):.0%} |")


if __name__ == "__main__":
    main()
