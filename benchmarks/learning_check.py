"""Learning per env step of two comparison folders, run by run: the faster loop's learning check.

    python benchmarks/learning_check.py BEFORE_DIR AFTER_DIR [--variants memory,snail] [--png FILE] [--md FILE]

For each variant and seed present in both folders (``failmem compare`` results: runs/NAME-sSEED/), it
reads the final held-out evaluation (eval.json), the wall time of training (progress.csv's last
``wall_s``, rollouts and updates only) and its mean env-steps/s, and prints one JSON document with the
per-run rows and, per variant, the mean Success over seeds and its spread (min, max). ``--png`` draws the
training success (a moving average over 20 rollouts) of every run, before dashed and after solid;
``--md`` writes the rows as a Markdown table.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np


def read_run(run_dir: Path) -> dict | None:
    if not (run_dir / "eval.json").is_file():
        return None
    summary = json.loads((run_dir / "eval.json").read_text())
    rows = list(csv.DictReader(open(run_dir / "progress.csv")))
    wall = float(rows[-1]["wall_s"])
    return {
        "success": summary["error_modes"]["Success"],
        "success_by_episode": summary["success_by_episode"],
        "error_modes": summary["error_modes"],
        "env_steps": int(rows[-1]["env_steps"]),
        "train_wall_s": wall,
        "env_steps_per_s": int(rows[-1]["env_steps"]) / wall,
        "curve": (
            np.array([int(r["env_steps"]) for r in rows]),
            np.array([float(r["train_success"]) for r in rows]),
        ),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    parser.add_argument("--variants", default="memory,snail")
    parser.add_argument("--png", type=Path, default=None)
    parser.add_argument("--md", type=Path, default=None)
    args = parser.parse_args()
    runs, per_variant = [], {}
    for variant in args.variants.split(","):
        for side, folder in (("before", args.before), ("after", args.after)):
            for run_dir in sorted((folder / "runs").glob(f"{variant}-s*")):
                if not run_dir.name[len(variant) + 2 :].isdigit():
                    continue  # another variant with this prefix (memory-sf-s0 for memory)
                run = read_run(run_dir)
                if run is None:
                    continue
                runs.append({"variant": variant, "seed": int(run_dir.name[len(variant) + 2 :]), "side": side, **run})
        for side in ("before", "after"):
            values = [r["success"] for r in runs if r["variant"] == variant and r["side"] == side]
            if values:
                per_variant.setdefault(variant, {})[side] = {
                    "seeds": len(values),
                    "mean_success": float(np.mean(values)),
                    "min": float(np.min(values)),
                    "max": float(np.max(values)),
                }
    if args.png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        variants = list(per_variant)
        fig, axes = plt.subplots(1, len(variants), figsize=(5 * len(variants), 3.6), squeeze=False)
        for ax, variant in zip(axes[0], variants):
            for r in (r for r in runs if r["variant"] == variant):
                x, y = r["curve"]
                smooth = np.convolve(y, np.ones(20) / 20, mode="valid")
                style = "--" if r["side"] == "before" else "-"
                ax.plot(x[19:] / 1e6, smooth, style, color=f"C{r['seed']}", label=f"{r['side']} s{r['seed']}")
            ax.set_title(f"{variant}: training success (20-rollout mean)")
            ax.set_xlabel("env steps (M)")
            ax.set_ylim(0, 1)
            ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(args.png, dpi=110)
    if args.md:
        lines = [
            "| variant | seed | loop | held-out Success | ep 1 / ep 2 / ep 5 | EndSame | training time (s) "
            "| env-steps/s |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for r in sorted(runs, key=lambda r: (r["variant"], r["seed"], r["side"] != "before")):
            ep = r["success_by_episode"]
            lines.append(
                f"| {r['variant']} | {r['seed']} | {r['side']} | {r['success']:.3f} | "
                f"{ep[0]:.3f} / {ep[1]:.3f} / {ep[-1]:.3f} | {r['error_modes']['EndSame']:.3f} | "
                f"{r['train_wall_s']:,.0f} | {r['env_steps_per_s']:,.0f} |"
            )
        args.md.write_text("\n".join(lines) + "\n")
    for r in runs:
        r.pop("curve")
    print(json.dumps({"runs": runs, "variants": per_variant}))


if __name__ == "__main__":
    main()
