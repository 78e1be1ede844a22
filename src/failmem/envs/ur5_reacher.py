"""The UR5 reacher of the paper (section 3.3, Appendix A), in PyBullet.

A UR5 arm stands beside a table with 3 balls of distinct colours (red, green, blue) whose xy positions
are uniform in a 0.5 m x 0.6 m region; one colour is the target. A task is the balls' positions and the
target colour, drawn deterministically from the task id. An action moves the end effector by (dx, dy, dz),
each in {-0.04, 0, +0.04} m (27 discrete actions), within workspace limits, by inverse kinematics. +5 for
touching the target ball, -1 for another ball, 0 otherwise; an episode ends on a touch or after 80 steps.
The observation is a 64x64 RGB image from a fixed camera over the table; there is no joint or ball state
in it.

Touching: the end effector's tip (a sphere of radius 0.02 m) comes within a ball's radius along the
segment it moved (so a diagonal move cannot jump over a ball). The arm is kinematic: joint angles are set
from the inverse kinematics, with no dynamics, so a step is deterministic and cheap.

The arm is a UR5 built from primitive shapes (cylinders) on the published kinematic parameters (the joint
origins of ``ur_description``); it renders about 10x faster than the mesh model. ``--reacher.arm mesh``
loads the mesh model of PyPI ``example-robot-data`` instead (installed separately). The compact state of
a step is the tip's position and the 6 joint angles.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import sys
import tempfile
from dataclasses import dataclass
from functools import partial

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from failmem.envs.base import PIXEL_CPU, PIXEL_PAPER, PIXEL_SMOKE, EnvSpec, LayoutTeacher, smoke_splits, task_splits
from failmem.errors import ConfigError, check_choice, check_non_negative, check_positive_fields

COLOURS = {"red": (0.9, 0.1, 0.1, 1), "green": (0.1, 0.7, 0.15, 1), "blue": (0.12, 0.25, 0.9, 1)}
STEP = 0.04
ACTIONS = np.array(list(itertools.product((-STEP, 0.0, STEP), repeat=3)), np.float32)  # [27, 3]
NOOP = int(np.flatnonzero((ACTIONS == 0).all(1))[0])
TIP_RADIUS = 0.02

# The UR5's joints: (name, parent, child, xyz, rpy, axis), as in ur_description's ur5.urdf.xacro.
UR5_JOINTS = (
    ("shoulder_pan_joint", "base_link", "shoulder_link", (0, 0, 0.089159), (0, 0, 0), (0, 0, 1)),
    ("shoulder_lift_joint", "shoulder_link", "upper_arm_link", (0, 0.13585, 0), (0, math.pi / 2, 0), (0, 1, 0)),
    ("elbow_joint", "upper_arm_link", "forearm_link", (0, -0.1197, 0.425), (0, 0, 0), (0, 1, 0)),
    ("wrist_1_joint", "forearm_link", "wrist_1_link", (0, 0, 0.39225), (0, math.pi / 2, 0), (0, 1, 0)),
    ("wrist_2_joint", "wrist_1_link", "wrist_2_link", (0, 0.093, 0), (0, 0, 0), (0, 0, 1)),
    ("wrist_3_joint", "wrist_2_link", "wrist_3_link", (0, 0, 0.09465), (0, 0, 0), (0, 1, 0)),
)
EE_OFFSET = (0, 0.0823, 0)  # ee_fixed_joint: wrist_3_link -> ee_link
# Each link drawn as a cylinder: (link, xyz of its centre, rpy, radius, length).
UR5_SHAPES = {
    "base_link": ((0, 0, 0.045), (0, 0, 0), 0.075, 0.09),
    "shoulder_link": ((0, 0.065, 0), (math.pi / 2, 0, 0), 0.06, 0.14),
    "upper_arm_link": ((0, 0, 0.2125), (0, 0, 0), 0.05, 0.425),
    "forearm_link": ((0, 0, 0.196), (0, 0, 0), 0.04, 0.39),
    "wrist_1_link": ((0, 0.046, 0), (math.pi / 2, 0, 0), 0.04, 0.093),
    "wrist_2_link": ((0, 0, 0.047), (0, 0, 0), 0.04, 0.094),
    "wrist_3_link": ((0, 0.041, 0), (math.pi / 2, 0, 0), 0.035, 0.082),
    "ee_link": ((0, 0, 0), (0, 0, 0), TIP_RADIUS, 0.0),
}


INERTIA = '<mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/>'
LIMIT = '<limit lower="-6.2832" upper="6.2832" effort="150" velocity="3.15"/>'


def primitive_ur5_urdf() -> str:
    """URDF text of the primitive-shape UR5 (visual shapes only; the arm is kinematic)."""

    def link(name):
        xyz, rpy, r, length = UR5_SHAPES[name]
        geom = f'<sphere radius="{r}"/>' if length == 0 else f'<cylinder radius="{r}" length="{length}"/>'
        colour = "0.9 0.9 0.92 1" if name != "ee_link" else "0.2 0.2 0.2 1"
        return (
            f'<link name="{name}"><visual><origin xyz="{" ".join(map(str, xyz))}" rpy="{" ".join(map(str, rpy))}"/>'
            f'<geometry>{geom}</geometry><material name="m_{name}"><color rgba="{colour}"/></material></visual>'
            f"<inertial>{INERTIA}</inertial></link>"
        )

    parts = ['<?xml version="1.0"?><robot name="ur5_primitive">', link("base_link")]
    for name, parent, child, xyz, rpy, axis in UR5_JOINTS:
        parts.append(link(child))
        parts.append(
            f'<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{" ".join(map(str, xyz))}" rpy="{" ".join(map(str, rpy))}"/>'
            f'<axis xyz="{" ".join(map(str, axis))}"/>{LIMIT}</joint>'
        )
    parts.append(link("ee_link"))
    parts.append(
        f'<joint name="ee_fixed_joint" type="fixed"><parent link="wrist_3_link"/><child link="ee_link"/>'
        f'<origin xyz="{" ".join(map(str, EE_OFFSET))}" rpy="0 0 {math.pi / 2}"/></joint>'
    )
    parts.append("</robot>")
    return "".join(parts)


def mesh_ur5_urdf() -> str:
    """Path of the UR5 mesh model shipped by PyPI ``example-robot-data`` (ConfigError if absent)."""
    for root in sys.path:
        path = os.path.join(root, "cmeel.prefix/share/example-robot-data/robots/ur_description/urdf/ur5_robot.urdf")
        if os.path.isfile(path):
            return path
    raise ConfigError(
        "--reacher.arm mesh needs PyPI example-robot-data (pip install --no-deps example-robot-data==6.0.0)"
    )


@dataclass(frozen=True)
class ReacherConfig:
    """The UR5 reacher's rules and task splits (paper 3.3)."""

    num_balls: int = 3
    """Balls, one target and the rest traps (at most 3 colours)."""
    ball_radius: float = 0.04
    region_x: tuple[float, float] = (0.2, 0.7)
    """The balls' x range (0.5 m), metres in front of the arm's base."""
    region_y: tuple[float, float] = (-0.3, 0.3)
    """The balls' y range (0.6 m)."""
    z_range: tuple[float, float] = (0.02, 0.40)
    """The end effector's height limits above the table."""
    home: tuple[float, float, float] = (0.45, 0.0, 0.30)
    """The end effector's position at the start of every episode."""
    obs_px: int = 64
    cam_fov: float = 50.0
    """The camera's vertical field of view, degrees (a smaller one draws the balls larger:
    ``benchmarks/archive/arm_view.py``)."""
    cam_eye: tuple[float, float, float] = (1.2, 0.0, 0.9)
    """Where the camera is, metres (the arm's base at the origin, the balls' region in +x): by default in
    front of the table, facing the arm, and above it."""
    cam_target: tuple[float, float, float] = (0.4, 0.0, 0.0)
    """The point the camera looks at (the image's top is towards the arm's base, -x)."""
    max_episode_steps: int = 80
    num_train_tasks: int = 1_000
    num_test_tasks: int = 200
    num_val_tasks: int = 200
    """The validation split (ids after the test split's; the evaluations during training read it; 0: none)."""
    layout_seed: int = 0
    arm: str = "primitive"
    """primitive (shapes on the published kinematics, fast) or mesh (example-robot-data's model)."""

    def validate(self) -> None:
        if not 1 <= self.num_balls <= len(COLOURS):
            raise ConfigError(f"--reacher.num-balls must be between 1 and {len(COLOURS)} (got {self.num_balls})")
        check_choice("--reacher.arm", self.arm, ("primitive", "mesh"))
        if len(self.cam_eye) != 3 or len(self.cam_target) != 3:
            raise ConfigError("--reacher.cam-eye and --reacher.cam-target take 3 numbers each (x y z, metres)")
        if np.allclose(np.subtract(self.cam_eye, self.cam_target)[1:], 0):
            raise ConfigError(
                "--reacher.cam-eye must not be straight in line with --reacher.cam-target along x "
                "(the image's up is -x)"
            )
        check_positive_fields(
            self, "reacher", ("obs_px", "cam_fov", "max_episode_steps", "num_train_tasks", "num_test_tasks")
        )
        check_non_negative({"--reacher.num-val-tasks": self.num_val_tasks})


