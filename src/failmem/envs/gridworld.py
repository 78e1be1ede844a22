"""The 2D gridworld of the paper (section 3.1.1, Appendix A), batched in numpy.

A W x W grid holds X coloured blocks (one goal, X - 1 traps) and a black agent on a white floor. Block i
always has palette colour i; which block is the goal, where the blocks are and where the agent starts are
the *task*. Actions move the agent one cell (left, right, up, down); a move off the grid is not executed.
Stepping onto a block ends the episode: +5 for the goal, -1 for a trap, 0 on every other step; an
episode is also truncated after ``max_episode_steps`` (a timeout).

All B envs step together with array operations. The observation buffer is repainted only where the agent
was and where it is (a full redraw happens only when a slot changes task), which is what makes 64x64x3
images cheap. The compact state of a step is the agent's cell, so the memory bank stores two bytes a step
and renders images on read.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from failmem.envs.base import INFO_HIT, INFO_IS_SUCCESS, INFO_STATE, EnvSpec, candidates, task_splits
from failmem.errors import ConfigError, check_non_negative, check_positive_fields

#: RGB colours of the blocks, in order; block i has colour PALETTE[i].
PALETTE = np.array(
    [
        [230, 25, 25],  # red
        [25, 170, 40],  # green
        [30, 60, 230],  # blue
        [240, 200, 0],  # yellow
        [200, 40, 200],  # magenta
        [0, 190, 200],  # cyan
        [245, 130, 20],  # orange
        [120, 70, 20],  # brown
    ],
    dtype=np.uint8,
)
PALETTE_NAMES = ("red", "green", "blue", "yellow", "magenta", "cyan", "orange", "brown")
FLOOR = np.uint8(255)
AGENT = np.uint8(0)

#: Action index -> (d_row, d_col): left, right, up, down.
MOVES = np.array([[0, -1], [0, 1], [-1, 0], [1, 0]], dtype=np.int16)
ACTION_NAMES = ("left", "right", "up", "down")

#: Path length of a cell from which a block cannot be reached (see :func:`distance_fields`).
UNREACHABLE = np.int32(1 << 20)


@dataclass(frozen=True)
class GridworldConfig:
    """The gridworld's rules and task splits."""

    size: int = 16
    """W: the grid is W x W cells."""
    num_blocks: int = 3
    """X: coloured blocks, one goal and X - 1 traps (at most 8 colours)."""
    cell_px: int = 4
    """Pixels per cell in the observation: 4 gives the paper's 64x64x3 for W=16, 1 gives W x W x 3."""
    max_episode_steps: int = 80
    """An episode is truncated (a timeout, a failure) after this many steps."""
    num_train_tasks: int = 40_000
    """Size of the training split."""
    num_test_tasks: int = 500
    """Size of the held-out split (disjoint from the training split by layout)."""
    num_val_tasks: int = 500
    """Size of the validation split (disjoint from the training and held-out splits by layout; its ids come
    after theirs). The evaluations during training read it; 0: none."""
    layout_seed: int = 0
    """Seed of the task generator: the same seed gives the same tasks on every machine."""

    def validate(self) -> None:
        """Raise ``ConfigError`` naming the option at fault."""
        if self.size < 2:
            raise ConfigError(f"--gridworld.size must be at least 2 (got {self.size})")
        if not 1 <= self.num_blocks <= len(PALETTE):
            raise ConfigError(f"--gridworld.num-blocks must be between 1 and {len(PALETTE)} (got {self.num_blocks})")
        if self.num_blocks + 1 > self.size * self.size:
            raise ConfigError(
                f"--gridworld.num-blocks {self.num_blocks} does not fit on a {self.size}x{self.size} grid"
            )
        check_positive_fields(self, "gridworld", ("cell_px", "max_episode_steps", "num_train_tasks", "num_test_tasks"))
        check_non_negative({"--gridworld.num-val-tasks": self.num_val_tasks})
        if self.num_train_tasks + self.num_test_tasks + self.num_val_tasks > MAX_TASKS:
            raise ConfigError(
                f"--gridworld.num-train-tasks + --gridworld.num-test-tasks + --gridworld.num-val-tasks must be at most "
                f"{MAX_TASKS:,} (got {self.num_train_tasks:,} + {self.num_test_tasks:,} + {self.num_val_tasks:,}); the "
                "paper uses 40,000 + 500, and every task's "
                "layout and walks are held in memory (200,000 tasks took 0.86 GB)"
            )


