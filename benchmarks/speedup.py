"""The training loop of another commit and of this tree, timed side by side.

    python benchmarks/speedup.py --base REV [--configs memory:cpu,snail:cpu,memory:paper] [--repeats 3]
                                 [--rollouts 3] [--threads 2] [--out FILE.json]

For every config (agent:preset) it runs ``failmem bench train --json`` (every bank full, one warm-up
rollout, then ``--rollouts`` timed ones) alternately with the code of ``--base`` (extracted with
``git archive`` into a temporary folder and put first on PYTHONPATH) and with this tree, ``--repeats``
times each, so that both see the same machine within the same minutes. It prints one JSON document: the
median env-steps/s of each side, every single measurement, and the ratio of the medians. ``docs/performance.md``
names the bases it was run against (the faster loop's was 91459fb).

The preset ``cpu`` means the same work on both sides: this tree's ``cpu-paper-rule``, the CPU preset as
it was before it gained the training beyond the paper on 2026-12-17 (today's ``cpu`` has no
counterpart in such a base).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The name on this tree of a preset that a base of before 2026-12-17 knows under another name.
NEW_TREE_PRESET = {"cpu": "cpu-paper-rule"}


def extract(rev: str, into: Path) -> Path:
    """The ``src`` folder of commit ``rev``, written under ``into``."""
    archive = into / "base.tar"
    with open(archive, "wb") as f:
        subprocess.run(["git", "archive", rev, "src"], cwd=ROOT, check=True, stdout=f)
    with tarfile.open(archive) as tar:
        tar.extractall(into, filter="data")
    return into / "src"


def bench(src: Path, agent: str, preset: str, rollouts: int, threads: int, extra: list[str]) -> dict:
    env = dict(os.environ, PYTHONPATH=str(src))
    cmd = [sys.executable, "-m", "failmem.cli", "bench", "train", "--preset", preset, "--agent", agent]
    cmd += ["--rollouts", str(rollouts), "--threads", str(threads), "--json", *extra]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed with PYTHONPATH={src}:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", required=True, help="the commit to compare with")
    parser.add_argument("--configs", default="memory:cpu,snail:cpu,memory:paper", help="agent:preset,...")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rollouts", type=int, default=3, help="timed rollouts per measurement")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--extra", default="", help="more flags for both sides, e.g. '--ppo.num-trials 128'")
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON document here")
    args = parser.parse_args()
    configs = [c.split(":") for c in args.configs.split(",")]
    if any(len(c) != 2 for c in configs):
        raise SystemExit(f"--configs takes agent:preset pairs separated by commas (got {args.configs!r})")
    rev = subprocess.run(["git", "rev-parse", "--short", args.base], cwd=ROOT, check=True, capture_output=True,
                         text=True).stdout.strip()  # fmt: skip
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        base_src = extract(args.base, Path(tmp))
        for agent, preset in configs:
            runs = {"base": [], "new": []}
            for _ in range(args.repeats):
                for side, src in (("base", base_src), ("new", ROOT / "src")):
                    name = NEW_TREE_PRESET.get(preset, preset) if side == "new" else preset
                    r = bench(src, agent, name, args.rollouts, args.threads, args.extra.split())
                    runs[side].append(r)
            base = statistics.median(r["env_steps_per_s"] for r in runs["base"])
            new = statistics.median(r["env_steps_per_s"] for r in runs["new"])
            results.append(
                {
                    "agent": agent,
                    "preset": preset,
                    "base_env_steps_per_s": round(base, 1),
                    "new_env_steps_per_s": round(new, 1),
                    "speedup": round(new / base, 3),
                    "new_update_share": round(statistics.median(r["update_share"] for r in runs["new"]), 3),
                    "new_rollout_env_steps_per_s": round(
                        statistics.median(r["rollout_env_steps_per_s"] for r in runs["new"]), 1
                    ),
                    "base_runs": [round(r["env_steps_per_s"], 1) for r in runs["base"]],
                    "new_runs": [round(r["env_steps_per_s"], 1) for r in runs["new"]],
                }
            )
            print(json.dumps(results[-1]), file=sys.stderr, flush=True)
    doc = {
        "base": rev,
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "threads": args.threads,
        "rollouts": args.rollouts,
        "repeats": args.repeats,
        "extra": args.extra,
        "results": results,
    }
    if args.out:
        args.out.write_text(json.dumps(doc, indent=2) + "\n")
    print(json.dumps(doc))


if __name__ == "__main__":
    main()
