"""The evaluation protocol of the paper (section 3.1.2).

Every held-out task gets K episodes (default 5), run in parallel over tasks. The memory banks start empty;
after each episode it is offered to the agent's banks (a failure enters a failure bank right away), and the
next episode starts with a fresh snapshot of them. Whether the agent's within-trial context carries over
from one test episode to the next is the ``context`` option: ``episode`` wipes it (the paper's Memory
agent: information carries only through the bank), ``trial`` keeps it (the paper's SNAIL, which sees every
frame of every earlier episode of the task).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from failmem.agent import NO_ACTION, Agent
from failmem.envs.base import INFO_HIT, INFO_IS_SUCCESS, INFO_STATE, TaskEnv
from failmem.errors import ConfigError
from failmem.eval.metrics import summarize
from failmem.memory.bank import MemoryBank

Context = Literal["episode", "trial"]
CONTEXTS = ("episode", "trial")


@dataclass
class EvalConfig:
    """Settings of the evaluation protocol."""

    tasks: int = 500
    """Number of held-out tasks (the first N of the test split)."""
    episodes: int = 5
    """K: test episodes per task."""
    context: str = "episode"
    """``episode``: the agent's context resets at each test episode; ``trial``: it spans all of them."""
    batch: int = 500
    """Tasks run in parallel (lower it for envs that are expensive per copy)."""
    greedy: bool = True
    """Learned agents take their most probable action (the paper's test-time rule); --eval.no-greedy
    samples from the policy instead."""


@dataclass
class EvalResult:
    """Per task and episode: success, return, length, object hit (-1: none). Each array is [n, K]."""

    task_ids: np.ndarray
    success: np.ndarray
    returns: np.ndarray
    lengths: np.ndarray
    hit: np.ndarray

    def summary(self) -> dict:
        return summarize(self.success, self.returns, self.lengths, self.hit)


def validate(cfg: EvalConfig, num_test_tasks: int) -> None:
    if not 1 <= cfg.tasks <= num_test_tasks:
        raise ConfigError(
            f"--tasks must be between 1 and {num_test_tasks}, the number of tasks in the split (got {cfg.tasks})"
        )
    if cfg.episodes < 1:
        raise ConfigError(f"--episodes must be positive (got {cfg.episodes})")
    if cfg.context not in CONTEXTS:
        raise ConfigError(f"--context must be one of {', '.join(CONTEXTS)} (got {cfg.context!r})")
    if cfg.batch < 1:
        raise ConfigError(f"--batch must be positive (got {cfg.batch})")


def evaluate_batch(
    env: TaskEnv, agent: Agent, task_ids: np.ndarray, banks: list[MemoryBank], episodes: int, context: Context
) -> EvalResult:
    """K episodes on each of ``env.num_envs`` tasks at once (``len(task_ids) == env.num_envs``)."""
    b, k, max_steps = env.num_envs, episodes, env.max_episode_steps
    render = env.render_states
    obs, info = env.reset(task_ids)
    agent.start(task_ids, [bank.read(task_ids, render) for bank in banks])
    success = np.zeros((b, k), bool)
    returns = np.zeros((b, k), np.float32)
    lengths = np.zeros((b, k), np.int64)
    hit = np.full((b, k), -1, np.int64)
    # The running episode of every slot, for the bank: [max_steps, B, ...].
    ep_states = np.zeros((max_steps, b, *env.state_space.shape), env.state_space.dtype)
    ep_actions = np.zeros((max_steps, b), np.int64)
    ep_rewards = np.zeros((max_steps, b), np.float32)
    ep_obs = np.zeros((max_steps, *obs.shape), obs.dtype) if any(bank.frames_bytes for bank in banks) else None
    episode = np.zeros(b, np.int64)
    step = np.zeros(b, np.int64)
    prev_action = np.full(b, NO_ACTION, np.int64)
    prev_reward = np.zeros(b, np.float32)
    episode_start = np.ones(b, bool)
    slots = np.arange(b)
    while (episode < k).any():
        ep_states[step, slots] = info[INFO_STATE]
        if ep_obs is not None:
            ep_obs[step, slots] = obs
        actions, _ = agent.act(obs, prev_action, prev_reward, episode_start, info)
        obs, reward, terminated, truncated, info = env.step(actions)
        agent.observe(reward, terminated | truncated)
        live = episode < k
        ep_actions[step, slots], ep_rewards[step, slots] = actions, reward
        row = np.minimum(episode, k - 1)
        returns[slots[live], row[live]] += reward[live]
        step += 1
        done = (terminated | truncated) & live
        prev_action, prev_reward = np.asarray(actions, np.int64), reward.astype(np.float32)
        episode_start = terminated | truncated
        if done.any():
            idx = slots[done]
            success[idx, episode[idx]] = info[INFO_IS_SUCCESS][idx]
            hit[idx, episode[idx]] = info[INFO_HIT][idx]
            lengths[idx, episode[idx]] = step[idx]
            for i in idx:
                n = step[i]
                for bank in banks:
                    bank.add(
                        task_ids[i],
                        ep_states[:n, i],
                        ep_actions[:n, i],
                        ep_rewards[:n, i],
                        bool(info[INFO_IS_SUCCESS][i]),
                        hit=int(info[INFO_HIT][i]),
                        obs=None if ep_obs is None else ep_obs[:n, i],
                    )
            episode[idx] += 1
            step[idx] = 0
            again = done & (episode < k)
            if again.any():
                sub = task_ids[again]
                agent.restart(again, [bank.read(sub, render) for bank in banks], keep_context=context == "trial")
                if context == "episode":
                    prev_action[again], prev_reward[again] = NO_ACTION, 0.0
        step[episode_start & ~done] = 0  # finished slots keep stepping; keep their buffers in range
    return EvalResult(np.asarray(task_ids), success, returns, lengths, hit)


def evaluate(env_factory, agent_factory, cfg: EvalConfig, bank_factory, test_tasks: np.ndarray) -> EvalResult:
    """Run the protocol on the first ``cfg.tasks`` test tasks, ``cfg.batch`` at a time.

    Args:
        env_factory: ``num_envs -> TaskEnv``.
        agent_factory: ``num_envs -> Agent``.
        bank_factory: ``() -> list[MemoryBank]``, the agent's banks, fresh (empty).
        test_tasks: the env's held-out task ids.
    """
    validate(cfg, len(test_tasks))
    tasks = np.asarray(test_tasks[: cfg.tasks])
    parts, envs = [], {}  # one env per batch size, reused: Python-stepped envs are slow to build
    for first in range(0, len(tasks), cfg.batch):
        chunk = tasks[first : first + cfg.batch]
        if len(chunk) not in envs:
            envs[len(chunk)] = env_factory(len(chunk))
        parts.append(
            evaluate_batch(
                envs[len(chunk)],
                agent_factory(len(chunk)),
                chunk,
                bank_factory(),
                cfg.episodes,
                cfg.context,
            )
        )
    for env in envs.values():
        if hasattr(env, "close"):
            env.close()
    return EvalResult(
        *(np.concatenate([getattr(p, f) for p in parts]) for f in ("task_ids", "success", "returns", "lengths", "hit"))
    )
