"""Speed measurements behind ``failmem bench``."""

from __future__ import annotations

import time

import numpy as np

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


def fill_banks(trainer) -> None:
    """Fill every training task's banks to capacity with episodes of L steps (as late in training, when the
    memory reader has the most to encode)."""
    env, mem = trainer.env, trainer.cfg.memory
    states = np.zeros((mem.length, *env.state_space.shape), env.state_space.dtype)
    actions, rewards = np.zeros(mem.length, np.int64), np.full(mem.length, -1.0, np.float32)
    for bank in trainer.banks:
        success = bank.admit == "successes"
        for task in env.train_tasks:
            for _ in range(mem.capacity):
                bank.add(task, states, actions, rewards, success=success)


def bench_train(cfg, rollouts: int = 5, full_banks: bool = True) -> dict:
    """Time ``rollouts`` iterations of the training loop (after one warm-up), in a scratch run.

    With ``full_banks`` every task's memory bank starts full, the steady state of a long run (an empty
    bank costs the memory reader nothing). Returns env-steps/s end to end and the shares of time spent in
    rollouts and in updates.
    """
    import tempfile
    from dataclasses import replace
    from pathlib import Path

    from failmem.algos.train import Trainer

    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(replace(cfg, run_dir=Path(tmp)), quiet=True)
        if full_banks:
            fill_banks(trainer)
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
