"""What the 3D room's first-person view shows of its boxes, by camera height (issue 38).

For each ``--miniworld.cam-height`` given, on the same random poses of random training tasks (the agent
anywhere in the room, not inside a box):

- **drawn**: of the boxes whose bearing lies inside the middle 50 degrees of the view, the fraction that
  has at least one pixel of its colour in the frame, their mean pixel count and how far down the frame
  their top edge starts (0: the top row, 1: the bottom);
- **probe**: how well the cpu preset's encoder (the Nature CNN) learns, from that one frame, the teacher's
  move towards the red box (:func:`failmem.envs.miniworld_boxes.oracle_moves` with only box 0 a candidate):
  held-out accuracy after ``--epochs`` passes over ``--frames`` frames, against always answering the most
  frequent move. One frame cannot show a box behind the agent, so no height reaches 1; a height where the
  probe stays at the majority answer is one where the encoder does not find the boxes at all.

    python benchmarks/archive/room_view.py [--heights 1.5 0.8] [--px 48] [--frames 6000] [--epochs 6]

Prints one markdown table (and ``--json``). About 50 s per height at the defaults on one thread.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
import torch
from torch import nn

from failmem.envs.base import colour_mask
from failmem.envs.miniworld_boxes import MiniWorldBoxesEnv, MiniWorldConfig, layout, oracle_moves
from failmem.models.encoders import make_encoder


def poses(cfg: MiniWorldConfig, n: int, seed: int) -> list[tuple[int, np.ndarray]]:
    """n (training task, pose) pairs, the agent at least 0.9 m from every box's centre."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        t = int(rng.integers(cfg.num_train_tasks))
        boxes = layout(cfg, t)["boxes"]
        while True:
            a = rng.uniform(0.45, cfg.room_size - 0.45, 2)
            if all(np.linalg.norm(a - q) > 0.9 for q in boxes):
                break
        out.append((t, np.array([a[0], a[1], rng.uniform(0, 2 * math.pi)])))
    return out


def frames(env: MiniWorldBoxesEnv, samples) -> np.ndarray:
    """uint8 [n, px, px, 3], the agent's view at each (task, pose)."""
    out = []
    for t, pose in samples:
        env.set_task(t)
        env.set_pose(pose)
        out.append(env.world.render_obs())
    return np.stack(out)


def drawn(cfg: MiniWorldConfig, samples, views: np.ndarray) -> dict:
    """How much of the boxes in front of the agent the views show (the module docstring)."""
    seen, pixels, top = [], [], []
    for (t, pose), img in zip(samples, views.astype(np.int64)):
        for i, box in enumerate(layout(cfg, t)["boxes"]):
            rel = box - pose[:2]
            bearing = (math.atan2(-rel[1], rel[0]) - pose[2] + math.pi) % (2 * math.pi) - math.pi  # MiniWorld's
            if abs(bearing) >= math.radians(25):  # dir_vec is (cos d, 0, -sin d)
                continue
            mask = colour_mask(img, i)  # red, green, blue: box i's channel
            seen.append(mask.any())
            pixels.append(int(mask.sum()))
            if mask.any():
                top.append(np.flatnonzero(mask.any(1)).min() / img.shape[0])
    return {
        "boxes_in_front": len(seen),
        "drawn": float(np.mean(seen)),
        "pixels": float(np.mean(pixels)),
        "top_row": float(np.mean(top)) if top else float("nan"),
    }


def fit_probe(xtr, ytr, xte, yte, classes: int, epochs: int, seed: int = 0, predictions: bool = False) -> dict:
    """Held-out accuracy of the Nature CNN and a linear head trained on (frame uint8 [n, H, W, 3], move int
    [n]) pairs for ``epochs`` passes (Adam 5e-4, batches of 64), and the majority move's share (and, with
    ``predictions``, the held-out answers as ``predictions``: int [n])."""
    torch.manual_seed(seed)
    xtr, xte, ytr, yte = (torch.as_tensor(np.asarray(a)) for a in (xtr, xte, ytr, yte))
    enc = make_encoder("nature", tuple(xtr.shape[1:]), 256, False, 0)
    head = nn.Linear(256, classes)
    opt = torch.optim.Adam([*enc.parameters(), *head.parameters()], 5e-4)
    for _ in range(epochs):
        perm = torch.randperm(len(xtr))
        for i in range(0, len(perm), 64):
            j = perm[i : i + 64]
            loss = nn.functional.cross_entropy(head(torch.relu(enc(xtr[j]))), ytr[j])
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        pred = head(torch.relu(enc(xte))).argmax(-1)
    pred, yte = pred.numpy(), yte.numpy()
    out = {"probe_accuracy": float((pred == yte).mean()), "majority": float(np.bincount(yte).max() / len(yte))}
    return out | ({"predictions": pred} if predictions else {})


def probe(cfg: MiniWorldConfig, train, test, epochs: int, seed: int = 0) -> dict:
    """The teacher's move towards the red box, from one frame (:func:`fit_probe`)."""
    red = np.arange(cfg.num_boxes) == 0

    def labels(samples):
        return np.array([int(oracle_moves(cfg, layout(cfg, t)["boxes"], pose, red)) for t, pose in samples])

    (xtr, str_), (xte, ste) = train, test
    return fit_probe(xtr, labels(str_), xte, labels(ste), 3, epochs, seed)


def parse_view_args(p: argparse.ArgumentParser) -> argparse.Namespace:
    """The options every view benchmark shares (view size, probe size, threads, --json), parsed; sets the
    torch threads."""
    p.add_argument("--px", type=int, default=48)
    p.add_argument("--frames", type=int, default=6000, help="training frames of the probe (held out: a sixth)")
    p.add_argument("--epochs", type=int, default=6)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    return args


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--heights", type=float, nargs="+", default=[1.5, 0.8])
    args = parse_view_args(p)
    rows = []
    for h in args.heights:
        t0 = time.perf_counter()
        cfg = MiniWorldConfig(obs_px=args.px, cam_height=h)
        env = MiniWorldBoxesEnv(cfg=cfg)
        train_s, test_s = poses(cfg, args.frames, 1), poses(cfg, max(args.frames // 6, 1), 2)
        train, test = (frames(env, train_s), train_s), (frames(env, test_s), test_s)
        env.close()
        row = {"cam_height": h, "px": args.px, **drawn(cfg, test_s, test[0]), **probe(cfg, train, test, args.epochs)}
        rows.append(row | {"seconds": time.perf_counter() - t0})
    if args.json:
        print(json.dumps(rows, indent=1))
        return
    print(
        "| camera height (m) | boxes in front drawn | their pixels | top edge (0 top, 1 bottom)"
        " | probe accuracy | majority move |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(
            f"| {r['cam_height']:g} | {r['drawn']:.3f} of {r['boxes_in_front']} "
            f"| {r['pixels']:.0f} of {r['px'] ** 2} | "
            f"{r['top_row']:.2f} | {r['probe_accuracy']:.3f} | {r['majority']:.3f} |"
        )


if __name__ == "__main__":
    main()
