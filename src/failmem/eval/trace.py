"""What an agent saw and did in the evaluation protocol, step by step (``failmem eval --trace``, ``failmem video``).

A :class:`Tracer` wraps the agents that the protocol builds (:func:`failmem.report.trained.evaluate_policy`
takes it) and records, for every task and step of its K test episodes: the action, the action
probabilities, every memory reader's attention over its bank's slots and which slots were filled, the
reward, and (for videos) the observation and the bank snapshots each episode started with. The numbers the
agent computes are the same with and without the tracer (tested).

The trace file (``Tracer.save``, numpy ``.npz``), for n tasks, S steps (the longest task's) and K episodes::

    task_ids      int64 [n]
    valid         bool [S, n]        step s of task i is part of its K episodes
    episode       int64 [S, n]       index of the step's test episode (0..K-1)
    step          int64 [S, n]       step within its episode
    action        int64 [S, n]
    reward        float32 [S, n]
    probs         float32 [S, n, A]  (NaN where the agent reports none)
    attention{j}  float32 [S, n, heads, N]  memory reader j's weights over bank j's slots (0 on empty slots)
    slot_mask{j}  bool [S, n, N]     bank j's filled slots at that step
    goal_probs    float32 [S, n, X]  the goal head's probabilities over the goal's colour (runs trained
                                     with --ppo.goal-coef > 0 only)
    success, hit  [n, K]             each episode's outcome (hit: object it ended on, -1: none)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from failmem.memory.bank import MemoryRead


@dataclass
class _Segment:
    """One batch of the protocol: its tasks, per-step rows and bank snapshots."""

    task_ids: np.ndarray
    rows: list[dict] = field(default_factory=list)
    #: (step, slots int [m], one MemoryRead of those m slots per bank): the snapshot episodes start with.
    banks: list[tuple[int, np.ndarray, list[MemoryRead]]] = field(default_factory=list)


class TracedAgent:
    """An Agent that records what the agent it wraps does (see :class:`Tracer`)."""

    def __init__(self, inner, episodes: int, frames: bool, segments: list[_Segment]):
        self.inner, self.episodes, self.frames, self._segments = inner, episodes, frames, segments
        for agent in (inner, getattr(inner, "shared", None)):  # NetAgent, or FinetuneAgent's shared policy
            if agent is not None and hasattr(agent, "trace"):
                agent.trace = True

    def start(self, task_ids, memory):
        self.seg = _Segment(np.asarray(task_ids, np.int64).copy())
        self._segments.append(self.seg)
        self.episode = np.zeros(len(task_ids), np.int64)
        self.step = np.zeros(len(task_ids), np.int64)
        self.seg.banks.append((0, np.arange(len(task_ids)), [read.copy() for read in memory]))
        self.inner.start(task_ids, memory)

    def restart(self, mask, memory, keep_context):
        self.seg.banks.append((len(self.seg.rows), np.flatnonzero(mask), [read.copy() for read in memory]))
        self.inner.restart(mask, memory, keep_context)

    def act(self, obs, prev_action, prev_reward, episode_start, info):
        if self.seg.rows:
            self.episode += episode_start
            self.step = np.where(episode_start, 0, self.step + 1)
        actions, extras = self.inner.act(obs, prev_action, prev_reward, episode_start, info)
        row = {"action": np.asarray(actions, np.int64).copy(), "episode": self.episode.copy(), "step": self.step.copy()}
        row.update(
            {
                k: np.asarray(v).copy()
                for k, v in extras.items()
                if k in ("probs", "goal_probs") or k.startswith(("attention", "slot_mask"))
            }
        )
        if self.frames:
            row["obs"] = np.asarray(obs).copy()
        self.seg.rows.append(row)
        return actions, extras

    def observe(self, reward, done):
        self.seg.rows[-1]["reward"] = np.asarray(reward, np.float32).copy()
        self.inner.observe(reward, done)


class Tracer:
    """Wraps the protocol's agents and gathers their records into arrays (one segment per batch of tasks).

    Args:
        episodes: K, the test episodes per task (steps after a task's K-th episode are not valid).
        frames: also keep every observation and bank snapshot (for videos; memory grows with the steps).
    """

    def __init__(self, episodes: int, frames: bool = False):
        self.episodes, self.frames = episodes, frames
        self.segments: list[_Segment] = []

    @property
    def task_ids(self) -> np.ndarray:
        """int64 [n]: the traced tasks, in the protocol's order (the trace's and the EvalResult's)."""
        return np.concatenate([seg.task_ids for seg in self.segments])

    def wrap(self, agent) -> TracedAgent:
        return TracedAgent(agent, self.episodes, self.frames, self.segments)

    def arrays(self, result=None) -> dict[str, np.ndarray]:
        """The trace as arrays (module docstring); ``result`` (the protocol's EvalResult) adds the outcomes."""
        steps = max(len(seg.rows) for seg in self.segments)
        n = sum(len(seg.task_ids) for seg in self.segments)
        keys = {k: v for seg in self.segments for row in seg.rows[:1] for k, v in row.items() if k != "obs"}
        out = {"task_ids": self.task_ids}
        fill = {"probs": np.nan, "episode": self.episodes, "step": -1, "action": -1, "reward": 0.0}
        for key, example in keys.items():
            arr = np.full((steps, n, *example.shape[1:]), fill.get(key, 0), example.dtype)
            first = 0
            for seg in self.segments:
                m = len(seg.task_ids)
                for s, row in enumerate(seg.rows):
                    if key in row:
                        arr[s, first : first + m] = row[key]
                first += m
            out[key] = arr
        if "probs" not in out:
            out["probs"] = np.full((steps, n, 0), np.nan, np.float32)
        out["valid"] = out["episode"] < self.episodes
        if result is not None:
            order = {int(t): i for i, t in enumerate(result.task_ids)}
            idx = [order[int(t)] for t in out["task_ids"]]
            out["success"], out["hit"] = result.success[idx], result.hit[idx]
        return out

    def save(self, path, result=None) -> None:
        np.savez_compressed(path, **self.arrays(result))

    def task_frames(self, i: int):
        """For task i (in trace order): per valid step, (observation, the bank snapshots it read as one
        MemoryRead of one slot per bank). Needs ``frames=True``."""
        first = 0
        for seg in self.segments:
            m = len(seg.task_ids)
            if i < first + m:
                break
            first += m
        b = i - first
        current = None
        for s, row in enumerate(seg.rows):
            for when, slots, reads in seg.banks:
                if when == s and b in slots:
                    j = int(np.flatnonzero(slots == b)[0])
                    current = [read.index(np.array([j])) for read in reads]
            if row["episode"][b] >= self.episodes:
                return
            yield s, row, b, current
