"""Scripted agents: ``random`` and the ``teacher`` of any env that has one.

The ``teacher`` agent acts by the env's teacher (:class:`failmem.envs.base.Teacher`), the label the
recovery training distils, knowing only what the protocol showed it: which object each stored episode and
each earlier episode of its context ended on. On the built-in envs it reproduces the oracle (tests).

Each built-in env's scripted ``oracle`` lives with the env (its spec's ``oracle``:
:class:`failmem.envs.gridworld.GridworldOracle`, the room's and the arm's); it reads the privileged state
but learns which objects are traps only from what the protocol gives it, so its success by episode is the
best possible, min(k / X, 1) for episode k with X objects and a uniform goal.
"""

from __future__ import annotations

import numpy as np

from failmem.envs.base import INFO_HIT, INFO_IS_SUCCESS, INFO_STATE
from failmem.memory.bank import MemoryRead


class RandomAgent:
    """Uniform random actions."""

    def __init__(self, num_envs: int, num_actions: int, seed: int = 0):
        self.rng = np.random.default_rng(seed)
        self.num_envs, self.num_actions = num_envs, num_actions

    def start(self, task_ids, memory):
        pass

    def restart(self, mask, memory, keep_context):
        pass

    def observe(self, reward, done):
        pass

    def act(self, obs, prev_action, prev_reward, episode_start, info):
        return self.rng.integers(0, self.num_actions, self.num_envs), {}


class TeacherAgent:
    """Acts by ``env.untried_moves`` (the first of the teacher's moves; a random one where it has none),
    given what it was shown: the stored episodes' ``hits`` and, within its context, its own episodes' ends.

    Args:
        env: a TaskEnv with a teacher (its ``untried_moves`` is called with the states of ``info``).
        num_envs: B.
        seed: for the moves of steps the teacher leaves unlabelled.
        told: int8 [B, X], what each slot is told before it is shown anything (the ``known`` code of
            :meth:`failmem.envs.base.Teacher.untried_moves`; None: nothing). Told that every object but k
            is a trap, it walks onto k (the failure probe's walks).
    """

    def __init__(self, env, num_envs: int, seed: int = 0, told: np.ndarray | None = None):
        self.env, self.num_envs = env, num_envs
        self.told = np.zeros((num_envs, env.num_objects), np.int8) if told is None else np.asarray(told, np.int8)
        self.known = self.told.copy()
        self.task_ids = np.zeros(num_envs, np.int64)
        self._forget = np.zeros(num_envs, bool)
        self.rng = np.random.default_rng(seed)

    def _shown(self, memory: list[MemoryRead], slots: np.ndarray) -> None:
        for read in memory:
            if read.hits is None:
                continue
            ended = read.slot_mask & (read.hits >= 0)  # [b, N]
            outcome = np.where(read.rewards[-1] > 0, 2, 1)  # the last step's reward: success or trap
            for j, b in enumerate(slots):
                for n in np.flatnonzero(ended[j]):
                    self.known[b, read.hits[j, n]] = max(self.known[b, read.hits[j, n]], outcome[j, n])

    def start(self, task_ids, memory):
        self.task_ids = np.asarray(task_ids, np.int64).copy()
        self.known[:] = self.told
        self._shown(memory, np.arange(self.num_envs))

    def restart(self, mask, memory, keep_context):
        if keep_context:
            return
        slots = np.flatnonzero(mask)
        self.known[slots] = self.told[slots]
        self._forget[slots] = True  # the end that restarted them is outside the new context
        self._shown(memory, slots)

    def observe(self, reward, done):
        pass

    def act(self, obs, prev_action, prev_reward, episode_start, info):
        hit = np.asarray(info[INFO_HIT])
        ended = (hit >= 0) & ~self._forget
        self._forget[:] = False
        rows = np.flatnonzero(ended)
        outcome = np.where(np.asarray(info[INFO_IS_SUCCESS])[rows], 2, 1).astype(np.int8)
        self.known[rows, hit[rows]] = np.maximum(self.known[rows, hit[rows]], outcome)
        moves = self.env.untried_moves(self.task_ids, np.asarray(info[INFO_STATE]), self.known)  # [B, A]
        random = self.rng.integers(0, moves.shape[-1], self.num_envs)
        return np.where(moves.any(-1), moves.argmax(-1), random), {}
