"""Where one training iteration spends its time: cProfile of ``--iterations`` rollouts and updates, banks full.

    python benchmarks/profile_train.py [--iterations 2] [--top 35] [train options, e.g. --env miniworld --threads 1]

Prints each iteration's rollout and update seconds and the profile's top functions by cumulative time.
"""

from __future__ import annotations

import cProfile
import dataclasses
import pstats
import sys
import tempfile
from pathlib import Path


def main(argv: list[str]) -> None:
    iterations, top = 2, 35
    for flag in ("--iterations", "--top"):
        if flag in argv:
            i = argv.index(flag)
            value = int(argv[i + 1])
            argv = argv[:i] + argv[i + 2 :]
            iterations, top = (value, top) if flag == "--iterations" else (iterations, value)
    from failmem.bench import fill_banks
    from failmem.config import parse_train_config
    from failmem.train import Trainer

    cfg = parse_train_config(argv, "profile_train.py")
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(dataclasses.replace(cfg, run_dir=Path(tmp)), quiet=True)
        fill_banks(trainer, iterations + 1)
        trainer.iterate()  # warm-up
        profile = cProfile.Profile()
        profile.enable()
        rows = [trainer.iterate() for _ in range(iterations)]
        profile.disable()
    for r in rows:
        print({k: round(r[k], 3) for k in ("rollout_s", "update_s", "env_steps_per_s")})
    pstats.Stats(profile).sort_stats("cumulative").print_stats(top)


if __name__ == "__main__":
    main(sys.argv[1:])