#: Most tasks (training and held-out together) a gridworld holds: the layouts and their precomputed walks live
#: in memory (200,000 tasks took 0.86 GB of resident memory, 2026-12-21).
MAX_TASKS = 1_000_000


@dataclass
class Layouts:
    """Layouts of a set of tasks, one row per task.

    Attributes:
        agent: int16 [n, 2], the agent's start cell (row, col).
        blocks: int16 [n, X, 2], block cells; block i has colour PALETTE[i].
        goal: int16 [n], index of the goal block.
    """

    agent: np.ndarray
    blocks: np.ndarray
    goal: np.ndarray

    def __len__(self) -> int:
        return len(self.goal)

    def keys(self) -> np.ndarray:
        """One bytes-comparable row per layout (agent, blocks, goal), for disjointness checks."""
        flat = np.concatenate([self.agent, self.blocks.reshape(len(self), -1), self.goal[:, None]], axis=1)
        return np.ascontiguousarray(flat.astype(np.int16)).view(np.dtype((np.void, flat.shape[1] * 2))).ravel()


def _shift(a: np.ndarray, d_row: int, d_col: int) -> np.ndarray:
    """a shifted by (d_row, d_col) over its last two axes, zero-filled (no wrap)."""
    out = np.zeros_like(a)
    h, w = a.shape[-2:]
    out[..., max(d_row, 0) : h + min(d_row, 0), max(d_col, 0) : w + min(d_col, 0)] = a[
        ..., max(-d_row, 0) : h + min(-d_row, 0), max(-d_col, 0) : w + min(-d_col, 0)
    ]
    return out


def reachable_blocks(layouts: Layouts, size: int) -> np.ndarray:
    """bool [n, X]: block i can be reached from the start without stepping on another block."""
    n, x = layouts.blocks.shape[:2]
    rows = np.arange(n)[:, None]
    occupied = np.zeros((n, size, size), dtype=bool)
    occupied[rows, layouts.blocks[..., 0], layouts.blocks[..., 1]] = True
    free = ~occupied
    reach = np.zeros((n, size, size), dtype=bool)
    reach[np.arange(n), layouts.agent[:, 0], layouts.agent[:, 1]] = True
    while True:  # flood fill over free cells; at most W*W rounds, about W in practice
        grown = reach | (
            (_shift(reach, 1, 0) | _shift(reach, -1, 0) | _shift(reach, 0, 1) | _shift(reach, 0, -1)) & free
        )
        if np.array_equal(grown, reach):
            break
        reach = grown
    near = _shift(reach, 1, 0) | _shift(reach, -1, 0) | _shift(reach, 0, 1) | _shift(reach, 0, -1)
    return near[rows, layouts.blocks[..., 0], layouts.blocks[..., 1]].reshape(n, x)


#: Rounds of candidate layouts without a single solvable one after which generation gives up.
MAX_FRUITLESS_ROUNDS = 200


