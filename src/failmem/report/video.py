"""``failmem video``: watch a trained agent's test episodes with its memory bank and its attention.

Each frame shows, for one task and step of the evaluation protocol: the agent's view; beside it every
stored trajectory of every bank the agent reads (one strip of thumbnails per stored episode, oldest first,
newest last) with the memory reader's attention on it (the mean over heads, as a bar and a number); the
action probabilities; and the task, episode, step and the outcome of the episodes so far. Agents without a
bank show the view and the probabilities. Frames are numpy arrays; text is drawn with Pillow's built-in
font; ``.mp4`` is written with imageio's ffmpeg plugin (the ``imageio-ffmpeg`` wheel carries ffmpeg) and
``.gif`` with Pillow.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from failmem.eval.trace import Tracer

VIEW = 192  # pixels of the agent's view
THUMB = 28  # pixels of a stored frame
PAD = 6
BAR = 60  # pixels of a full attention or probability bar
BG = (24, 24, 28)
FG = (235, 235, 235)
ACCENT = (80, 170, 255)


def _scale(frame: np.ndarray, size: int) -> np.ndarray:
    """uint8 [H, W, C] -> [size', size', 3], nearest neighbour by an integer factor (at least 1)."""
    frame = np.asarray(frame)
    if frame.shape[-1] == 1:
        frame = np.repeat(frame, 3, -1)
    f = max(1, size // max(frame.shape[:2]))
    return frame.repeat(f, 0).repeat(f, 1)[..., :3]


def _outcome(success: bool, hit: int, names) -> str:
    if success:
        return "success"
    return "timeout" if hit < 0 else f"trap {names(hit)}"


class FrameComposer:
    """Lays out one video frame (see the module docstring).

    Args:
        num_actions: A; action_names: their labels (default 0..A-1).
        banks: (name, N, L) of each bank the agent reads, in order.
        object_names: hit index -> label (default: the index itself).
    """

    def __init__(self, num_actions: int, banks: list[tuple[str, int, int]], action_names=None, object_names=None):
        self.num_actions, self.banks = num_actions, banks
        self.action_names = list(action_names or [str(a) for a in range(num_actions)])
        self.object_names = object_names or (lambda k: str(k))
        self.font = ImageFont.load_default()
        strip = max([length for _, _, length in banks], default=0) * (THUMB + 2) + BAR + 60
        self.width = PAD * 3 + VIEW + max(strip, 220)
        rows = sum(n for _, n, _ in banks) * (THUMB + 4) + len(banks) * 16
        self.height = max(PAD * 2 + 28 + VIEW + 16 + num_actions * 14, PAD * 2 + 28 + rows) + PAD

    def frame(self, obs, header: str, probs, action: int, bank_frames, attention, footer: str = "") -> np.ndarray:
        """uint8 [height, width, 3].

        Args:
            obs: the agent's view [H, W, C]; header / footer: text lines.
            probs: [A] (NaN: unknown); action: the action taken.
            bank_frames: per bank, the stored episodes as (frames uint8 [L, H, W, C], step_mask [L]) pairs,
                oldest first (only filled slots).
            attention: per bank, the weights [N] over its slots (mean over heads), or None.
        """
        img = Image.new("RGB", (self.width, self.height), BG)
        draw = ImageDraw.Draw(img)
        draw.text((PAD, PAD), header, fill=FG, font=self.font)
        if footer:
            draw.text((PAD, PAD + 12), footer, fill=(170, 170, 170), font=self.font)
        top = PAD + 28
        view = _scale(obs, VIEW)
        img.paste(Image.fromarray(view), (PAD, top))
        y = top + view.shape[0] + 6
        for a in range(self.num_actions):
            p = float(probs[a]) if probs is not None and len(probs) > a and np.isfinite(probs[a]) else None
            colour = ACCENT if a == action else (150, 150, 150)
            draw.text((PAD, y), f"{self.action_names[a]:>6}", fill=colour, font=self.font)
            if p is not None:
                draw.rectangle([PAD + 48, y + 2, PAD + 48 + int(BAR * p), y + 9], fill=colour)
                draw.text((PAD + 54 + BAR, y), f"{p:.2f}", fill=colour, font=self.font)
            y += 14
        x0, y = PAD * 2 + VIEW, top
        for (name, n, _), episodes, weights in zip(self.banks, bank_frames, attention):
            draw.text((x0, y), f"{name} bank: {len(episodes)}/{n}", fill=FG, font=self.font)
            y += 16
            for j, (frames, mask) in enumerate(episodes):
                x = x0
                for frame, stored in zip(frames, mask):
                    if stored:
                        img.paste(Image.fromarray(_scale(frame, THUMB)[:THUMB, :THUMB]), (x, y))
                    x += THUMB + 2
                if weights is not None and j < len(weights):
                    w = float(weights[j])
                    draw.rectangle([x + 4, y + 8, x + 4 + int(BAR * w), y + 18], fill=ACCENT)
                    draw.text((x + 8 + BAR, y + 8), f"{w:.2f}", fill=FG, font=self.font)
                y += THUMB + 4
        return np.asarray(img)


def task_video(tracer: Tracer, i: int, composer: FrameComposer, result) -> list[np.ndarray]:
    """The frames of task i of a trace recorded with ``frames=True`` (``result``: the protocol's
    EvalResult, for the outcomes of the earlier episodes; None leaves them out)."""
    names = composer.object_names
    task_id = int(tracer.task_ids[i])
    frames = []
    for _, row, b, reads in tracer.task_frames(i):
        k, t = int(row["episode"][b]), int(row["step"][b])
        done = []
        if result is not None:  # the protocol's order is the trace's
            done = [_outcome(bool(result.success[i, e]), int(result.hit[i, e]), names) for e in range(k)]
        header = f"task {task_id}   episode {k + 1}/{tracer.episodes}   step {t}"
        footer = "earlier: " + ", ".join(done) if done else "first episode: empty bank"
        bank_frames, attention = [], []
        for j, read in enumerate(reads or []):
            filled = np.flatnonzero(read.slot_mask[0])
            bank_frames.append([(read.obs[:, 0, n], read.step_mask[:, 0, n]) for n in filled])
            weights = row.get(f"attention{j}")
            attention.append(None if weights is None else weights[b].mean(0)[filled])
        probs = row.get("probs")
        frames.append(
            composer.frame(
                row["obs"][b],
                header,
                None if probs is None else probs[b],
                int(row["action"][b]),
                bank_frames,
                attention,
                footer,
            )  # fmt: skip
        )
    return frames


def write_video(frames: list[np.ndarray], path: Path, fps: int = 4) -> None:
    """``.mp4`` (H.264 through imageio-ffmpeg) or ``.gif`` (Pillow)."""
    path = Path(path)
    if path.suffix.lower() == ".gif":
        images = [Image.fromarray(f) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
        return
    import imageio.v2 as imageio

    h, w = frames[0].shape[:2]
    pad = [(0, (-h) % 16), (0, (-w) % 16), (0, 0)]  # H.264 wants sizes divisible by 2; 16 keeps every codec happy
    with imageio.get_writer(path, fps=fps, codec="libx264", quality=8, macro_block_size=1) as writer:
        for f in frames:
            writer.append_data(np.pad(f, pad))
