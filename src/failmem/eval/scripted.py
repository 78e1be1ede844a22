"""Scripted agents: ``random``, the gridworld ``oracle`` and the ``teacher`` of any env that has one.

The oracle reads the privileged state (its own cell, the blocks' cells) from the env's info, but learns
which blocks are traps only from what the protocol gives it: the failed episodes in its memory bank (the
last step of each shows the move onto the trap), or, when the context spans episodes, its own record of the
earlier episodes of the trial. It walks a shortest path, around the other blocks, to the nearest block it
has not failed on. With X blocks and a uniform goal its success by episode is the best possible,
min(k / X, 1) for episode k.

The ``teacher`` agent acts by the env's teacher (:class:`failmem.envs.base.Teacher`), the label the
recovery training distils, knowing only what the protocol showed it: which object each stored episode and
each earlier episode of its context ended on. On the built-in envs it reproduces the oracle (tests).
"""

from __future__ import annotations

import numpy as np

from failmem.envs.base import INFO_HIT, INFO_IS_SUCCESS, INFO_STATE
from failmem.envs.gridworld import MOVES, UNREACHABLE, distance_fields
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


class GridworldOracle:
    """Shortest path to the nearest block not yet failed on (see the module docstring)."""

    def __init__(self, num_envs: int, size: int, num_blocks: int):
        self.num_envs, self.size, self.num_blocks = num_envs, size, num_blocks
        self.failed_cells = np.full((num_envs, 0, 2), -1, np.int64)  # cells the bank says were traps
        self.record = np.zeros((num_envs, num_blocks), bool)  # traps seen in this context
        self._forget = np.zeros(num_envs, bool)  # slots whose context was just wiped
        self._fields = None
        self._fields_of = None

    @staticmethod
    def _trap_cells(memory: list[MemoryRead], b: int) -> np.ndarray:
        """[b, N, 2] cell entered by the last step of every stored failed episode (-1 for empty slots)."""
        cells = [np.full((b, 0, 2), -1, np.int64)]
        for read in memory:
            last = read.states[-1].astype(np.int64) + MOVES[read.actions[-1]]  # [b, N, 2]
            failed = read.slot_mask & (read.rewards[-1] < 0)
            cells.append(np.where(failed[..., None], last, -1))
        return np.concatenate(cells, axis=1)

    def start(self, task_ids, memory):
        self.failed_cells = self._trap_cells(memory, self.num_envs)
        self.record[:] = False

    def restart(self, mask, memory, keep_context):
        if keep_context:
            return
        cells = self._trap_cells(memory, int(np.sum(mask)))
        if cells.shape[1] > self.failed_cells.shape[1]:
            pad = np.full((self.num_envs, cells.shape[1] - self.failed_cells.shape[1], 2), -1, np.int64)
            self.failed_cells = np.concatenate([self.failed_cells, pad], axis=1)
        self.failed_cells[mask] = -1
        self.failed_cells[mask, : cells.shape[1]] = cells
        self.record[mask] = False
        self._forget |= mask  # the hit that ended the episode is no longer remembered

    def observe(self, reward, done):
        pass

    def act(self, obs, prev_action, prev_reward, episode_start, info):
        pos, blocks = info["agent_pos"].astype(np.int64), info["block_pos"].astype(np.int64)
        b = self.num_envs
        # Own record: the transition that produced this observation hit a trap.
        trap = (info[INFO_HIT] >= 0) & ~info[INFO_IS_SUCCESS] & ~self._forget
        self._forget[:] = False
        self.record[np.arange(b)[trap], info[INFO_HIT][trap]] = True
        failed = self.record | (self.failed_cells[:, :, None, :] == blocks[:, None]).all(-1).any(1)
        if self._fields_of is None or not np.array_equal(self._fields_of, blocks):
            self._fields, self._fields_of = distance_fields(blocks, self.size), blocks.copy()
        rows = np.arange(b)
        here = self._fields[rows, :, pos[:, 0], pos[:, 1]]  # [B, X]
        here = np.where(failed, here + UNREACHABLE, here)  # untried blocks first
        target = here.argmin(1)
        field = self._fields[rows, target]  # [B, W, W]
        nxt = np.clip(pos[:, None, :] + MOVES[None], 0, self.size - 1)  # [B, 4, 2]
        cost = field[rows[:, None], nxt[..., 0], nxt[..., 1]]
        return cost.argmin(1), {}
