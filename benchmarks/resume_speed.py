"""The training loop from a trained run's checkpoint, of another commit and of this tree, side by side.

    python benchmarks/resume_speed.py RUN_DIR [--base REV] [--rollouts 3] [--repeats 2] [--threads 1]

``speedup.py`` times a fresh network; where the cost of a rollout depends on what the policy has learnt
(trials of K episodes end when their K-th episode does: a trained SNAIL's trials are mostly shorter than
their 400-step budget), time the trained one. Each measurement loads the run's latest checkpoint (weights,
optimiser, banks, RNGs: the same tasks are drawn on both sides) and runs ``--rollouts`` training iterations
(collect and update, writing nowhere), alternately with the code of ``--base`` (``git archive``, first on
PYTHONPATH; without it, this tree alone) and this tree's, ``--repeats`` times. Prints one JSON object:
env-steps/s (the steps inside the trials, as training counts them) and the rollout's and update's seconds
of each measurement, env-steps per second of the process's CPU time (less moved by other processes on a
shared machine than the wall clock, with one thread), their medians and the ratios of the medians.
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from run_cli import emit, run_parser
from speedup import ROOT, extract

from failmem.runs import find_checkpoint

#: One measurement, run in a subprocess with the side's code first on PYTHONPATH.
WORKER = """
import json, sys, time, torch
torch.set_num_threads(int(sys.argv[3]))
try:
    from failmem.train import trainer_from_run
except ImportError:  # a base commit before 2026-12-24, where the loop was failmem.algos.train
    from failmem.algos.train import trainer_from_run
trainer = trainer_from_run(sys.argv[1])
start, cpu = trainer.env_steps, time.process_time()
rows = [trainer.iterate() for _ in range(int(sys.argv[2]))]
print(json.dumps({
    "env_steps": trainer.env_steps - start,
    "rollout_s": sum(r["rollout_s"] for r in rows),
    "update_s": sum(r["update_s"] for r in rows),
    "cpu_s": time.process_time() - cpu,
}))
"""


def measure(src: Path, run_dir: Path, rollouts: int, threads: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(src))
    cmd = [sys.executable, "-c", WORKER, str(run_dir), str(rollouts), str(threads)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        raise SystemExit(f"a measurement failed with PYTHONPATH={src}:\n{proc.stderr[-2000:]}")
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    r["env_steps_per_s"] = r["env_steps"] / (r["rollout_s"] + r["update_s"])
    r["env_steps_per_cpu_s"] = r["env_steps"] / r["cpu_s"]
    return {k: round(v, 2) if isinstance(v, float) else v for k, v in r.items()}


def main():
    p = run_parser(__doc__)
    p.add_argument("--base", default=None, help="the commit to compare with (default: none, this tree alone)")
    p.add_argument("--rollouts", type=int, default=3)
    p.add_argument("--repeats", type=int, default=2)
    args = p.parse_args()
    runs = {"base": [], "new": []}
    with tempfile.TemporaryDirectory() as tmp:
        checkpoint = Path(tmp) / "latest.pt"  # one copy: a run still training rewrites its own
        shutil.copy2(find_checkpoint(args.run_dir), checkpoint)
        sides = [("new", ROOT / "src")]
        if args.base:
            sides.insert(0, ("base", extract(args.base, Path(tmp))))
        for _ in range(args.repeats):
            for side, src in sides:
                runs[side].append(measure(src, checkpoint, args.rollouts, args.threads))
                print(side, json.dumps(runs[side][-1]), file=sys.stderr, flush=True)
    out = {"run": str(args.run_dir), "base": args.base, "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    out.update({"machine": f"{os.cpu_count()} cores", "threads": args.threads, "rollouts": args.rollouts})
    for side, rows in runs.items():
        if rows:
            for key in ("env_steps_per_s", "env_steps_per_cpu_s"):
                out[f"{side}_{key}"] = round(statistics.median(r[key] for r in rows), 1)
            out[f"{side}_runs"] = rows
    if args.base:
        out["speedup"] = round(out["new_env_steps_per_s"] / out["base_env_steps_per_s"], 3)
        out["speedup_cpu"] = round(out["new_env_steps_per_cpu_s"] / out["base_env_steps_per_cpu_s"], 3)
    emit(out, args.out, indent=2)


if __name__ == "__main__":
    main()
