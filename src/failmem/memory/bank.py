"""The per-task memory bank (paper section 2).

For every task the bank keeps up to ``capacity`` (N) past episodes, each cut to its last ``length`` (L)
steps, across trials. Which episodes enter is the *admission rule*:

- ``failures`` (the paper's Memory agent): only failed episodes;
- ``successes``: only successful ones (the second bank of Memory S&F);
- ``all``: both in one bank (Memory S&F Mix).

When a task's bank is full, ``evict_oldest`` drops the oldest episode (FIFO, the default), ``clear``
empties it first (the success bank of Memory S&F, paper 3.4) and ``clear_successes`` drops every stored
success first, keeping the failures in order, then the oldest episode if there was none (the one bank of
Memory S&F Mix, where the paper clears the successes when the bank is full).

A stored step is ``(state, action, reward)``: the compact state of the observation the agent acted on
(rendered back to an observation on read), the action it took and the reward that action earned, so the
last step of a failed episode shows the move onto the trap and its -1. Task banks are created lazily, the
first time a task admits an episode.

Drawing a 3D view costs about as much as an env step, and a task's bank is read at the start of each of its
episodes, so a bank with ``frames_mb`` > 0 also keeps the observations of its stored steps: those the
episode was acted on (``add(..., obs=)``) and those a read had to draw. They are the same frames ``render``
draws from the states (the envs test it), so keeping them changes no result, only the time. When they pass
``frames_mb``, the frames of the task read longest ago are dropped (drawn again at its next read). They are
not part of ``state_dict``: a resumed run draws them again.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from failmem.errors import ConfigError, check_non_negative

Admit = Literal["failures", "successes", "all"]
WhenFull = Literal["evict_oldest", "clear", "clear_successes"]
ADMIT_RULES = ("failures", "successes", "all")
WHEN_FULL_RULES = ("evict_oldest", "clear", "clear_successes")


@dataclass
class MemoryRead:
    """A padded snapshot of the banks of B tasks, oldest episode first, steps right-aligned.

    Step ``L-1`` of a slot is the last step of its episode; a shorter episode is padded at the front.

    Attributes:
        states: [L, B, N, *state_shape] compact states.
        actions: int64 [L, B, N].
        rewards: float32 [L, B, N].
        step_mask: bool [L, B, N], True on stored steps.
        slot_mask: bool [B, N], True on stored episodes.
        obs: uint8 [L, B, N, H, W, C] rendered observations, or None if not rendered.
        hits: int64 [B, N], the object each stored episode ended on (-1: none, a timeout or a cut; also
            for empty slots). A label for training only (``--ppo.hit-coef``): the policy never sees it.
    """

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    step_mask: np.ndarray
    slot_mask: np.ndarray
    obs: np.ndarray | None = None
    hits: np.ndarray | None = None

    @property
    def num_slots(self) -> int:
        return self.slot_mask.shape[1]

    #: The arrays laid out [L, B, N, ...] (``obs`` may be None); ``slot_mask`` is [B, N].
    STEP_ARRAYS = ("states", "actions", "rewards", "step_mask", "obs")

    def map(self, step_fn, slot_fn) -> MemoryRead:
        """A snapshot whose step arrays are ``step_fn(array)`` and whose slot_mask is ``slot_fn(slot_mask)``."""
        steps = {f: None if getattr(self, f) is None else step_fn(getattr(self, f)) for f in self.STEP_ARRAYS}
        hits = None if self.hits is None else slot_fn(self.hits)
        return MemoryRead(**steps, slot_mask=slot_fn(self.slot_mask), hits=hits)

    def index(self, b: np.ndarray | slice) -> MemoryRead:
        """The snapshot of a subset of the B tasks (axis 1 of step arrays, axis 0 of slot_mask)."""
        return self.map(lambda a: a[:, b], lambda m: m[b])

    def copy(self) -> MemoryRead:
        return self.map(np.copy, np.copy)

    def assign(self, b: np.ndarray, other: MemoryRead) -> None:
        """Overwrite the snapshot of the tasks b (indices into B) with ``other`` (a read of len(b) tasks)."""
        for f in self.STEP_ARRAYS:
            if getattr(self, f) is not None:
                getattr(self, f)[:, b] = getattr(other, f)
        self.slot_mask[b] = other.slot_mask
        if self.hits is not None:
            self.hits[b] = other.hits


def pool_by_episode(reads: list[MemoryRead]) -> tuple[MemoryRead, np.ndarray]:
    """The snapshots that a trial's episodes read, as one pool of distinct stored episodes per trial.

    With banks written at every episode's end, episode k of trial b reads ``reads[k]`` column b; successive
    snapshots share most of their stored episodes. The pool keeps each distinct one once, so that the
    update embeds it once.

    Returns:
        the pool, a MemoryRead of B trials and P slots (slot_mask: slot holds an episode), and
        ``visible`` bool [K, B, P]: which pool slots episode k read (the reader's attention does not depend
        on the order of the slots; an episode stored twice is two pool slots).
    """
    k, b = len(reads), reads[0].slot_mask.shape[0]
    keys: list[dict] = [{} for _ in range(b)]
    where = np.full((k, b, reads[0].num_slots), -1, np.int64)  # pool slot of (k, b, n)
    source: list[list[tuple[int, int]]] = [[] for _ in range(b)]  # pool slot p of trial b <- (k, n)
    for e, read in enumerate(reads):
        for j in range(b):
            seen: dict = {}
            for n in np.flatnonzero(read.slot_mask[j]):
                content = tuple(
                    getattr(read, f)[:, j, n].tobytes() for f in ("states", "actions", "rewards", "step_mask")
                )
                # Two equal stored episodes are two keys of the attention: keep the multiplicity.
                seen[content] = seen.get(content, -1) + 1
                key = (content, seen[content])
                if key not in keys[j]:
                    keys[j][key] = len(source[j])
                    source[j].append((e, n))
                where[e, j, n] = keys[j][key]
    p = max(1, max(len(s) for s in source))
    pool = reads[0].map(
        lambda a: np.zeros((a.shape[0], b, p, *a.shape[3:]), a.dtype), lambda m: np.zeros((b, p), m.dtype)
    )
    if pool.hits is not None:
        pool.hits[:] = -1
    for j in range(b):
        for slot, (e, n) in enumerate(source[j]):
            for f in MemoryRead.STEP_ARRAYS:
                if getattr(pool, f) is not None:
                    getattr(pool, f)[:, j, slot] = getattr(reads[e], f)[:, j, n]
            pool.slot_mask[j, slot] = True
            if pool.hits is not None:
                pool.hits[j, slot] = reads[e].hits[j, n]
    visible = np.zeros((k, b, p), bool)
    ek, bj, _ = np.nonzero(where >= 0)
    visible[ek, bj, where[where >= 0]] = True
    return pool, visible


class _TaskBank:
    """The stored episodes of one task: a ring of N slots of L steps."""

    __slots__ = ("states", "actions", "rewards", "lengths", "hits", "success", "count", "head", "frames", "framed")

    def __init__(self, n: int, length: int, state_shape: tuple, state_dtype: np.dtype):
        self.states = np.zeros((n, length, *state_shape), state_dtype)
        self.actions = np.zeros((n, length), np.int16)
        self.rewards = np.zeros((n, length), np.float32)
        self.lengths = np.zeros(n, np.int16)
        self.hits = np.full(n, -1, np.int16)  # the object each episode ended on (-1: none)
        self.success = np.zeros(n, bool)  # each episode's label
        self.count = 0  # stored episodes
        self.head = 0  # slot the next episode is written to
        self.frames: np.ndarray | None = None  # uint8 [N, L, H, W, C], the kept observations (frames_mb > 0)
        self.framed = np.zeros((n, length), bool)  # which steps' observations are in ``frames``

    def order(self) -> np.ndarray:
        """Slot indices from the oldest stored episode to the newest."""
        n = len(self.lengths)
        return (self.head - self.count + np.arange(self.count)) % n

    def nbytes(self) -> int:
        return sum(getattr(self, f).nbytes for f in self.ARRAYS)

    #: The per-slot arrays, in slot order.
    ARRAYS = ("states", "actions", "rewards", "lengths", "hits", "success")

    def keep_only(self, slots: np.ndarray) -> None:
        """Keep the episodes in ``slots`` (oldest first), packed from slot 0."""
        for f in self.ARRAYS:
            a = getattr(self, f)
            kept = a[slots].copy()
            a[len(slots) :] = 0 if f != "hits" else -1
            a[: len(slots)] = kept
        framed = self.framed[slots].copy()
        self.framed[:] = False
        self.framed[: len(slots)] = framed
        if self.frames is not None:
            self.frames[: len(slots)] = self.frames[slots].copy()
        self.count = len(slots)
        self.head = self.count % len(self.lengths)


class MemoryBank:
    """Memory banks for every task, keyed by task id.

    Args:
        capacity: N, episodes kept per task.
        length: L, the last L steps of each episode are kept (L >= the episode limit keeps whole episodes).
        state_shape, state_dtype: one step's compact state (the env's ``state_space``).
        admit: which episodes enter (``failures``, ``successes`` or ``all``).
        when_full: ``evict_oldest`` (FIFO) or ``clear``.
        frames_mb: keep the observations of the stored steps, up to this many megabytes over all tasks
            (0: draw every stored step at every read); see the module's docstring.
    """

    def __init__(
        self,
        capacity: int,
        length: int,
        state_shape: tuple[int, ...],
        state_dtype: np.dtype | type,
        admit: Admit = "failures",
        when_full: WhenFull = "evict_oldest",
        frames_mb: float = 0,
    ):
        if capacity < 1:
            raise ConfigError(f"--memory.capacity must be positive (got {capacity})")
        if length < 1:
            raise ConfigError(f"--memory.length must be positive (got {length})")
        if admit not in ADMIT_RULES:
            raise ValueError(f"MemoryBank's admit must be one of {', '.join(ADMIT_RULES)} (got {admit!r})")
        if when_full not in WHEN_FULL_RULES:
            raise ValueError(f"MemoryBank's when_full must be one of {', '.join(WHEN_FULL_RULES)} (got {when_full!r})")
        self.capacity, self.length = capacity, length
        self.state_shape, self.state_dtype = tuple(state_shape), np.dtype(state_dtype)
        self.admit, self.when_full = admit, when_full
        check_non_negative({"--memory.frames-mb": frames_mb})
        self.frames_bytes = int(frames_mb * 2**20)
        self._banks: dict[int, _TaskBank] = {}
        self._framed_tasks: OrderedDict[int, None] = OrderedDict()  # tasks holding frames, least recent first
        self.frames_drawn = 0  # stored steps a read had to draw (the rest came from kept frames)
        self._obs_shape: tuple | None = None  # one observation's shape, once seen

    # -- writing --------------------------------------------------------------------------------------
    def admits(self, success: bool) -> bool:
        return self.admit == "all" or (self.admit == "successes") == bool(success)

    def add(
        self,
        task_id: int,
        states: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        success: bool,
        hit: int = -1,
        obs: np.ndarray | None = None,
    ) -> bool:
        """Offer one finished episode to the task's bank; returns whether it was admitted.

        Args:
            states: [l, *state_shape] the episode's states in order (any l >= 1; only the last L are kept).
            actions: int [l].
            rewards: float [l].
            success: the episode's label f(episode).
            hit: the object the episode ended on (-1: none), kept as a training label (``MemoryRead.hits``).
            obs: uint8 [l, H, W, C], the observations the states stand for (kept if ``frames_mb`` > 0).
        """
        if not self.admits(success):
            return False
        n_steps = len(actions)
        if n_steps < 1 or len(states) != n_steps or len(rewards) != n_steps:
            raise ValueError(
                f"an episode needs matching states, actions and rewards (got {len(states)}, {n_steps}, {len(rewards)})"
            )
        bank = self._banks.get(int(task_id))
        if bank is None:
            bank = self._banks[int(task_id)] = _TaskBank(self.capacity, self.length, self.state_shape, self.state_dtype)
        if bank.count == self.capacity and self.when_full == "clear":
            bank.count = 0
            bank.framed[:] = False
        elif bank.count == self.capacity and self.when_full == "clear_successes":
            order = bank.order()
            failures = order[~bank.success[order]]
            if len(failures) < len(order):
                bank.keep_only(failures)
        keep = min(n_steps, self.length)
        slot = bank.head
        bank.states[slot] = 0
        bank.actions[slot] = 0
        bank.rewards[slot] = 0
        bank.states[slot, self.length - keep :] = states[n_steps - keep :]
        bank.actions[slot, self.length - keep :] = actions[n_steps - keep :]
        bank.rewards[slot, self.length - keep :] = rewards[n_steps - keep :]
        bank.lengths[slot] = keep
        bank.framed[slot] = False
        if obs is not None and self.frames_bytes:
            self._obs_shape = tuple(np.shape(obs)[1:])
            frames = self._frames_of(int(task_id), bank, self._obs_shape)
            if frames is not None:
                frames[slot, self.length - keep :] = obs[n_steps - keep :]
                bank.framed[slot, self.length - keep :] = True
        bank.hits[slot] = hit
        bank.success[slot] = bool(success)
        bank.head = (slot + 1) % self.capacity
        bank.count = min(bank.count + 1, self.capacity)
        return True

    def _frames_of(self, task: int, bank: _TaskBank, shape: tuple) -> np.ndarray | None:
        """The task's kept frames [N, L, *shape] (made on first use), now the most recent; the frames of the
        tasks read longest ago are dropped to stay within ``frames_mb``. None if one task's do not fit."""
        if bank.frames is None:
            size = self.capacity * self.length * int(np.prod(shape))
            if size > self.frames_bytes:
                return None
            while self._framed_tasks and (len(self._framed_tasks) + 1) * size > self.frames_bytes:
                old = self._banks.get(self._framed_tasks.popitem(last=False)[0])
                if old is not None:
                    old.frames, old.framed[:] = None, False
            bank.frames = np.zeros((self.capacity, self.length, *shape), np.uint8)
        self._framed_tasks[task] = None
        self._framed_tasks.move_to_end(task)
        return bank.frames

    def clear(self, task_id: int | None = None) -> None:
        """Empty one task's bank, or every bank."""
        if task_id is None:
            self._banks.clear()
            self._framed_tasks.clear()
        else:
            self._banks.pop(int(task_id), None)
            self._framed_tasks.pop(int(task_id), None)

    # -- reading --------------------------------------------------------------------------------------
    def count(self, task_id: int) -> int:
        bank = self._banks.get(int(task_id))
        return 0 if bank is None else bank.count

    def read(
        self, task_ids: np.ndarray, render: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None
    ) -> MemoryRead:
        """Padded snapshot of the banks of tasks [B] (see :class:`MemoryRead`).

        Args:
            task_ids: int [B].
            render: optional ``env.render_states(task_ids [M], states [M, ...]) -> uint8 [M, H, W, C]``;
                when given, ``obs`` is filled for the stored steps (zeros elsewhere).
        """
        task_ids = np.asarray(task_ids, np.int64)
        b, n, length = len(task_ids), self.capacity, self.length
        states = np.zeros((b, n, length, *self.state_shape), self.state_dtype)
        actions = np.zeros((b, n, length), np.int64)
        rewards = np.zeros((b, n, length), np.float32)
        step_mask = np.zeros((b, n, length), bool)
        slot_mask = np.zeros((b, n), bool)
        hits = np.full((b, n), -1, np.int64)
        framed = np.zeros((b, n, length), bool)  # steps whose observation the bank kept
        orders: dict[int, np.ndarray] = {}
        for i, task in enumerate(task_ids):
            bank = self._banks.get(int(task))
            if bank is None or bank.count == 0:
                continue
            order = orders[i] = bank.order()
            c = len(order)
            states[i, :c] = bank.states[order]
            actions[i, :c] = bank.actions[order]
            rewards[i, :c] = bank.rewards[order]
            step_mask[i, :c] = np.arange(length)[None, :] >= length - bank.lengths[order][:, None]
            slot_mask[i, :c] = True
            hits[i, :c] = bank.hits[order]
            framed[i, :c] = bank.framed[order] & step_mask[i, :c]
        obs = None
        if render is not None:
            obs = self._observations(task_ids, states, step_mask, framed, orders, render)
        tm = (2, 0, 1)  # to time-major [L, B, N, ...]
        return MemoryRead(
            states.transpose(*tm, *range(3, states.ndim)),
            actions.transpose(tm),
            rewards.transpose(tm),
            step_mask.transpose(tm),
            slot_mask,
            obs,
            hits,
        )

    def _observations(self, task_ids, states, step_mask, framed, orders, render) -> np.ndarray:
        """uint8 [L, B, N, H, W, C]: the kept frames of the stored steps, the others drawn by ``render``
        (and kept for the next read)."""
        b, n, length = step_mask.shape
        need = step_mask & ~framed
        flat_task = np.broadcast_to(task_ids[:, None, None], (b, n, length))
        drawn = render(flat_task[need], states[need]) if need.any() else None
        self.frames_drawn += int(need.sum())
        if drawn is not None:
            self._obs_shape = tuple(drawn.shape[1:])
        elif self._obs_shape is None:  # nothing stored yet: one frame tells the shape
            self._obs_shape = tuple(render(task_ids[:1], states[:1, 0, 0]).shape[1:])
        shape = self._obs_shape
        full = np.zeros((b, n, length, *shape), np.uint8)
        if drawn is not None:
            full[need] = drawn
        for i, order in orders.items():  # first every kept frame: keeping the drawn ones may drop some
            slot, step = np.nonzero(framed[i, : len(order)])
            if len(slot):
                full[i, slot, step] = self._banks[int(task_ids[i])].frames[order[slot], step]
                self._framed_tasks.move_to_end(int(task_ids[i]))
        for i, order in orders.items() if self.frames_bytes else ():
            slot, step = np.nonzero(need[i, : len(order)])
            bank = self._banks[int(task_ids[i])]
            frames = self._frames_of(int(task_ids[i]), bank, shape) if len(slot) else None
            if frames is not None:
                frames[order[slot], step] = full[i, slot, step]
                bank.framed[order[slot], step] = True
        return full.transpose(2, 0, 1, *range(3, 3 + len(shape)))

    # -- bookkeeping ----------------------------------------------------------------------------------
    def __len__(self) -> int:
        """Number of tasks with a bank."""
        return len(self._banks)

    def num_episodes(self) -> int:
        return sum(bank.count for bank in self._banks.values())

    def nbytes(self) -> int:
        """Bytes held by the stored arrays (not counting Python object overhead or the kept frames)."""
        return sum(bank.nbytes() for bank in self._banks.values())

    def frames_nbytes(self) -> int:
        """Bytes held by the kept frames (at most ``frames_mb``)."""
        return sum(bank.frames.nbytes for bank in self._banks.values() if bank.frames is not None)

    def _settings(self) -> dict:
        """What a checkpoint's bank must share with this one to be loaded into it."""
        return {
            "capacity": self.capacity,
            "length": self.length,
            "state_shape": self.state_shape,
            "state_dtype": self.state_dtype.str,
            "admit": self.admit,
            "when_full": self.when_full,
        }

    def state_dict(self) -> dict:
        tasks = np.array(sorted(self._banks), np.int64)
        banks = [self._banks[int(t)] for t in tasks]

        def stack(name):
            return np.stack([getattr(bk, name) for bk in banks]) if banks else None

        return {
            "config": self._settings(),
            "tasks": tasks,
            **{name: stack(name) for name in _TaskBank.ARRAYS},
            "count": np.array([bk.count for bk in banks], np.int64),
            "head": np.array([bk.head for bk in banks], np.int64),
        }

    def load_state_dict(self, state: dict) -> None:
        cfg, mine = state["config"], self._settings()
        theirs = {k: (tuple(v) if k == "state_shape" else v) for k, v in cfg.items()}
        if np.dtype(theirs["state_dtype"]).kind == "f" and self.state_dtype.kind == "f":
            theirs["state_dtype"] = mine["state_dtype"]  # float states are cast (the room's were float32)
        if theirs != mine:
            raise ValueError(f"memory bank settings differ from the checkpoint's: {cfg} vs {mine}")
        self._banks = {}
        self._framed_tasks.clear()  # frames are not checkpointed: drawn again at the next reads
        for i, task in enumerate(state["tasks"]):
            bank = _TaskBank(self.capacity, self.length, self.state_shape, self.state_dtype)
            bank.states[:] = state["states"][i]
            bank.actions[:] = state["actions"][i]
            bank.rewards[:] = state["rewards"][i]
            bank.lengths[:] = state["lengths"][i]
            for f in ("hits", "success"):  # checkpoints before the banks kept them: -1 and False
                if state.get(f) is not None:
                    getattr(bank, f)[:] = state[f][i]
            bank.count, bank.head = int(state["count"][i]), int(state["head"][i])
            self._banks[int(task)] = bank

    @classmethod
    def for_env(
        cls,
        env,
        capacity: int,
        length: int,
        admit: Admit = "failures",
        when_full: WhenFull = "evict_oldest",
        frames_mb: float = 0,
    ) -> MemoryBank:
        """A bank whose steps hold ``env.state_space`` states; it keeps frames (``frames_mb``) only for an env
        whose ``draws_frames`` says that rendering a state costs a draw (the 3D room, the arm)."""
        frames_mb = frames_mb if getattr(env, "draws_frames", False) else 0
        return cls(capacity, length, env.state_space.shape, env.state_space.dtype, admit, when_full, frames_mb)
