"""How much of its speed a training run keeps while another process holds a core.

    python benchmarks/contention.py [--threads 0,1,2] [--steps 200000] [--busy 1] [--timeout 600] [--out FILE.json]

For each ``--threads`` value it trains the CPU preset twice from scratch for ``--steps`` env steps (a
scratch run directory, no evaluations during training): alone, and beside ``--busy`` CPU-bound Python
processes (``while True: pass``) started before it. It reads the env-steps/s of every rollout from
progress.csv and reports the median over the second half of the run (the first rollouts warm up and, with
``--threads 0``, may probe), the thread counts the run used, and the share kept beside the busy process.
A run still going after ``--timeout`` seconds is stopped and measured on the rollouts it logged.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def train(threads: int, steps: int, run_dir: Path, extra: list[str], timeout: float) -> dict:
    cmd = [sys.executable, "-m", "failmem.cli", "train", "--run-dir", str(run_dir), "--threads", str(threads)]
    cmd += ["--total-steps", str(steps), "--eval-every-steps", "0", "--eval.tasks", "8", "--keep-every-steps", "0"]
    try:
        subprocess.run([*cmd, *extra], cwd=ROOT, check=True, capture_output=True, timeout=timeout)
        stopped = False
    except subprocess.TimeoutExpired:  # a collapsed run: what it logged until then is the measurement
        stopped = True
    rows = list(csv.DictReader(open(run_dir / "progress.csv")))
    late = rows[len(rows) // 2 :]
    return {
        "env_steps_per_s": statistics.median(float(r["env_steps_per_s"]) for r in late),
        "threads_used": sorted({int(r["threads"]) for r in rows}),
        "threads_late": statistics.mode(int(r["threads"]) for r in late),
        "rollouts": len(rows),
        "stopped_at_timeout": stopped,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", default="0,1,2")
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--busy", type=int, default=1, help="CPU-bound processes beside the run")
    parser.add_argument("--extra", default="", help="more failmem train flags")
    parser.add_argument("--timeout", type=float, default=600, help="seconds per training run (then it is stopped)")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for threads in (int(t) for t in args.threads.split(",")):
            alone = train(threads, args.steps, Path(tmp) / f"alone-{threads}", args.extra.split(), args.timeout)
            hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)]
            try:
                time.sleep(1.0)
                shared = train(threads, args.steps, Path(tmp) / f"shared-{threads}", args.extra.split(), args.timeout)
            finally:
                for hog in hogs:
                    hog.kill()
                    hog.wait()
            results.append(
                {
                    "threads": threads,
                    "alone": alone,
                    "beside_busy": shared,
                    "kept": round(shared["env_steps_per_s"] / alone["env_steps_per_s"], 3),
                }
            )
            print(json.dumps(results[-1]), file=sys.stderr, flush=True)
    doc = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "busy": args.busy, "steps": args.steps,
           "results": results}  # fmt: skip
    if args.out:
        args.out.write_text(json.dumps(doc, indent=2) + "\n")
    print(json.dumps(doc))


if __name__ == "__main__":
    main()
