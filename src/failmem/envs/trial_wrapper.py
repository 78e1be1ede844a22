"""A gymnasium wrapper that runs a single task env under the paper's trial protocol.

Other libraries' recurrent agents (Stable-Baselines3's RecurrentPPO, CleanRL-style LSTM PPO) train on one
gymnasium env and reset it at each episode's end. :class:`TrialWrapper` makes what they see one **trial**:
a task drawn at ``reset`` (or given as ``options={"task": id}``) for ``trial_steps`` steps, the inner env's
episodes restarting on the same task inside it, and a ``Dict`` observation that carries what a meta-RL
agent needs to infer the task across those episodes::

    obs            the inner env's observation (uint8 image)
    prev_action    Discrete(n + 1): the previous action, n at the trial's first step
    prev_reward    Box(1): the previous reward (0 at the trial's first step)
    episode_start  Discrete(2): 1 where this observation starts an episode

The trial, not the episode, is the unit the outer agent sees: ``terminated`` is True at its last step
(nothing follows a trial; its return is the objective, as in failmem's PPO over trials) and the inner
episodes' ends are reported in ``info`` (``episode_ended``, ``is_success``, ``hit``, ``episode_index``).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class TrialWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Trials of ``trial_steps`` steps over a task env.

    Args:
        env: a task env: ``reset(options={"task": id})`` selects a task, and the info of the step that
            ends an episode holds ``is_success`` (failmem's ``failmem/Gridworld-v0``,
            ``failmem/MiniWorldBoxes-v0``, ``failmem/URReacher-v0``, or the user's).
        trial_steps: T, steps per trial (80 in the paper).
        tasks: task ids that ``reset`` draws from; default: ``env.unwrapped.train_tasks``.
    """

    def __init__(self, env: gym.Env, trial_steps: int = 80, tasks=None):
        gym.utils.RecordConstructorArgs.__init__(self, trial_steps=trial_steps, tasks=tasks)
        gym.Wrapper.__init__(self, env)
        if trial_steps < 1:
            raise ValueError(f"trial_steps must be positive (got {trial_steps})")
        if not isinstance(env.action_space, spaces.Discrete):
            raise ValueError(f"TrialWrapper needs a Discrete action space (got {env.action_space})")
        if tasks is None:
            tasks = getattr(env.unwrapped, "train_tasks", None)
            if tasks is None:
                raise ValueError("give TrialWrapper the task ids to draw from (tasks=...): the env has no train_tasks")
        self.tasks = np.asarray(tasks, np.int64)
        self.trial_steps = trial_steps
        n = int(env.action_space.n)
        self.no_action = n
        self.observation_space = spaces.Dict(
            {
                "obs": env.observation_space,
                "prev_action": spaces.Discrete(n + 1),
                "prev_reward": spaces.Box(-np.inf, np.inf, (1,), np.float32),
                "episode_start": spaces.Discrete(2),
            }
        )
        self.task, self.t, self.episode_index = -1, 0, 0

    def _obs(self, obs, prev_action: int, prev_reward: float, start: bool) -> dict:
        return {
            "obs": obs,
            "prev_action": int(prev_action),
            "prev_reward": np.array([prev_reward], np.float32),
            "episode_start": int(start),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)  # seeds self.np_random
        task = (options or {}).get("task")
        self.task = int(self.np_random.choice(self.tasks)) if task is None else int(task)
        self.t, self.episode_index = 0, 0
        obs, info = self.env.reset(seed=seed, options={"task": self.task})
        return self._obs(obs, self.no_action, 0.0, True), info | {"task": self.task, "episode_index": 0}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.t += 1
        ended = bool(terminated or truncated)
        info = dict(info) | {
            "task": self.task,
            "episode_index": self.episode_index,
            "episode_ended": ended,
            "trial_step": self.t,
        }
        trial_over = self.t >= self.trial_steps
        if ended and not trial_over:  # the next episode of the same task starts at once
            obs, _ = self.env.reset(options={"task": self.task})
            self.episode_index += 1
        start = ended and not trial_over  # the last observation of a trial starts nothing
        return self._obs(obs, int(action), float(reward), start), float(reward), trial_over, False, info