def layout(cfg: ReacherConfig, task_id: int) -> dict:
    """The task's balls [X, 3] and target index, from the task id alone."""
    rng = np.random.default_rng([cfg.layout_seed, 11, int(task_id)])
    balls: list[np.ndarray] = []
    while len(balls) < cfg.num_balls:  # apart enough to touch one without the others
        p = np.array([rng.uniform(*cfg.region_x), rng.uniform(*cfg.region_y), cfg.ball_radius])
        if all(np.linalg.norm(p[:2] - q[:2]) > 4 * cfg.ball_radius + 2 * TIP_RADIUS for q in balls):
            balls.append(p)
    return {"balls": np.array(balls), "goal": int(rng.integers(cfg.num_balls))}


def segment_distance(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Distance from points c [X, 3] to the segment a-b."""
    ab = b - a
    t = np.clip(((c - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * ab - c, axis=-1)


@contextlib.contextmanager
def _quiet_stdout():
    """Silence the process's file descriptor 1 (C-level prints) for the duration."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


class URReacherEnv(gym.Env):
    """One arm and table; ``reset(options={"task": id})`` puts it on a task (default: keep the current one).

    Info of every step: ``is_success``, ``hit`` (ball index or -1), ``state`` (tip xyz + 6 joint angles),
    and the privileged ``priv_tip`` and ``priv_balls`` (for the scripted oracle) and ``priv_goal`` (a
    training label of ``--ppo.goal-coef``)."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, render_mode: str | None = None, **config):
        cfg = config.pop("cfg", None) or ReacherConfig(**config)
        cfg.validate()
        self.cfg, self.render_mode = cfg, render_mode
        self.train_tasks, self.test_tasks, self.val_tasks = task_splits(
            cfg.num_train_tasks, cfg.num_test_tasks, cfg.num_val_tasks
        )
        import pybullet
        from pybullet_utils import bullet_client

        self.pb = pybullet
        with _quiet_stdout():  # PyBullet's C code prints "argv[0]=" on every connect
            self.client = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        c = self.client
        if cfg.arm == "primitive":
            path = os.path.join(tempfile.gettempdir(), f"failmem_ur5_primitive_{os.getpid()}.urdf")
            with open(path, "w") as f:
                f.write(primitive_ur5_urdf())
        else:
            path = mesh_ur5_urdf()
        self.arm = c.loadURDF(path, basePosition=[0, 0, 0], useFixedBase=True)
        names = [c.getJointInfo(self.arm, j)[1].decode() for j in range(c.getNumJoints(self.arm))]
        self.joints = [names.index(j[0]) for j in UR5_JOINTS]
        self.ee = names.index("ee_fixed_joint")
        table = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=[0.6, 0.6, 0.01], rgbaColor=[0.55, 0.4, 0.3, 1])
        c.createMultiBody(0, baseVisualShapeIndex=table, basePosition=[0.5, 0, -0.01])
        self.ball_ids = []
        for name in list(COLOURS)[: cfg.num_balls]:
            shape = c.createVisualShape(pybullet.GEOM_SPHERE, radius=cfg.ball_radius, rgbaColor=COLOURS[name])
            self.ball_ids.append(c.createMultiBody(0, baseVisualShapeIndex=shape, basePosition=[0, 0, -1]))
        self.view = c.computeViewMatrix(
            cameraEyePosition=list(cfg.cam_eye), cameraTargetPosition=list(cfg.cam_target), cameraUpVector=[-1, 0, 0]
        )
        self.proj = c.computeProjectionMatrixFOV(fov=cfg.cam_fov, aspect=1.0, nearVal=0.05, farVal=3.0)
        self.observation_space = spaces.Box(0, 255, (cfg.obs_px, cfg.obs_px, 3), np.uint8)
        self.action_space = spaces.Discrete(len(ACTIONS))
        self.down = c.getQuaternionFromEuler([0, math.pi / 2, 0])  # the ee frame's x axis (the tool) points down
        self.rest = [0.0, -1.2, 1.6, -1.97, -1.57, 0.0]
        self._task, self._layout = None, None
        self.t = 0
        self._home_q = None
        self._last = None

    # -- kinematics -----------------------------------------------------------------------------------
    def set_joints(self, q) -> None:
        for j, angle in zip(self.joints, q):
            self.client.resetJointState(self.arm, j, float(angle))

    def joints_now(self) -> np.ndarray:
        return np.array([self.client.getJointState(self.arm, j)[0] for j in self.joints], np.float32)

    def tip(self) -> np.ndarray:
        return np.array(self.client.getLinkState(self.arm, self.ee, computeForwardKinematics=True)[4], np.float32)

    def move_tip(self, target: np.ndarray, tries: int = 4) -> None:
        """Inverse kinematics to ``target`` with the tool pointing down, from the current joints (refined
        from its own answer until the tip is within 2 mm, at most ``tries`` times)."""
        for _ in range(tries):
            q = self.client.calculateInverseKinematics(
                self.arm, self.ee, target.tolist(), self.down, maxNumIterations=100, residualThreshold=1e-5
            )
            self.set_joints(q[:6])
            if np.abs(self.tip() - target).max() < 2e-3:
                return

    def clip(self, p: np.ndarray) -> np.ndarray:
        """The workspace: the balls' region plus 5 cm on each side, between the height limits."""
        c = self.cfg
        lo = np.array([c.region_x[0] - 0.05, c.region_y[0] - 0.05, c.z_range[0]])
        hi = np.array([c.region_x[1] + 0.05, c.region_y[1] + 0.05, c.z_range[1]])
        return np.clip(p, lo, hi)

    # -- task -----------------------------------------------------------------------------------------
    def set_task(self, task_id: int) -> None:
        if task_id != self._task:
            self._task, self._layout = int(task_id), layout(self.cfg, task_id)
            for ball, pos in zip(self.ball_ids, self._layout["balls"]):
                self.client.resetBasePositionAndOrientation(ball, pos.tolist(), [0, 0, 0, 1])
        if self._home_q is None:
            self.set_joints(self.rest)
            for _ in range(3):
                self.move_tip(np.array(self.cfg.home))
            self._home_q = self.joints_now()
        self.set_joints(self._home_q)

    def state(self) -> np.ndarray:
        """(tip xyz, six joint angles) in float64: exact, so that ``render_states`` draws the view it came from."""
        joints = [self.client.getJointState(self.arm, j)[0] for j in self.joints]
        return np.array([*self.tip(), *joints], np.float64)

    def _info(self, success=False, hit=-1) -> dict:
        return {
            "is_success": success,
            "hit": hit,
            "state": self.state(),
            "priv_tip": self.tip(),
            "priv_goal": np.int64(self._layout["goal"]),
            "priv_balls": self._layout["balls"].astype(np.float32),
        }

    def render_obs(self) -> np.ndarray:
        px = self.cfg.obs_px
        img = self.client.getCameraImage(
            px, px, self.view, self.proj, renderer=self.pb.ER_TINY_RENDERER, flags=self.pb.ER_NO_SEGMENTATION_MASK
        )[2]
        return np.asarray(img, np.uint8).reshape(px, px, 4)[..., :3].copy()

    # -- gymnasium ------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        task = self._task if not options or "task" not in options else int(options["task"])
        self.set_task(0 if task is None else task)
        self.t = 0
        self._last = self.render_obs()
        return self._last, self._info()

    def step(self, action):
        action = int(action)
        if not 0 <= action < len(ACTIONS):
            raise ValueError(f"action must be in [0, {len(ACTIONS)}) (got {action})")
        self.t += 1
        before = self.tip()
        target = self.clip(before + ACTIONS[action])
        if action != NOOP:
            self.move_tip(target)
        after = self.tip()
        d = segment_distance(before, after, self._layout["balls"])
        touching = np.flatnonzero(d < self.cfg.ball_radius + TIP_RADIUS)
        hit = -1
        if len(touching):  # the first ball along the move
            hit = int(touching[np.argmin(np.linalg.norm(self._layout["balls"][touching] - before, axis=-1))])
        success = hit >= 0 and hit == self._layout["goal"]
        reward = 0.0 if hit < 0 else (5.0 if success else -1.0)
        terminated = hit >= 0
        truncated = not terminated and self.t >= self.cfg.max_episode_steps
        self._last = self.render_obs()
        return self._last, reward, terminated, truncated, self._info(success, hit)

    def render(self):
        return self._last

    def render_states(self, task_ids: np.ndarray, states: np.ndarray) -> np.ndarray:
        """Images of stored states: task_ids [M], states [M, 9] -> uint8 [M, H, W, 3] (moves this env)."""
        out = np.zeros((len(task_ids), *self.observation_space.shape), np.uint8)
        for i in np.argsort(task_ids, kind="stable"):
            self.set_task(int(task_ids[i]))
            self.set_joints(states[i, 3:9])
            out[i] = self.render_obs()
        return out

    def close(self):
        try:
            self.client.disconnect()
        except Exception:
            pass


def make_adapter(cfg: ReacherConfig, num_envs: int):
    """``num_envs`` arms in this process, as a TaskEnv."""
    from failmem.envs.adapter import compact_state_adapter

    return compact_state_adapter(
        partial(URReacherEnv, cfg=cfg), cfg, num_envs, cfg.num_balls, 9, teacher(cfg), dtype=np.float64
    )


#: The height at which the oracle travels over the balls before it descends onto its target.
SAFE_Z = 0.14


def oracle_moves(balls: np.ndarray, tip: np.ndarray, candidate: np.ndarray) -> np.ndarray:
    """The scripted oracle's action: to the nearest candidate ball (in xy), travelling above the balls at
    :data:`SAFE_Z`, then straight down onto it.

    Args:
        balls: [..., X, 3] the task's balls.
        tip: [..., 3] the end effector (the first 3 numbers of the env's ``state``).
        candidate: bool [..., X], the balls that may be the target (at least one per row).

    Returns:
        int64 [...]: an index into :data:`ACTIONS`.
    """
    balls, tip = np.asarray(balls, np.float64), np.asarray(tip, np.float64)
    d = np.linalg.norm(balls[..., :2] - tip[..., None, :2], axis=-1)
    near = np.where(candidate, d, np.inf).argmin(-1)
    diff = np.take_along_axis(balls, near[..., None, None], -2)[..., 0, :] - tip  # [..., 3]
    off = np.abs(diff[..., :2]) > STEP / 2
    far = off.any(-1)
    xy = np.where(far[..., None], np.sign(diff[..., :2]) * off, 0)
    z = np.where(far, (tip[..., 2] < SAFE_Z).astype(np.float64), -1.0)
    sign = np.concatenate([xy, z[..., None]], -1).astype(np.int64) + 1  # 0, 1, 2 per axis
    return sign[..., 0] * 9 + sign[..., 1] * 3 + sign[..., 2]  # ACTIONS is the product of (-, 0, +) per axis


def _balls_of(cfg: ReacherConfig, task_id: int) -> np.ndarray:
    return layout(cfg, task_id)["balls"]


def _state_moves(balls: np.ndarray, states: np.ndarray, candidate: np.ndarray) -> np.ndarray:
    return oracle_moves(balls, states[..., :3], candidate)  # the tip is the state's first 3 numbers


def teacher(cfg: ReacherConfig) -> LayoutTeacher:
    """The arm's teacher (:class:`failmem.envs.base.Teacher`): the scripted oracle's move
    (:func:`oracle_moves`) from a stored state (the tip's position), given what was shown. Picklable."""
    return LayoutTeacher(partial(_balls_of, cfg), _state_moves, len(ACTIONS))


class ReacherOracle:
    """Reaches for the nearest ball not yet failed on, from privileged state (:func:`oracle_moves`, the
    teacher's rule). Failed balls come from its own record and from the memory bank (the ball nearest
    to where a stored failure's last move ended)."""

    def __init__(self, num_envs: int, cfg: ReacherConfig):
        self.num_envs, self.cfg = num_envs, cfg
        self.failed = np.zeros((num_envs, cfg.num_balls), bool)
        self._forget = np.zeros(num_envs, bool)
        self._pending = None

    def _mark(self, memory, slots, balls):
        for read in memory:
            last = read.states[-1][..., :3] + ACTIONS[read.actions[-1]]  # [b, N, 3] where the last move aimed
            failed = read.slot_mask & (read.rewards[-1] < 0)
            for j, b in enumerate(slots):
                for n in np.flatnonzero(failed[j]):
                    self.failed[b, int(np.linalg.norm(balls[b] - last[j, n], axis=-1).argmin())] = True

    def start(self, task_ids, memory):
        self.failed[:] = False
        self._pending = (memory, np.arange(self.num_envs))

    def restart(self, mask, memory, keep_context):
        if keep_context:
            return
        slots = np.flatnonzero(mask)
        self.failed[slots] = False
        self._forget[slots] = True
        self._pending = (memory, slots)

    def observe(self, reward, done):
        pass

    def act(self, obs, prev_action, prev_reward, episode_start, info):
        balls, tip = info["priv_balls"], info["priv_tip"]
        if self._pending is not None:
            self._mark(*self._pending, balls)
            self._pending = None
        hit = np.asarray(info["hit"])
        trap = (hit >= 0) & ~np.asarray(info["is_success"]) & ~self._forget
        self._forget[:] = False
        self.failed[np.flatnonzero(trap), hit[trap]] = True
        untried = np.where(self.failed.all(-1, keepdims=True), True, ~self.failed)
        return oracle_moves(balls, tip, untried), {}


#: The cpu preset's camera for the arm: straight down from 1.25 m over the middle of the balls' region, 40
#: degrees of view (the whole workspace in the frame; from the front the tip leaves it:
#: ``benchmarks/archive/arm_view.py``, docs/presets.md).
ARM_TOP_CAMERA = {"cam_eye": (0.45, 0.0, 1.25), "cam_target": (0.45, 0.0, 0.0), "cam_fov": 40.0}

SPEC = EnvSpec(
    name="reacher",
    settings=ReacherConfig,
    make=make_adapter,
    subprocesses=True,
    presets={
        # 48x48 views from above, on 10,000 training tasks (the paper's 1,000 are learnt by heart: held out,
        # 0.66 against 0.80 by the fifth episode at 2M steps; docs/results/pixel-recovery.md), 200 held-out
        # tasks, stepped in 2 subprocesses (measured: docs/performance.md)
        "cpu": {
            **PIXEL_CPU,
            "reacher.obs_px": 48,
            "reacher.num_train_tasks": 10_000,
            **{"reacher." + k: v for k, v in ARM_TOP_CAMERA.items()},
            "eval.tasks": 200,
            "env_workers": 2,
        },
        "paper": PIXEL_PAPER,  # the class's defaults: 64x64 views from the front, 1,000 training tasks
        "smoke": {**PIXEL_SMOKE, **smoke_splits("reacher")},
    },
    teacher=True,
    oracle=lambda cfg, n: ReacherOracle(n, cfg),
    # The recovery recipe without its distillation (measured, docs/results/pixel-recovery.md, "The arm"):
    # distilled into its policy from the start, the path head's first guesses (the marginal of the teacher's
    # moves in the plane) became the policy within 20k steps and the tip stopped going down: no ball touched in
    # 0.25M steps. Without the distillation the path head still shapes the trunk and PPO finds the balls
    # (touching from 0.05M steps).
    recipe_exceptions={"recovery": {"ppo.distil_coef": 0.0}},
)
