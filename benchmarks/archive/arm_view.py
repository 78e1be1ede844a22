"""What the arm's camera shows of its balls, by camera (issue 38; the room's: room_view.py).

For each camera given (``--views EYE@TARGET@FOV``: ``--reacher.cam-eye``, ``--reacher.cam-target`` and
``--reacher.cam-fov``), on the same random tip positions (inside the balls' region, at the env's heights)
of random training tasks:

- **drawn**: the fraction of balls with at least one pixel of their colour in the frame, and their mean
  pixel count;
- **probe**: how well the cpu preset's encoder (the Nature CNN) learns, from that one frame, the teacher's
  move towards the red ball (:func:`failmem.envs.ur5_reacher.oracle_moves` with only ball 0 a candidate,
  one of 27 moves), held out, against always answering the most frequent move; **xy**: the same
  answers scored on the move's part in the table's plane only (one of 9: is the tip shown where it is
  against the ball), against its most frequent part.

    python benchmarks/archive/arm_view.py [--views 1.2,0,0.9@0.4,0,0@50 0.45,0,1.25@0.45,0,0@40] [--px 48]  (default:
                                  the paper preset's camera against the cpu preset's, ARM_TOP_CAMERA)
                                  [--frames 6000] [--epochs 6]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from room_view import fit_probe, parse_view_args

from failmem.envs.base import colour_mask
from failmem.envs.ur5_reacher import ACTIONS, ARM_TOP_CAMERA, ReacherConfig, URReacherEnv, layout, oracle_moves


def samples(cfg: ReacherConfig, n: int, seed: int) -> list[tuple[int, np.ndarray]]:
    """n (training task, tip target) pairs, the tip anywhere over the region at the env's heights."""
    rng = np.random.default_rng(seed)
    lo = np.array([cfg.region_x[0], cfg.region_y[0], cfg.z_range[0] + 0.06])
    hi = np.array([cfg.region_x[1], cfg.region_y[1], cfg.z_range[1]])
    return [(int(rng.integers(cfg.num_train_tasks)), rng.uniform(lo, hi)) for _ in range(n)]


def frames(env: URReacherEnv, pairs) -> tuple[np.ndarray, np.ndarray]:
    """uint8 [n, px, px, 3] views and float [n, 3] tips (where the inverse kinematics put it)."""
    views, tips = [], []
    for t, target in pairs:
        env.set_task(t)
        env.move_tip(target)
        views.append(env.render_obs())
        tips.append(env.tip())
    return np.stack(views), np.stack(tips)


def drawn(cfg: ReacherConfig, views: np.ndarray) -> dict:
    seen, pixels = [], []
    for img in views.astype(np.int64):
        for i in range(cfg.num_balls):
            mask = colour_mask(img, i)  # red, green, blue: ball i's channel
            seen.append(mask.any())
            pixels.append(int(mask.sum()))
    return {"balls": len(seen), "drawn": float(np.mean(seen)), "pixels": float(np.mean(pixels))}


def labels(cfg: ReacherConfig, pairs, tips: np.ndarray) -> np.ndarray:
    red = np.arange(cfg.num_balls) == 0
    return np.array([int(oracle_moves(layout(cfg, t)["balls"], tip, red)) for (t, _), tip in zip(pairs, tips)])


def camera(view: str) -> dict:
    """``EYE@TARGET@FOV`` (``x,y,z@x,y,z@degrees``) -> ReacherConfig's camera fields."""
    try:
        eye, target, fov = view.split("@")
        return {
            "cam_eye": tuple(float(v) for v in eye.split(",")),
            "cam_target": tuple(float(v) for v in target.split(",")),
            "cam_fov": float(fov),
        }
    except ValueError:
        raise SystemExit(f"--views: each is EYE@TARGET@FOV, e.g. 1.2,0,0.9@0.4,0,0@50 (got {view!r})") from None


def view_of(cam: dict) -> str:
    """ReacherConfig's camera fields -> ``EYE@TARGET@FOV`` (the inverse of :func:`camera`)."""
    return "@".join(
        [
            ",".join(f"{v:g}" for v in cam["cam_eye"]),
            ",".join(f"{v:g}" for v in cam["cam_target"]),
            f"{cam['cam_fov']:g}",
        ]
    )


#: The cameras compared by default: the paper preset's (the env's default, in front of the table) and the
#: cpu preset's (:data:`failmem.envs.ur5_reacher.ARM_TOP_CAMERA`, above it).
DEFAULT_VIEWS = [
    view_of({f: getattr(ReacherConfig(), f) for f in ("cam_eye", "cam_target", "cam_fov")}),
    view_of(ARM_TOP_CAMERA),
]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--views", nargs="+", default=DEFAULT_VIEWS)
    args = parse_view_args(p)
    rows = []
    for view in args.views:
        t0 = time.perf_counter()
        cfg = ReacherConfig(obs_px=args.px, **camera(view))
        env = URReacherEnv(cfg=cfg)
        train_p, test_p = samples(cfg, args.frames, 1), samples(cfg, max(args.frames // 6, 1), 2)
        (xtr, ttr), (xte, tte) = frames(env, train_p), frames(env, test_p)
        env.close()
        yte = labels(cfg, test_p, tte)
        fit = fit_probe(xtr, labels(cfg, train_p, ttr), xte, yte, len(ACTIONS), args.epochs, predictions=True)
        xy = yte // 3  # ACTIONS is the product of (-, 0, +) over x, y, z: z is the last digit
        fit |= {
            "xy_accuracy": float((fit.pop("predictions") // 3 == xy).mean()),
            "xy_majority": float(np.bincount(xy).max() / len(xy)),
        }
        row = {"view": view, "px": args.px, **drawn(cfg, xte), **fit}
        rows.append(row | {"seconds": time.perf_counter() - t0})
    if args.json:
        print(json.dumps(rows, indent=1))
        return
    print("| camera (eye @ target @ fov) | balls drawn | their pixels | move (27) | majority | xy (9) | majority |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(
            f"| {r['view']} | {r['drawn']:.3f} of {r['balls']} | {r['pixels']:.1f} of {r['px'] ** 2} "
            f"| {r['probe_accuracy']:.3f} | {r['majority']:.3f} | {r['xy_accuracy']:.3f} | {r['xy_majority']:.3f} |"
        )


if __name__ == "__main__":
    main()
