"""The 3D MiniWorld room of the paper (section 3.2, Appendix A), on PyPI ``miniworld``.

A 4 m x 4 m room holds 3 boxes of distinct colours (red, green, blue); one of them is the goal. A task is
the boxes' positions, the agent's start pose and which colour is the goal, all drawn deterministically
from the task id. Actions: turn left 18 degrees, turn right 18 degrees, move forward 0.3 m, with no random
drift. The observation is the agent's first-person RGB view, 64x64.

Touching: an episode ends when a forward move would bring the agent's bounding circle (radius 0.4 m)
into a box's (its half-diagonal), which is where MiniWorld itself stops the agent; that is a real contact,
unlike MiniWorld's ``near()`` test, which fires about a metre away. +5 for the goal box, -1 for another,
0 otherwise; an episode also ends after 80 steps (a timeout).

Rendering is headless: importing this module sets ``PYGLET_HEADLESS=true`` (EGL, no X server) unless the
variable is already set, and renders in the calling thread. The compact state of a step is the agent's
pose (x, z, heading), so the memory bank renders frames back on read.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
from dataclasses import dataclass
from functools import partial

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from failmem.envs.base import PIXEL_CPU, PIXEL_PAPER, PIXEL_SMOKE, EnvSpec, LayoutTeacher, smoke_splits, task_splits
from failmem.errors import ConfigError, check_non_negative, check_positive_fields

COLOURS = ("red", "green", "blue")
TURN_LEFT, TURN_RIGHT, FORWARD = 0, 1, 2
AGENT_RADIUS = 0.4  # MiniWorld's agent
GL_PACKAGES = "libegl1 libegl-mesa0 libgl1 libopengl0 libglu1-mesa libgl1-mesa-dri"


@dataclass(frozen=True)
class MiniWorldConfig:
    """The 3D room's rules and task splits (paper 3.2)."""

    room_size: float = 4.0
    """The room is this many metres square."""
    num_boxes: int = 3
    """Boxes, one goal and the rest traps (at most 3 colours)."""
    box_size: float = 0.6
    """Edge of each box, metres."""
    forward_step: float = 0.3
    """Metres per forward move."""
    turn_deg: float = 18.0
    """Degrees per turn."""
    obs_px: int = 64
    """The first-person view is obs_px x obs_px RGB."""
    cam_height: float = 1.5
    """Height of the agent's camera, metres (MiniWorld's agent: 1.5, level, 60 degrees of view). From 1.5 m
    a box of 0.6 m near the agent lies mostly below the view: the ``cpu`` preset lowers it to 0.8, where
    the boxes in front are drawn 4.8 times larger (docs/presets.md, ``benchmarks/archive/room_view.py``)."""
    max_episode_steps: int = 80
    num_train_tasks: int = 10_000
    num_test_tasks: int = 1_000
    num_val_tasks: int = 500
    """The validation split (ids after the test split's; the evaluations during training read it; 0: none)."""
    layout_seed: int = 0

    def validate(self) -> None:
        if not 1 <= self.num_boxes <= len(COLOURS):
            raise ConfigError(f"--miniworld.num-boxes must be between 1 and {len(COLOURS)} (got {self.num_boxes})")
        check_positive_fields(
            self,
            "miniworld",
            ("room_size", "box_size", "forward_step", "turn_deg", "obs_px", "cam_height", "max_episode_steps")
            + ("num_train_tasks", "num_test_tasks"),
        )
        check_non_negative({"--miniworld.num-val-tasks": self.num_val_tasks})


def layout(cfg: MiniWorldConfig, task_id: int) -> dict:
    """The task's boxes [X, 2] (x, z), agent start (x, z, heading) and goal index, from the task id alone."""
    rng = np.random.default_rng([cfg.layout_seed, 7, int(task_id)])
    box_r = cfg.box_size * math.sqrt(2) / 2
    lo, hi = box_r + 0.05, cfg.room_size - box_r - 0.05
    boxes: list[np.ndarray] = []
    while len(boxes) < cfg.num_boxes:  # boxes apart enough for the agent to pass between them
        p = rng.uniform(lo, hi, 2)
        if all(np.linalg.norm(p - q) > 2 * box_r + 2 * AGENT_RADIUS + 0.1 for q in boxes):
            boxes.append(p)
    lo_a, hi_a = AGENT_RADIUS + 0.05, cfg.room_size - AGENT_RADIUS - 0.05
    while True:
        a = rng.uniform(lo_a, hi_a, 2)
        if all(np.linalg.norm(a - q) > box_r + AGENT_RADIUS + cfg.forward_step for q in boxes):
            break
    heading = rng.uniform(0, 2 * math.pi)
    return {
        "boxes": np.array(boxes),
        "agent": np.array([a[0], a[1], heading]),
        "goal": int(rng.integers(cfg.num_boxes)),
    }


