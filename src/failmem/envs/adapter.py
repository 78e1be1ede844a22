"""Run any gymnasium env as a :class:`failmem.envs.base.TaskEnv`.

The user's env must accept ``reset(options={"task": task_id})`` and put ``is_success`` (bool) in the info
of the step that ends an episode; ``hit`` (index of the object the episode ended on, or -1) is optional
and enables the error modes. The adapter steps ``num_envs`` copies in this process, restarts finished
episodes on the same task, and stores the observation itself as the compact state (so the memory bank
holds raw frames: give the env a compact ``state`` in its info and a ``render_states`` if that is too big).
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
    """

    def __init__(
        self,
        make_env: Callable[[], gym.Env],
        num_envs: int,
        train_tasks: np.ndarray,
        test_tasks: np.ndarray,
        num_objects: int | None = None,
        max_episode_steps: int = 80,
    ):
        self.envs = [make_env() for _ in range(num_envs)]
        self.num_envs = num_envs
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self.state_space = self.single_observation_space
        self.train_tasks = np.asarray(train_tasks, np.int64)
        self.test_tasks = np.asarray(test_tasks, np.int64)
        self.num_objects = num_objects
        self.max_episode_steps = max_episode_steps
        self.task_ids = np.zeros(num_envs, np.int64)
        self.obs = np.zeros((num_envs, *self.single_observation_space.shape), self.single_observation_space.dtype)

    def _info(self, success: np.ndarray, hit: np.ndarray) -> dict:
        return {INFO_IS_SUCCESS: success, INFO_HIT: hit, INFO_STATE: self.obs, "task_id": self.task_ids}

    def reset(self, task_ids: np.ndarray, mask: np.ndarray | None = None):
        task_ids = np.broadcast_to(np.asarray(task_ids, np.int64), (self.num_envs,))
        for b in range(self.num_envs):
            if mask is None or mask[b]:
                self.task_ids[b] = task_ids[b]
                self.obs[b], _ = self.envs[b].reset(options={"task": int(task_ids[b])})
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
                obs, _ = env.reset(options={"task": int(self.task_ids[b])})
            self.obs[b] = obs
        return self.obs, reward, terminated, truncated, self._info(success, hit)

    def render_states(self, task_ids: np.ndarray, states: np.ndarray) -> np.ndarray:
        return np.asarray(states)
