"""The before-and-after figure of docs/presets.md (issue 55): validation success by the third test episode
against env steps and against training minutes, from the screening runs' result.json (one thread each,
beside one other run) and the new default's runs alone (alone-s*/result.json).

    python docs/results/time-to-bar/plot.py   # writes docs/results/time-to-bar/before-after.png
"""

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).resolve().parent
CURVES = [
    ("screen/base-s0", "before: minibatches of 16 (beside one run, 1 thread)", "tab:gray", "-"),
    ("screen/mb8-s0", "minibatches of 8 (beside one run, 1 thread)", "tab:blue", "--"),
    ("screen/mb4-s0", "after: minibatches of 4 (beside one run, 1 thread)", "tab:red", "-"),
    *[(f"alone-s{s}", f"the new default alone, seed {s} (2 threads)", "tab:green", ":") for s in range(3)],
]


def main() -> None:
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for name, label, colour, style in CURVES:
        path = HERE / name / "result.json"
        if not path.exists():
            continue
        evals = json.loads(path.read_text())["evaluations"]
        ep3 = [e["success_by_episode"][2] for e in evals]
        axes[0].plot([e["env_steps"] / 1e6 for e in evals], ep3, style, color=colour, label=label)
        axes[1].plot([e["train_minutes"] for e in evals], ep3, style, color=colour, label=label)
    for ax in axes:
        ax.axhline(0.85, color="k", lw=0.5)
        ax.grid(alpha=0.3)
    axes[0].set_xlabel("env steps (M)")
    axes[1].set_xlabel("training minutes (evaluations apart)")
    axes[0].set_ylabel("validation success by the 3rd episode (200 tasks)")
    axes[1].legend(fontsize=7, loc="lower right")
    fig.suptitle("The grid's default before and after minibatches of 4 trials (the bar's third episode: 0.85)")
    fig.tight_layout()
    fig.savefig(HERE / "before-after.png", dpi=110)


if __name__ == "__main__":
    main()
