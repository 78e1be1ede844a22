"""What one frame of the 3D room costs, and whether MiniWorld's multisampling is a lever (issue 38).

MiniWorld draws its observations into a framebuffer with 8 MSAA samples. This swaps in one of each
``--samples`` count, draws ``--frames`` frames of the same pose, and reports milliseconds a frame and
whether the frames differ from the env's own (under llvmpipe, the software rasteriser of a CPU machine,
they do not: the samples are not a lever there).

    python benchmarks/archive/room_render.py [--px 48] [--frames 300] [--samples 1 2 4 8]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import time

import numpy as np

from failmem.envs.miniworld_boxes import MiniWorldBoxesEnv, MiniWorldConfig


def time_frames(world, n: int) -> tuple[float, np.ndarray]:
    t0 = time.perf_counter()
    for _ in range(n):
        img = world.render_obs()
    return (time.perf_counter() - t0) / n * 1e3, img


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--px", type=int, default=48)
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--samples", type=int, nargs="+", default=[1, 2, 4, 8])
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    env = MiniWorldBoxesEnv(cfg=MiniWorldConfig(obs_px=a.px, cam_height=0.8))
    from miniworld.opengl import FrameBuffer  # after the env: it sets up headless rendering first

    env.reset(options={"task": 1})
    ms, own = time_frames(env.world, a.frames)
    rows = [{"samples": "MiniWorld's (8)", "ms_per_frame": ms, "pixels_differing": 0.0}]
    for s in a.samples:
        with contextlib.redirect_stdout(io.StringIO()):  # MiniWorld prints its fallback to fewer samples
            env.world.obs_fb = FrameBuffer(a.px, a.px, s)
        ms, img = time_frames(env.world, a.frames)
        rows.append({"samples": s, "ms_per_frame": ms, "pixels_differing": float((img != own).any(-1).mean())})
    env.close()
    if a.json:
        print(json.dumps(rows))
        return
    print("| MSAA samples | ms a frame | pixels differing from the env's frame |")
    print("| --- | --- | --- |")
    for r in rows:
        print(f"| {r['samples']} | {r['ms_per_frame']:.3f} | {r['pixels_differing']:.3f} |")


if __name__ == "__main__":
    main()
