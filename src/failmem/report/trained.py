"""Evaluating a trained run: the protocol on its latest checkpoint (``failmem eval RUN_DIR``, ``failmem
video``), by :func:`failmem.eval.policy.evaluate_policy`, which the training loop calls too; the diagnostics
start from :func:`failmem.train.trainer_from_run`.
"""

from __future__ import annotations

from pathlib import Path

from failmem.algos.agents import agent_spec, policy_for, resolve_device
from failmem.config import eval_context, from_dict, train_context
from failmem.envs.base import val_tasks_of
from failmem.envs.registry import make_env
from failmem.errors import ConfigError
from failmem.eval.policy import evaluate_policy
from failmem.runs import load_run_checkpoint, with_bf16

#: ``--split`` of eval and video: the held-out tasks, the training tasks, or the validation tasks.
SPLITS = ("test", "train", "val")


def load_run(run_dir: Path, device: str = "auto", bf16: str = "saved"):
    """A run's latest checkpoint, ready to act: (config, network on the device, a 1-slot env, the
    checkpoint's state, its path); ``bf16`` as :func:`with_bf16`. ConfigError for a directory without a
    checkpoint."""
    path, state = load_run_checkpoint(run_dir)
    dev = resolve_device(device)
    cfg = with_bf16(from_dict(state["config"]), bf16, dev)
    env = make_env(cfg.env_config, 1)
    net = policy_for(cfg, agent_spec(cfg.agent), env, train_context(cfg)).to(dev)
    net.load_state_dict(state["model"])
    return cfg, net, env, state, path


def evaluate_checkpoint(
    run_dir: Path,
    tasks: int | None,
    episodes: int,
    context: str | None,
    device: str,
    seed: int = 0,
    greedy: bool = True,
    split: str = "test",
    offset: int = 0,
    tracer=None,
    bf16: str = "saved",
) -> dict:
    """``failmem eval RUN_DIR``: the protocol on the run's latest checkpoint, on ``tasks`` tasks of the
    split from its ``offset``-th on (None: all of them; ``tracer``: see :func:`evaluate_policy`; ``bf16``: see
    :func:`with_bf16`)."""
    cfg, net, env, state, path = load_run(run_dir, device, bf16)
    ctx = context or eval_context(cfg)
    if ctx not in ("episode", "trial"):
        raise ConfigError(f"--context must be one of episode, trial (got {ctx!r})")
    if split not in SPLITS:
        raise ConfigError(f"--split must be one of {', '.join(SPLITS)} (got {split!r})")
    pool = {"test": env.test_tasks, "train": env.train_tasks, "val": val_tasks_of(env)}[split]
    if not len(pool):
        raise ConfigError(f"--split {split}: --env {cfg.env} has no {split} tasks")
    if not 0 <= offset < len(pool):
        raise ConfigError(f"--offset must be between 0 and {len(pool) - 1}, within the {split} split (got {offset})")
    pool = pool[offset:]
    tasks = len(pool) if tasks is None else tasks
    if not 1 <= tasks <= len(pool):
        raise ConfigError(
            f"--tasks must be between 1 and {len(pool)}, the {split} split's tasks from --offset {offset} on "
            f"(got {tasks})"
        )
    summary = evaluate_policy(cfg, net, tasks, episodes, ctx, pool, greedy=greedy, seed=seed, tracer=tracer)
    summary.update(
        agent=cfg.agent,
        env=cfg.env,
        env_steps=state["env_steps"],
        context=ctx,
        greedy=greedy,
        split=split,
        checkpoint=str(path),
    )
    return summary
