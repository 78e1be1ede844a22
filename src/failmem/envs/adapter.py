"""Run any gymnasium env as a :class:`failmem.envs.base.TaskEnv`.

The user's env must accept ``reset(options={"task": task_id})`` and put ``is_success`` (bool) in the info
of the step that ends an episode; ``hit`` (index of the object the episode ended on, or -1) is optional
and enables the error modes. The adapter steps ``num_envs`` copies in this process, restarts finished
episodes on the same task, and stores the observation itself as the compact state (so the memory bank
holds raw frames: give the env a compact ``state`` in its info, with ``state_space`` and ``render`` here,
if that is too big; the built-in MiniWorld and PyBullet tasks do). ``teacher`` offers the recovery
training's labels (:class:`failmem.envs.base.Teacher`): without one the env trains by the paper's rule.
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np

from failmem.envs.base import INFO_HIT, INFO_IS_SUCCESS, INFO_STATE


class GymTaskAdapter:
    """B copies of a gymnasium env, each on its own task, as one batched TaskEnv.

    Args:
        make_env: builds one env.
        num_envs: B.
        train_tasks, test_tasks: disjoint task ids the env understands.
        num_objects: how many objects an episode can end on (for error modes), or None.
        max_episode_steps: the env's own time limit (its truncation counts as a timeout).
        state_space: the compact state the env reports as ``info["state"]`` (default: the observation).
        render: ``(task_ids [M], states [M, ...]) -> observations [M, H, W, C]`` for that compact state.
        teacher: ``(task_ids [B], states [..., B, ...], known [..., B, X]) -> bool [..., B, A]``, the
            scripted oracle's moves given what was shown (:meth:`failmem.envs.base.Teacher.untried_moves`);
            it becomes this env's ``untried_moves``. It needs ``num_objects`` (what ``known`` is about).
        val_tasks: optional validation task ids, disjoint from both splits: the evaluations during training
            read them (without, they read ``test_tasks``).
    """

    def __init__(
        self,
        make_env: Callable[[], gym.Env],
        num_envs: int,
        train_tasks: np.ndarray,
        test_tasks: np.ndarray,
        num_objects: int | None = None,
        max_episode_steps: int = 80,
        state_space=None,
        render: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
        teacher: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None,
        val_tasks: np.ndarray | None = None,
    ):
        if (state_space is None) != (render is None):
            raise ValueError("give both state_space and render, or neither")
        if teacher is not None:
            if not num_objects:
                raise ValueError("a teacher labels moves by what was shown about each object: give num_objects")
            self.untried_moves = teacher  # the Teacher protocol's method
        self.envs = [make_env() for _ in range(num_envs)]
        self.num_envs = num_envs
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self.state_space = self.single_observation_space if state_space is None else state_space
        self._render = render
        self.draws_frames = render is not None  # the banks keep the frames (``--memory.frames-mb``)
        self.train_tasks = np.asarray(train_tasks, np.int64)
        self.test_tasks = np.asarray(test_tasks, np.int64)
        self.val_tasks = np.zeros(0, np.int64) if val_tasks is None else np.asarray(val_tasks, np.int64)
        self.num_objects = num_objects
        self.max_episode_steps = max_episode_steps
        self.task_ids = np.zeros(num_envs, np.int64)
        self.obs = np.zeros((num_envs, *self.single_observation_space.shape), self.single_observation_space.dtype)
        self.states = (
            self.obs if render is None else np.zeros((num_envs, *self.state_space.shape), self.state_space.dtype)
        )
        self.extra: dict[str, np.ndarray] = {}  # other per-slot arrays the envs report (privileged state)

    def _info(self, success: np.ndarray, hit: np.ndarray) -> dict:
        info = {INFO_IS_SUCCESS: success, INFO_HIT: hit, INFO_STATE: self.states, "task_id": self.task_ids}
        info.update(self.extra)
        return info

    def _keep(self, b: int, info: dict) -> None:
        """Record slot b's compact state and the env's extra info arrays (those with a ``priv_`` prefix)."""
        if self._render is not None:
            self.states[b] = info[INFO_STATE]
        for key, value in info.items():
            if key.startswith("priv_"):
                if key not in self.extra:
                    self.extra[key] = np.zeros((self.num_envs, *np.shape(value)), np.asarray(value).dtype)
                self.extra[key][b] = value

    def reset(self, task_ids: np.ndarray, mask: np.ndarray | None = None):
        task_ids = np.broadcast_to(np.asarray(task_ids, np.int64), (self.num_envs,))
        for b in range(self.num_envs):
            if mask is None or mask[b]:
                self.task_ids[b] = task_ids[b]
                self.obs[b], info = self.envs[b].reset(options={"task": int(task_ids[b])})
                self._keep(b, info)
        return self.obs, self._info(np.zeros(self.num_envs, bool), np.full(self.num_envs, -1, np.int64))

    def step(self, actions: np.ndarray):
        reward = np.zeros(self.num_envs, np.float32)
        terminated = np.zeros(self.num_envs, bool)
        truncated = np.zeros(self.num_envs, bool)
        success = np.zeros(self.num_envs, bool)
        hit = np.full(self.num_envs, -1, np.int64)
        for b, env in enumerate(self.envs):
            obs, r, term, trunc, info = env.step(int(actions[b]))
            reward[b], terminated[b], truncated[b] = r, term, trunc
            success[b] = bool(info.get("is_success", False))
            hit[b] = int(info.get("hit", -1))
            if term or trunc:
                obs, info = env.reset(options={"task": int(self.task_ids[b])})
            self.obs[b] = obs
            self._keep(b, info)
        return self.obs, reward, terminated, truncated, self._info(success, hit)

    def render_states(self, task_ids: np.ndarray, states: np.ndarray) -> np.ndarray:
        if self._render is None:
            return np.asarray(states)
        return self._render(np.asarray(task_ids), np.asarray(states))

    def close(self) -> None:
        for env in self.envs:
            env.close()


class StateRenderer:
    """The memory bank's renderer for an env that reports a compact state: a copy of the env of its own,
    built on first use, draws ``(task_ids [M], states [M, ...])`` with its ``render_states``. (The banks keep
    the frames, ``--memory.frames-mb``: it draws only what they lost.)"""

    def __init__(self, make_env: Callable[[], gym.Env]):
        self.make_env, self.env = make_env, None

    def __call__(self, task_ids: np.ndarray, states: np.ndarray) -> np.ndarray:
        if self.env is None:
            self.env = self.make_env()
        return self.env.render_states(task_ids, states)


def compact_state_adapter(
    make_env: Callable[[], gym.Env],
    cfg,
    num_envs: int,
    num_objects: int,
    state_dim: int,
    teacher=None,
    dtype=np.float32,
):
    """``num_envs`` copies of a built-in env that reports a compact state of ``state_dim`` floats of
    ``dtype`` (and draws it with ``render_states``: exact enough to draw the frame the agent saw), on the
    splits of its config ``cfg`` (``validate()``, ``num_train_tasks``, ``num_test_tasks``, ``num_val_tasks``,
    ``max_episode_steps``), with its ``teacher`` if any."""
    from failmem.envs.base import task_splits

    cfg.validate()
    train, test, val = task_splits(cfg.num_train_tasks, cfg.num_test_tasks, getattr(cfg, "num_val_tasks", 0))
    return GymTaskAdapter(
        make_env,
        num_envs,
        train,
        test,
        val_tasks=val,
        num_objects=num_objects,
        max_episode_steps=cfg.max_episode_steps,
        state_space=gym.spaces.Box(-np.inf, np.inf, (state_dim,), dtype),
        render=StateRenderer(make_env),
        teacher=teacher,
    )
