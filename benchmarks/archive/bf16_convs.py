"""fp32 against bf16 autocast for the pixel encoders on this CPU: what ``--model.bf16 auto`` decides.

    python benchmarks/archive/bf16_convs.py [--frames 256] [--threads 1] [--repeats 5] [--encoders nature impala]

Times one forward and backward of each encoder (the DQN CNN of the room's and the arm's cpu preset at
48x48, the IMPALA-CNN of the paper preset at 64x64) over a batch of uint8 frames, in fp32 and under bf16
autocast, and prints the ratio beside whether the CPU computes bf16 natively
(:func:`failmem.models.encoders.native_bf16`: AVX-512 BF16 or AMX). ``auto`` takes bf16 only where it is
native; elsewhere bf16 is emulated and slower. Best of ``--repeats`` after one warm-up; both precisions in
one process, side by side.
"""

import argparse
import json
import time

import torch

from failmem.models.encoders import make_encoder, native_bf16

#: Each encoder at the view size of the preset that uses it (48x48: the pixel envs' cpu preset; 64x64: paper).
SIZES = {"nature": 48, "impala": 64}


def seconds(encoder, frames: torch.Tensor, repeats: int) -> float:
    best = float("inf")
    for i in range(repeats + 1):
        start = time.perf_counter()
        encoder(frames).float().sum().backward()
        if i:  # the first is the warm-up
            best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=256)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--encoders", nargs="+", choices=sorted(SIZES), default=sorted(SIZES, reverse=True))
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    out = {
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "native_bf16": native_bf16(torch.device("cpu")),
        "threads": args.threads,
        "frames": args.frames,
    }
    for name in args.encoders:
        px = SIZES[name]
        frames = torch.randint(0, 256, (args.frames, px, px, 3), dtype=torch.uint8)
        ms = {}
        for bf16 in (False, True):
            encoder = make_encoder(name, (px, px, 3), 256, bf16, 0, False, False)
            ms["bf16" if bf16 else "fp32"] = 1000 * seconds(encoder, frames, args.repeats)
        out[f"{name}_{px}px_ms"] = {k: round(v, 1) for k, v in ms.items()}
        out[f"{name}_{px}px_bf16_over_fp32"] = round(ms["bf16"] / ms["fp32"], 2)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
