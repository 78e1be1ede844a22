"""Evaluating trained runs: the protocol on a policy or on a run's latest checkpoint.

``failmem eval RUN_DIR`` and ``failmem video`` call :func:`evaluate_checkpoint`; the training loop calls
:func:`evaluate_policy` during and after training; the diagnostics start from
:func:`failmem.algos.train.trainer_from_run`.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from failmem.algos.agents import NetAgent, agent_spec, banks_for, policy_for, resolve_device
from failmem.algos.finetune import FinetuneAgent
from failmem.config import TrainConfig, eval_context, from_dict, train_context
from failmem.envs.registry import make_env
from failmem.errors import ConfigError, check_choice
from failmem.eval.protocol import EvalConfig, evaluate
from failmem.models.policy import BF16_MODES
from failmem.runs import load_run_checkpoint

#: ``--bf16`` of eval, video and probe: how a trained run's convolutions compute here, as ``--device`` says
#: where: ``saved`` (the run's own ``--model.bf16``) or one of its modes for this evaluation only.
BF16_CHOICES = ("saved", *BF16_MODES)


def with_bf16(cfg: TrainConfig, bf16: str, device: torch.device) -> TrainConfig:
    """The checkpoint's config with ``--bf16`` applied; ConfigError for another value. Says on stderr when
    the run's own setting (``on``) would emulate bf16 on this CPU, about 10x slower than fp32
    (docs/performance.md), and how to compute in fp32 instead."""
    import sys

    from failmem.models.encoders import native_bf16
    from failmem.recovery import with_fields

    check_choice("--bf16", bf16, BF16_CHOICES)
    if bf16 != "saved":
        return with_fields(cfg, {"model.bf16": bf16})
    if cfg.model.bf16 == "on" and device.type == "cpu" and not native_bf16(device):
        print(
            "note: this run computes its convolutions in bf16 (--model.bf16 on), which this CPU emulates "
            "(about 10x slower than fp32); --bf16 auto computes them in fp32 here",
            file=sys.stderr,
        )
    return cfg


def evaluate_policy(
    cfg: TrainConfig,
    net,
    tasks: int,
    episodes: int,
    context: str,
    test_tasks: np.ndarray,
    batch: int | None = None,
    greedy: bool | None = None,
    seed: int = 0,
    tracer=None,
) -> dict:
    """The protocol on the first ``tasks`` held-out tasks: the policy's most probable actions when
    ``greedy`` (default: ``cfg.eval.greedy``), else actions sampled with a generator seeded by ``seed``.
    The summary's ``wall_s`` is the evaluation's wall time (the fine-tuning agents' per-task PPO included).
    A :class:`failmem.eval.trace.Tracer` records every step (its ``result`` is set to the EvalResult)."""
    start = time.perf_counter()
    greedy = cfg.eval.greedy if greedy is None else greedy
    spec = agent_spec(cfg.agent)
    ecfg = EvalConfig(tasks=tasks, episodes=episodes, context=context, batch=batch or cfg.eval.batch)
    probe = make_env(cfg.env_config, 1)
    max_len = episodes * probe.max_episode_steps if context == "trial" else probe.max_episode_steps

    generator = torch.Generator().manual_seed(seed)

    def make_agent(n):
        if spec.finetune:
            p = cfg.ppo
            agent = FinetuneAgent(
                net, n, max_len, cfg.finetune, p.gamma, p.gae_lambda, p.reward_scale, generator, deterministic=greedy
            )
        else:
            agent = NetAgent(net, n, max_len, generator=generator, deterministic=greedy)
        return agent if tracer is None else tracer.wrap(agent)

    was_training = net.training
    try:
        result = evaluate(
            lambda n: make_env(cfg.env_config, n),
            make_agent,
            ecfg,
            lambda: banks_for(cfg, spec, probe),
            test_tasks,
        )
    finally:
        net.train(was_training)
    if tracer is not None:
        tracer.result = result
    return result.summary() | {"wall_s": round(time.perf_counter() - start, 1)}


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
    if split not in ("test", "train"):
        raise ConfigError(f"--split must be one of test, train (got {split!r})")
    pool = env.test_tasks if split == "test" else env.train_tasks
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
