"""Measured size of the paper-scale memory bank: 40,000 tasks x 8 episodes x L steps.

    python benchmarks/archive/memory_bank_size.py [--length 6]

Prints the bytes held by the stored arrays and the whole allocation (tracemalloc), against the raw-pixel
figure (64x64x3 uint8 frames) that storing observations would need.
"""

import argparse
import json
import tracemalloc

import numpy as np

from failmem.memory import MemoryBank


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--length", type=int, default=6)
    parser.add_argument("--tasks", type=int, default=40_000)
    args = parser.parse_args()
    states = np.zeros((args.length, 2), np.int16)
    actions = np.zeros(args.length, np.int64)
    rewards = np.zeros(args.length, np.float32)
    tracemalloc.start()
    bank = MemoryBank(8, args.length, (2,), np.int16)
    for task in range(args.tasks):
        for _ in range(8):
            bank.add(task, states, actions, rewards, success=False)
    traced, _ = tracemalloc.get_traced_memory()
    raw = args.tasks * 8 * args.length * 64 * 64 * 3
    print(
        json.dumps(
            {
                "tasks": args.tasks,
                "episodes": bank.num_episodes(),
                "length": args.length,
                "array_bytes": bank.nbytes(),
                "allocated_bytes": traced,
                "raw_pixel_bytes": raw,
            }
        )
    )


if __name__ == "__main__":
    main()
