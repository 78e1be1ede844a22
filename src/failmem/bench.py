"""Speed measurements behind ``failmem bench``."""

from __future__ import annotations

import time

import numpy as np

from failmem.envs.base import INFO_STATE
from failmem.envs.registry import EnvConfig, check_env_name, make_env
from failmem.errors import ConfigError


def bench_env(
    env: str, cell_px: int = 4, num_envs: int = 64, steps: int = 2000, seed: int = 0, workers: int = 0
) -> dict:
    """Env-steps per second of ``num_envs`` envs under random actions, episodes restarting as in a trial."""
    check_env_name(env)
    if steps < 1:
        raise ConfigError(f"--steps must be positive (got {steps})")
    cfg = EnvConfig(name=env, workers=workers)
    if env == "gridworld":
        from dataclasses import replace

        cfg = EnvConfig(name=env, gridworld=replace(cfg.gridworld, cell_px=cell_px), workers=workers)
    batch = make_env(cfg, num_envs)
    rng = np.random.default_rng(seed)
    batch.reset(rng.choice(batch.train_tasks, num_envs))
    actions = rng.integers(0, batch.single_action_space.n, (steps, num_envs))
    for a in actions[: min(50, steps)]:  # warm-up
        batch.step(a)
    start = time.perf_counter()
    episodes = 0
    for a in actions:
        _, _, term, trunc, _ = batch.step(a)
        episodes += int((term | trunc).sum())
    elapsed = time.perf_counter() - start
    if hasattr(batch, "close"):
        batch.close()
    return {
        "env": env,
        "workers": workers,
        "obs_shape": list(batch.single_observation_space.shape),
        "num_envs": num_envs,
        "steps": steps,
        "episodes_ended": episodes,
        "seconds": elapsed,
        "env_steps_per_s": steps * num_envs / elapsed,
    }


def upcoming_tasks(trainer, rollouts: int) -> np.ndarray:
    """The training tasks that the trainer's next ``rollouts`` calls of ``collect`` will sample (its own
    ``draw_tasks`` on a copy of its task sampler: the same draws in the same order)."""
    rng = np.random.Generator(type(trainer.sampler.bit_generator)())
    rng.bit_generator.state = trainer.sampler.bit_generator.state
    return np.unique(np.concatenate([trainer.draw_tasks(rng)[0] for _ in range(rollouts)]))


def fill_banks(trainer, rollouts: int, seed: int = 0) -> None:
    """Fill the banks of the tasks of the trainer's next ``rollouts`` rollouts to capacity (the steady state
    of a long run, when the memory reader has the most to encode). Each stored episode is L consecutive
    steps of a random-action walk on its task, so the stored frames repeat as a wandering agent's do (the
    update encodes each distinct frame once: a bank of identical frames would flatter it). The banks keep the
    walk's frames as a run's banks keep its episodes' (``--memory.frames-mb``)."""
    env, mem = trainer.env, trainer.cfg.memory
    rng = np.random.default_rng(seed)
    tasks = upcoming_tasks(trainer, rollouts)
    walk = mem.capacity * mem.length
    for start in range(0, len(tasks), env.num_envs):
        chunk = tasks[start : start + env.num_envs]
        slots = np.resize(chunk, env.num_envs)  # pad a last partial chunk with repeats
        obs, info = env.reset(slots)
        states = np.empty((walk, env.num_envs, *env.state_space.shape), env.state_space.dtype)
        frames = np.empty((walk, *obs.shape), obs.dtype)
        for t in range(walk):
            states[t], frames[t] = info[INFO_STATE], obs
            obs, _, _, _, info = env.step(rng.integers(0, env.single_action_space.n, env.num_envs))
        actions = rng.integers(0, env.single_action_space.n, mem.length)
        rewards = np.zeros(mem.length, np.float32)
        rewards[-1] = -1.0
        for i, task in enumerate(chunk):
            for bank in trainer.banks:
                success = bank.admit == "successes"
                for k in range(mem.capacity):
                    window = slice(k * mem.length, (k + 1) * mem.length)
                    bank.add(task, states[window, i], actions, rewards, success=success, obs=frames[window, i])


def bench_train(cfg, rollouts: int = 5, full_banks: bool = True) -> dict:
    """Time ``rollouts`` iterations of the training loop (after one warm-up), in a scratch run.

    With ``full_banks`` every task's memory bank starts full, the steady state of a long run (an empty
    bank costs the memory reader nothing). Returns env-steps/s end to end and the shares of time spent in
    rollouts and in updates.
    """
    import tempfile
    from dataclasses import replace
    from pathlib import Path

    from failmem.train import Trainer

    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(replace(cfg, run_dir=Path(tmp)), quiet=True)
        if full_banks:
            fill_banks(trainer, rollouts + 1)
        trainer.iterate()  # warm-up: allocations, first-call overheads
        rows = [trainer.iterate() for _ in range(rollouts)]
    rollout_s = sum(r["rollout_s"] for r in rows)
    update_s = sum(r["update_s"] for r in rows)
    steps = cfg.ppo.num_trials * cfg.ppo.trial_steps * rollouts
    import torch

    return {
        "preset": cfg.preset,
        "agent": cfg.agent,
        "rollouts": rollouts,
        "full_banks": full_banks,
        "env_steps": steps,
        "seconds": rollout_s + update_s,
        "env_steps_per_s": steps / (rollout_s + update_s),
        "rollout_share": rollout_s / (rollout_s + update_s),
        "update_share": update_s / (rollout_s + update_s),
        "rollout_env_steps_per_s": steps / rollout_s,
        "threads": torch.get_num_threads(),
    }