def _headless() -> None:
    os.environ.setdefault("PYGLET_HEADLESS", "true")
    os.environ.setdefault("LP_NUM_THREADS", "0")


def _miniworld():
    """Import miniworld with headless settings, or explain what is missing."""
    _headless()
    try:
        import pyglet

        pyglet.options["debug_gl"] = False
        import miniworld.miniworld as mw
        from miniworld.entity import Box
        from miniworld.params import DEFAULT_PARAMS
    except ImportError as err:
        raise ConfigError(
            f"--env miniworld needs the miniworld package, one of failmem's dependencies (pip install -e .): {err}"
        ) from None
    except Exception as err:  # pyglet cannot open a GL context
        raise ConfigError(
            f"--env miniworld could not open an OpenGL context ({type(err).__name__}: {err}); "
            f"install the system packages: apt-get install {GL_PACKAGES}"
        ) from None
    return mw, Box, DEFAULT_PARAMS


class MiniWorldBoxesEnv(gym.Env):
    """One room; ``reset(options={"task": id})`` puts it on a task (default: keep the current task).

    Info of every step: ``is_success``, ``hit`` (box index or -1), ``state`` (x, z, heading), and the
    privileged ``priv_agent`` and ``priv_boxes`` (for the scripted oracle) and ``priv_goal`` (a training
    label of ``--ppo.goal-coef``)."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, render_mode: str | None = None, **config):
        cfg = config.pop("cfg", None) or MiniWorldConfig(**config)
        cfg.validate()
        self.cfg, self.render_mode = cfg, render_mode
        self.train_tasks, self.test_tasks, self.val_tasks = task_splits(
            cfg.num_train_tasks, cfg.num_test_tasks, cfg.num_val_tasks
        )
        mw, Box, default_params = _miniworld()
        params = default_params.no_random()
        params.set("forward_step", cfg.forward_step)
        params.set("forward_drift", 0.0)
        params.set("turn_step", cfg.turn_deg)
        params.set("cam_height", cfg.cam_height)  # the agent takes it from the params at each reset
        task_env = self

        class Room(mw.MiniWorldEnv):
            def _gen_world(self):
                s = cfg.room_size
                self.add_rect_room(min_x=0, max_x=s, min_z=0, max_z=s)
                lay = task_env._layout
                task_env.boxes = []
                for i, (x, z) in enumerate(lay["boxes"]):
                    box = Box(color=COLOURS[i], size=cfg.box_size)
                    self.place_entity(box, pos=np.array([x, 0.0, z]), dir=0.0)
                    task_env.boxes.append(box)
                x, z, heading = lay["agent"]
                self.place_agent(pos=np.array([x, 0.0, z]), dir=float(heading))

        self._task = 0
        self._layout = layout(cfg, 0)
        try:
            with contextlib.redirect_stdout(io.StringIO()):  # MiniWorld prints its multisampling fallback
                self.world = Room(
                    max_episode_steps=10**9,
                    obs_width=cfg.obs_px,
                    obs_height=cfg.obs_px,
                    window_width=64,
                    window_height=64,
                    params=params,
                    domain_rand=False,
                )
        except Exception as err:
            raise ConfigError(
                f"--env miniworld could not render ({type(err).__name__}: {err}); "
                f"install the system packages: apt-get install {GL_PACKAGES}"
            ) from None
        self.observation_space = spaces.Box(0, 255, (cfg.obs_px, cfg.obs_px, 3), np.uint8)
        self.action_space = spaces.Discrete(3)
        self.state_space = spaces.Box(-np.inf, np.inf, (3,), np.float64)
        self.t = 0
        self._last = None

    # -- task and pose --------------------------------------------------------------------------------
    def set_task(self, task_id: int) -> None:
        """Put the room on a task. Every task has the same room, so only the boxes move: MiniWorld's world
        is built once (its static display list, which all rooms of a process share, never changes)."""
        if task_id != self._task:
            self._task, self._layout = int(task_id), layout(self.cfg, task_id)
            for box, (x, z) in zip(self.boxes, self._layout["boxes"]):
                box.pos = np.array([x, 0.0, z])
        self.set_pose(self._layout["agent"])

    def set_pose(self, pose) -> None:
        agent = self.world.agent
        agent.pos = np.array([pose[0], 0.0, pose[1]])
        agent.dir = float(pose[2])

    def pose(self) -> np.ndarray:
        a = self.world.agent
        return np.array([a.pos[0], a.pos[2], a.dir], np.float64)  # float32 moves texels: 34% of views differ

    def _info(self, success=False, hit=-1) -> dict:
        return {
            "is_success": success,
            "hit": hit,
            "state": self.pose(),
            "priv_agent": self.pose(),
            "priv_goal": np.int64(self._layout["goal"]),
            "priv_boxes": self._layout["boxes"].astype(np.float32),
        }

    # -- gymnasium ------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.set_task(self._task if not options or "task" not in options else int(options["task"]))
        self.t = 0
        self._last = self.world.render_obs()
        return self._last, self._info()

    def touched(self) -> int:
        """The box a forward move from here would run into, or -1."""
        agent = self.world.agent
        nxt = agent.pos + agent.dir_vec * self.cfg.forward_step
        for i, box in enumerate(self.boxes):
            if np.linalg.norm((nxt - box.pos)[[0, 2]]) < AGENT_RADIUS + box.radius:
                return i
        return -1

    def step(self, action):
        action = int(action)
        self.t += 1
        hit = -1
        if action == FORWARD:
            hit = self.touched()
            if hit < 0:
                self.world.move_agent(self.cfg.forward_step, 0.0)
        elif action == TURN_LEFT:
            self.world.turn_agent(self.cfg.turn_deg)
        elif action == TURN_RIGHT:
            self.world.turn_agent(-self.cfg.turn_deg)
        else:
            raise ValueError(f"action must be 0 (left), 1 (right) or 2 (forward), got {action}")
        success = hit >= 0 and hit == self._layout["goal"]
        reward = 0.0 if hit < 0 else (5.0 if success else -1.0)
        terminated = hit >= 0
        truncated = not terminated and self.t >= self.cfg.max_episode_steps
        self._last = self.world.render_obs()
        return self._last, reward, terminated, truncated, self._info(success, hit)

    def render(self):
        return self._last

    def render_states(self, task_ids: np.ndarray, states: np.ndarray) -> np.ndarray:
        """Views of stored poses: task_ids [M], states [M, 3] -> uint8 [M, H, W, 3] (moves this env)."""
        out = np.zeros((len(task_ids), *self.observation_space.shape), np.uint8)
        for i in np.argsort(task_ids, kind="stable"):
            self.set_task(int(task_ids[i]))
            self.set_pose(states[i])
            out[i] = self.world.render_obs()
        return out

    def close(self):
        self.world.close()


def make_adapter(cfg: MiniWorldConfig, num_envs: int):
    """``num_envs`` rooms in this process, as a TaskEnv."""
    from failmem.envs.adapter import compact_state_adapter

    return compact_state_adapter(
        partial(MiniWorldBoxesEnv, cfg=cfg), cfg, num_envs, cfg.num_boxes, 3, teacher(cfg), dtype=np.float64
    )


def oracle_moves(cfg: MiniWorldConfig, boxes: np.ndarray, pose: np.ndarray, candidate: np.ndarray) -> np.ndarray:
    """The scripted oracle's action: turn towards the nearest candidate box (or, where the straight walk to
    it would run into another box, a point beside that box) and walk forward once facing it.

    Args:
        boxes: [..., X, 2] the task's boxes (x, z).
        pose: [..., 3] the agent's pose (x, z, heading), as the env's ``state``.
        candidate: bool [..., X], the boxes that may be the target (at least one per row).

    Returns:
        int64 [...]: TURN_LEFT, TURN_RIGHT or FORWARD.
    """
    boxes = np.asarray(boxes, np.float64)
    pose = np.asarray(pose, np.float64)
    pos, heading = pose[..., :2], pose[..., 2]
    near = np.where(candidate, np.linalg.norm(boxes - pos[..., None, :], axis=-1), np.inf).argmin(-1)
    target = np.take_along_axis(boxes, near[..., None, None], -2)[..., 0, :]  # [..., 2]
    clear = AGENT_RADIUS + cfg.box_size * math.sqrt(2) / 2 + 0.05
    seg = target - pos
    length = np.linalg.norm(seg, axis=-1)
    u = seg / np.maximum(length, 1e-6)[..., None]
    way, found = target.copy(), length < 1e-6
    for i in range(boxes.shape[-2]):  # the first other box in the way, in index order
        rel = boxes[..., i, :] - pos
        along = (rel * u).sum(-1)
        side = rel - along[..., None] * u
        off = np.linalg.norm(side, axis=-1)
        block = ~found & (near != i) & (along > 0) & (along < length) & (off < clear)
        normal = -side / np.maximum(off, 1e-6)[..., None]  # pass on the side away from the box
        way = np.where(block[..., None], boxes[..., i, :] + normal * (clear + 0.2), way)
        found |= block
    d = way - pos
    diff = (np.arctan2(-d[..., 1], d[..., 0]) - heading + math.pi) % (2 * math.pi) - math.pi
    half = math.radians(cfg.turn_deg) / 2
    return np.where(diff > half, TURN_LEFT, np.where(diff < -half, TURN_RIGHT, FORWARD)).astype(np.int64)


def _boxes_of(cfg: MiniWorldConfig, task_id: int) -> np.ndarray:
    return layout(cfg, task_id)["boxes"]


def teacher(cfg: MiniWorldConfig) -> LayoutTeacher:
    """The room's teacher (:class:`failmem.envs.base.Teacher`): the scripted oracle's move
    (:func:`oracle_moves`) from a stored pose, given what was shown. Picklable."""
    return LayoutTeacher(partial(_boxes_of, cfg), partial(oracle_moves, cfg), 3)


class MiniWorldOracle:
    """Turns towards and walks to the nearest box not yet failed on, from privileged state
    (:func:`oracle_moves`, the teacher's rule).

    Which boxes failed it learns, like the gridworld oracle, from its own record of the context and from
    the memory bank: the box nearest to the last stored pose of a stored failure."""

    def __init__(self, num_envs: int, cfg: MiniWorldConfig):
        self.num_envs, self.cfg = num_envs, cfg
        self.failed = np.zeros((num_envs, cfg.num_boxes), bool)
        self._bank_failed = np.zeros((num_envs, cfg.num_boxes), bool)
        self._forget = np.zeros(num_envs, bool)
        self._boxes = None
        self._pending = None

    def _mark(self, memory, slots):
        if self._boxes is None or not memory:
            return
        for read in memory:
            last = read.states[-1]  # [b, N, 3]
            failed = read.slot_mask & (read.rewards[-1] < 0)
            for j, b in enumerate(slots):
                for n in np.flatnonzero(failed[j]):
                    d = np.linalg.norm(self._boxes[b] - last[j, n, None, :2], axis=-1)
                    self._bank_failed[b, int(d.argmin())] = True

    def start(self, task_ids, memory):
        self.failed[:] = False
        self._bank_failed[:] = False
        self._pending = (memory, np.arange(self.num_envs))

    def restart(self, mask, memory, keep_context):
        if keep_context:
            return
        slots = np.flatnonzero(mask)
        self.failed[slots] = False
        self._bank_failed[slots] = False
        self._forget[slots] = True
        self._pending = (memory, slots)

    def observe(self, reward, done):
        pass

    def act(self, obs, prev_action, prev_reward, episode_start, info):
        self._boxes = info["priv_boxes"]
        if self._pending is not None:
            self._mark(*self._pending)
            self._pending = None
        hit = np.asarray(info["hit"])
        trap = (hit >= 0) & ~np.asarray(info["is_success"]) & ~self._forget
        self._forget[:] = False
        self.failed[np.flatnonzero(trap), hit[trap]] = True
        tried = self.failed | self._bank_failed
        untried = np.where(tried.all(-1, keepdims=True), True, ~tried)
        return oracle_moves(self.cfg, self._boxes, info["priv_agent"], untried), {}


SPEC = EnvSpec(
    name="miniworld",
    settings=MiniWorldConfig,
    make=make_adapter,
    subprocesses=True,
    presets={
        # 48x48 views (the paper's are 64x64) from 0.8 m (MiniWorld's 1.5 m hides the boxes:
        # benchmarks/archive/room_view.py), evaluated on 1,000 held-out tasks
        "cpu": {**PIXEL_CPU, "miniworld.obs_px": 48, "miniworld.cam_height": 0.8, "eval.tasks": 1000},
        "paper": PIXEL_PAPER,  # the class's defaults: 64x64 views, MiniWorld's camera
        "smoke": {**PIXEL_SMOKE, **smoke_splits("miniworld")},
    },
    teacher=True,
    oracle=lambda cfg, n: MiniWorldOracle(n, cfg),
)