def generate_layouts(rng: np.random.Generator, n: int, size: int, num_blocks: int) -> Layouts:
    """n random solvable layouts: distinct cells for the agent and the blocks, a uniform goal.

    Raises ConfigError when the grid admits (almost) none: no solvable layout among
    ``MAX_FRUITLESS_ROUNDS`` rounds of candidates in a row (every block must be reachable from the start
    without stepping on another; a 2x2 grid with 3 blocks has no such layout)."""
    agent = np.empty((n, 2), np.int16)
    blocks = np.empty((n, num_blocks, 2), np.int16)
    goal = np.empty(n, np.int16)
    todo = np.arange(n)
    fruitless = 0
    while todo.size:
        m = todo.size
        cells = np.argsort(rng.random((m, size * size)), axis=1)[:, : num_blocks + 1].astype(np.int16)
        cand = Layouts(
            agent=np.stack([cells[:, 0] // size, cells[:, 0] % size], -1),
            blocks=np.stack([cells[:, 1:] // size, cells[:, 1:] % size], -1),
            goal=rng.integers(0, num_blocks, m).astype(np.int16),
        )
        ok = reachable_blocks(cand, size).all(1)
        fruitless = 0 if ok.any() else fruitless + 1
        if fruitless >= MAX_FRUITLESS_ROUNDS:
            raise ConfigError(
                f"--gridworld.size {size} with --gridworld.num-blocks {num_blocks}: no layout where every block "
                f"can be reached was found in {MAX_FRUITLESS_ROUNDS} rounds; use a larger grid or fewer blocks"
            )
        agent[todo[ok]], blocks[todo[ok]], goal[todo[ok]] = cand.agent[ok], cand.blocks[ok], cand.goal[ok]
        todo = todo[~ok]
    return Layouts(agent, blocks, goal)


def count_layouts(size: int, num_blocks: int) -> int:
    """An upper bound on the distinct layouts: ordered distinct cells for the agent and the blocks, times
    the goal's choice (solvability only lowers it)."""
    cells, total = size * size, num_blocks
    for k in range(num_blocks + 1):
        total *= cells - k
    return max(total, 0)


def distance_fields(blocks: np.ndarray, size: int) -> np.ndarray:
    """Path lengths to each block, walking only on free cells.

    Args:
        blocks: int [B, X, 2] block cells.

    Returns:
        int32 [B, X, W, W]: steps from each cell to block x without touching another block
        (UNREACHABLE where no such path exists, and on the other blocks' cells).
    """
    b, x = blocks.shape[:2]
    occupied = np.zeros((b, size, size), bool)
    occupied[np.arange(b)[:, None], blocks[..., 0], blocks[..., 1]] = True
    dist = np.full((b, x, size, size), UNREACHABLE, np.int32)
    bi, xi = np.meshgrid(np.arange(b), np.arange(x), indexing="ij")
    dist[bi, xi, blocks[..., 0], blocks[..., 1]] = 0
    passable = ~occupied[:, None]  # a path runs over free cells and ends on its target
    while True:
        nb = np.full_like(dist, UNREACHABLE)
        nb[..., 1:, :] = np.minimum(nb[..., 1:, :], dist[..., :-1, :])
        nb[..., :-1, :] = np.minimum(nb[..., :-1, :], dist[..., 1:, :])
        nb[..., :, 1:] = np.minimum(nb[..., :, 1:], dist[..., :, :-1])
        nb[..., :, :-1] = np.minimum(nb[..., :, :-1], dist[..., :, 1:])
        new = np.where(passable, np.minimum(dist, nb + 1), dist)
        if np.array_equal(new, dist):
            return dist
        dist = new


class GridworldTasks:
    """The train, test and validation splits of a :class:`GridworldConfig`, generated deterministically.

    Task ids are global: ``0 .. num_train_tasks-1`` are training tasks, the next ``num_test_tasks`` ids the
    held-out tasks and the next ``num_val_tasks`` the validation tasks, each split from its own random stream
    (so the validation split changes no train or test layout). A held-out or validation layout never equals
    a training layout, and a validation layout never equals a held-out one (checked on generation).
    """

    def __init__(self, cfg: GridworldConfig):
        cfg.validate()
        self.cfg = cfg
        train = generate_layouts(
            np.random.default_rng([cfg.layout_seed, 0]), cfg.num_train_tasks, cfg.size, cfg.num_blocks
        )
        test_rng = np.random.default_rng([cfg.layout_seed, 1])
        train_keys = train.keys()
        room = count_layouts(cfg.size, cfg.num_blocks) - len(np.unique(train_keys))
        if room < 1:  # held-out tasks may repeat each other, but not a training layout
            raise ConfigError(
                f"--gridworld.num-train-tasks {cfg.num_train_tasks} leaves no layout of a {cfg.size}x{cfg.size} "
                f"grid with {cfg.num_blocks} blocks for the held-out split; use fewer tasks or a larger grid"
            )
        test = _fresh_layouts(cfg, test_rng, cfg.num_test_tasks, train_keys, "num-test-tasks", "held-out")
        val_rng = np.random.default_rng([cfg.layout_seed, 2])
        taken = np.concatenate([train_keys, test.keys()])
        val = _fresh_layouts(cfg, val_rng, cfg.num_val_tasks, taken, "num-val-tasks", "validation")
        self.layouts = Layouts(
            agent=np.concatenate([train.agent, test.agent, val.agent]),
            blocks=np.concatenate([train.blocks, test.blocks, val.blocks]),
            goal=np.concatenate([train.goal, test.goal, val.goal]),
        )
        self.train_tasks, self.test_tasks, self.val_tasks = task_splits(
            cfg.num_train_tasks, cfg.num_test_tasks, cfg.num_val_tasks
        )

    def check_task_ids(self, task_ids: np.ndarray) -> np.ndarray:
        task_ids = np.asarray(task_ids, dtype=np.int64)
        if task_ids.size and (task_ids.min() < 0 or task_ids.max() >= len(self.layouts)):
            raise ValueError(f"task ids must lie in [0, {len(self.layouts)}) (got {task_ids.min()}..{task_ids.max()})")
        return task_ids


def _fresh_layouts(cfg: GridworldConfig, rng, n: int, taken: np.ndarray, option: str, what: str) -> Layouts:
    """``n`` layouts from ``rng`` whose keys are not in ``taken`` (they may repeat each other)."""
    parts, have, fruitless = [], 0, 0
    while have < n:
        cand = generate_layouts(rng, n - have, cfg.size, cfg.num_blocks)
        fresh = ~np.isin(cand.keys(), taken)
        parts.append(Layouts(cand.agent[fresh], cand.blocks[fresh], cand.goal[fresh]))
        have += int(fresh.sum())
        fruitless = 0 if fresh.any() else fruitless + 1
        if fruitless >= MAX_FRUITLESS_ROUNDS:
            raise ConfigError(
                f"--gridworld.{option} {n}: only {have} {what} layouts differ from the other splits' on a "
                f"{cfg.size}x{cfg.size} grid with {cfg.num_blocks} blocks; use fewer tasks or a larger grid"
            )
    empty = Layouts(np.zeros((0, 2), np.int16), np.zeros((0, cfg.num_blocks, 2), np.int16), np.zeros(0, np.int16))
    return Layouts(*(np.concatenate([getattr(p, f) for p in [empty, *parts]]) for f in ("agent", "blocks", "goal")))


@functools.lru_cache(maxsize=4)
def tasks_for(cfg: GridworldConfig) -> GridworldTasks:
    """The task splits of a config, generated once per process (about 1 s for the paper's 40,500 tasks)."""
    return GridworldTasks(cfg)


def _split_fields(cfg: GridworldConfig) -> GridworldConfig:
    """The fields that decide the layouts (not the rendering or the time limit)."""
    return GridworldConfig(
        size=cfg.size,
        num_blocks=cfg.num_blocks,
        num_train_tasks=cfg.num_train_tasks,
        num_test_tasks=cfg.num_test_tasks,
        num_val_tasks=cfg.num_val_tasks,
        layout_seed=cfg.layout_seed,
    )


class GridworldBatch:
    """B gridworlds stepped together; implements :class:`failmem.envs.base.TaskEnv`."""

    def __init__(self, cfg: GridworldConfig, num_envs: int, tasks: GridworldTasks | None = None):
        if num_envs < 1:
            raise ConfigError(f"--num-envs must be positive (got {num_envs})")
        self.cfg = cfg
        cfg.validate()
        self.tasks = tasks if tasks is not None else tasks_for(_split_fields(cfg))
        self.num_envs = num_envs
        self.num_objects = cfg.num_blocks
        self.max_episode_steps = cfg.max_episode_steps
        px = cfg.size * cfg.cell_px
        self.single_observation_space = spaces.Box(0, 255, (px, px, 3), np.uint8)
        self.single_action_space = spaces.Discrete(len(MOVES))
        self.state_space = spaces.Box(0, cfg.size - 1, (2,), np.int16)
        self.train_tasks, self.test_tasks = self.tasks.train_tasks, self.tasks.test_tasks
        self.val_tasks = getattr(self.tasks, "val_tasks", np.zeros(0, np.int64))

        b, x = num_envs, cfg.num_blocks
        self.task_ids = np.zeros(b, np.int64)
        self.start = np.zeros((b, 2), np.int16)
        self.pos = np.zeros((b, 2), np.int16)
        self.blocks = np.zeros((b, x, 2), np.int16)
        self.goal = np.zeros(b, np.int16)
        self.t = np.zeros(b, np.int32)
        self.episode = np.zeros(b, np.int64)  # episodes begun since the slot's task was set
        self.obs = np.full((b, px, px, 3), FLOOR, np.uint8)
        self._bidx = np.arange(b)
        p = np.arange(cfg.cell_px, dtype=np.int16)
        self._pix_r, self._pix_c = p[None, :, None], p[None, None, :]  # [1, p, 1], [1, 1, p]
        self._reward_table = np.full(x + 1, -1.0, np.float32)  # indexed by hit + 1 after goal check
        self._reward_table[0] = 0.0
        self._hit_out = np.empty(b, np.int64)

    # -- rendering ------------------------------------------------------------------------------------
    def _paint(self, idx: np.ndarray, cells: np.ndarray, colour: np.ndarray | np.uint8) -> None:
        """Paint cells [m, 2] of slots idx [m] with colour (scalar or [m, 3])."""
        cp = self.cfg.cell_px
        if cp == 1:
            self.obs[idx, cells[:, 0], cells[:, 1]] = colour
        else:
            rows = cells[:, 0, None, None] * cp + self._pix_r
            cols = cells[:, 1, None, None] * cp + self._pix_c
            col = colour if np.ndim(colour) == 0 else colour[:, None, None, :]
            self.obs[idx[:, None, None], rows, cols] = col

    def render_layout(self, task_ids: np.ndarray, agent_cells: np.ndarray) -> np.ndarray:
        """Full images of tasks [M] with the agent at agent_cells [M, 2]: uint8 [M, H, W, 3]."""
        task_ids = self.tasks.check_task_ids(task_ids)
        lay = self.tasks.layouts
        m, cp, size = len(task_ids), self.cfg.cell_px, self.cfg.size
        grid = np.full((m, size, size, 3), FLOOR, np.uint8)
        rows = np.arange(m)[:, None]
        blocks = lay.blocks[task_ids]
        grid[rows, blocks[..., 0], blocks[..., 1]] = PALETTE[: self.cfg.num_blocks][None]
        agent_cells = np.asarray(agent_cells)
        grid[np.arange(m), agent_cells[:, 0], agent_cells[:, 1]] = AGENT
        if cp > 1:
            grid = grid.repeat(cp, axis=1).repeat(cp, axis=2)
        return grid

    def render_states(self, task_ids: np.ndarray, states: np.ndarray) -> np.ndarray:
        """Observations of stored states (agent cells): task_ids [M], states [M, 2] -> uint8 [M, H, W, 3]."""
        return self.render_layout(task_ids, states)

    def untried_moves(self, task_ids: np.ndarray, cells: np.ndarray, known: np.ndarray) -> np.ndarray:
        """Privileged training label (``--ppo.path-target untried``): which moves start a shortest walk to
        the nearest block that may still be the goal, given what the agent was shown (the scripted oracle's
        rule, :class:`GridworldOracle`).

        Args:
            task_ids: int [B].
            cells: int [..., B, 2], the agent's cells.
            known: int8 [..., B, X] per step and object: 0 unknown, 1 shown to be a trap, 2 shown to be the
                goal (``TrialBatch.shown_outcomes``).

        Returns:
            bool [..., B, A]: move a brings the agent one step closer to one of the nearest candidate
            blocks (the goal where it was shown, else the blocks not shown to be traps; every nearest one
            where several tie); all False on a block and where no candidate can be reached.
        """
        task_ids = self.tasks.check_task_ids(task_ids)
        lay, w, b = self.tasks.layouts, self.cfg.size, len(task_ids)
        dist = distance_fields(lay.blocks[task_ids].astype(np.int64), w)  # [B, X, W, W]
        cells = np.asarray(cells, np.int64)
        known = np.asarray(known)
        col = np.broadcast_to(np.arange(b), cells.shape[:-1])[..., None]  # [..., B, 1]
        obj = np.arange(self.num_objects)
        here = dist[col, obj, cells[..., None, 0], cells[..., None, 1]]  # [..., B, X]
        candidate = candidates(known) & (here < UNREACHABLE)
        near = np.where(candidate, here, UNREACHABLE)
        target = candidate & (near == near.min(-1, keepdims=True)) & (here > 0)  # [..., B, X]
        nxt = np.clip(cells[..., None, :] + MOVES, 0, w - 1)  # [..., B, A, 2]
        there = dist[col[..., None], obj[:, None], nxt[..., None, :, 0], nxt[..., None, :, 1]]  # [..., B, X, A]
        return (target[..., None] & (there == here[..., None] - 1)).any(-2)

    # -- TaskEnv --------------------------------------------------------------------------------------
    def _info(self, is_success: np.ndarray, hit: np.ndarray) -> dict:
        return {
            INFO_IS_SUCCESS: is_success,
            INFO_HIT: hit,
            INFO_STATE: self.pos,
            "task_id": self.task_ids,
            "episode_index": self.episode,
            "agent_pos": self.pos,
            "block_pos": self.blocks,
            "goal": self.goal,
        }

    def reset(self, task_ids: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
        """Put slots on tasks and start their first episode. task_ids int [B], mask bool [B] or None."""
        task_ids = self.tasks.check_task_ids(np.broadcast_to(task_ids, (self.num_envs,)))
        idx = self._bidx if mask is None else self._bidx[np.asarray(mask, bool)]
        if idx.size:
            lay = self.tasks.layouts
            tid = task_ids[idx]
            self.task_ids[idx] = tid
            self.start[idx], self.blocks[idx], self.goal[idx] = lay.agent[tid], lay.blocks[tid], lay.goal[tid]
            self.pos[idx] = self.start[idx]
            self.t[idx] = 0
            self.episode[idx] = 0
            self.obs[idx] = self.render_layout(tid, self.start[idx])
        none = np.zeros(self.num_envs, bool)
        return self.obs, self._info(none, np.full(self.num_envs, -1, np.int64))

    def step(self, actions: np.ndarray):
        """Move every agent; returns obs, reward, terminated, truncated, info (see TaskEnv.step)."""
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,):
            raise ValueError(f"actions must have shape ({self.num_envs},) (got {actions.shape})")
        new = self.pos + MOVES[actions]
        np.clip(new, 0, self.cfg.size - 1, out=new)  # a move off the grid is not executed
        on_block = (new[:, None, :] == self.blocks).all(-1)  # [B, X]
        terminated = on_block.any(1)
        hit = np.where(terminated, on_block.argmax(1), -1)
        is_success = hit == self.goal
        reward = self._reward_table[hit + 1]
        reward[is_success] = 5.0
        self.t += 1
        truncated = ~terminated & (self.t >= self.cfg.max_episode_steps)
        done = terminated | truncated

        self._paint(self._bidx, self.pos, FLOOR)  # the agent's old cell is always floor
        if done.any():
            new[done] = self.start[done]
            self.t[done] = 0
            self.episode[done] += 1
        self.pos[:] = new
        self._paint(self._bidx, self.pos, AGENT)
        return self.obs, reward, terminated, truncated, self._info(is_success, hit)


class GridworldEnv(gym.Env):
    """One gridworld as a gymnasium env (``failmem/Gridworld-v0``).

    ``reset(options={"task": id})`` selects a task (any id, train or test); without it a training task is
    sampled from the env's RNG. Unlike the batch, this env does not restart by itself: call ``reset``
    after an episode ends, as gymnasium expects (the step that ends it returns the episode's last frame).
    The info dict carries ``is_success``, ``hit``, ``task_id``, ``episode_index`` (index of the episode since
    the task was set) and the privileged state ``agent_pos``, ``block_pos`` and ``goal``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, **config):
        self.cfg = GridworldConfig(**config)
        self.batch = GridworldBatch(self.cfg, 1)
        self.observation_space = self.batch.single_observation_space
        self.action_space = self.batch.single_action_space
        self.render_mode = render_mode
        self.train_tasks, self.test_tasks = self.batch.train_tasks, self.batch.test_tasks
        self._episode = 0
        self._task = -1

    def _info(self, info: dict) -> dict:
        return {
            "is_success": bool(info[INFO_IS_SUCCESS][0]),
            "hit": int(info[INFO_HIT][0]),
            "task_id": int(self.batch.task_ids[0]),
            "episode_index": self._episode,
            "agent_pos": self.batch.pos[0].copy(),
            "block_pos": self.batch.blocks[0].copy(),
            "goal": int(self.batch.goal[0]),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        task = (options or {}).get("task")
        if task is None:
            task = int(self.np_random.choice(self.batch.train_tasks))
        # The episode index counts resets on the same task; a new task or an explicit seed restarts it.
        self._episode = 0 if (task != self._task or seed is not None) else self._episode + 1
        self._task = task
        obs, info = self.batch.reset(np.array([task]))
        return obs[0].copy(), self._info(info)

    def step(self, action):
        action = int(action)
        final = np.clip(self.batch.pos + MOVES[action], 0, self.cfg.size - 1)
        obs, reward, terminated, truncated, info = self.batch.step(np.array([action]))
        out = self._info(info)
        if terminated[0] or truncated[0]:
            # The batch has already restarted the task; a gymnasium user expects the episode's last frame.
            out["agent_pos"] = final[0].copy()
            obs = self.batch.render_layout(self.batch.task_ids, final)
        return obs[0].copy(), float(reward[0]), bool(terminated[0]), bool(truncated[0]), out

    def render(self):
        return self.batch.render_layout(self.batch.task_ids, self.batch.pos)[0]


class GridworldOracle:
    """Shortest path to the nearest block not yet failed on.

    It reads the privileged state (its own cell, the blocks' cells) from the env's info, but learns which
    blocks are traps only from what the protocol gives it: the failed episodes in its memory bank (the last
    step of each shows the move onto the trap), or, when the context spans episodes, its own record of the
    earlier episodes of the trial. It walks a shortest path, around the other blocks, to the nearest block
    it has not failed on: min(k / X, 1) by episode k with X blocks and a uniform goal."""

    def __init__(self, num_envs: int, size: int, num_blocks: int):
        self.num_envs, self.size, self.num_blocks = num_envs, size, num_blocks
        self.failed_cells = np.full((num_envs, 0, 2), -1, np.int64)  # cells the bank says were traps
        self.record = np.zeros((num_envs, num_blocks), bool)  # traps seen in this context
        self._forget = np.zeros(num_envs, bool)  # slots whose context was just wiped
        self._fields = None
        self._fields_of = None

    @staticmethod
    def _trap_cells(memory: list, b: int) -> np.ndarray:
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


SPEC = EnvSpec(
    name="gridworld",
    settings=GridworldConfig,
    make=GridworldBatch,
    presets={
        # 16x16x3 pixels (a cell a pixel: the keypoint encoder reads them) on 10,000 training tasks; minibatches
        # of 4 trials (48 Adam steps a rollout; 16 before 2026-12-25, which met the bar at 4M steps or later, these
        # at 1.5M: issue 55, docs/presets.md) and a budget of 2M steps
        "cpu": {
            "gridworld.cell_px": 1,
            "gridworld.num_train_tasks": 10_000,
            "ppo.minibatch_trials": 4,
            "total_steps": 2_000_000,
            "eval_every_steps": 500_000,
        },
        "paper": {},  # the class's defaults: 64x64x3 pixels, 40,000 training tasks
        "smoke": {
            "gridworld.cell_px": 1,
            "gridworld.max_episode_steps": 20,
            "gridworld.num_train_tasks": 64,
            "gridworld.num_test_tasks": 16,
            "gridworld.num_val_tasks": 16,
        },
    },
    teacher=True,
    oracle=lambda cfg, n: GridworldOracle(n, cfg.size, cfg.num_blocks),
)
