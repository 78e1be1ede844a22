"""The protocol on a policy network as a run trains it (:func:`evaluate_policy`): the training loop's
held-out evaluations and ``failmem eval``'s (:mod:`failmem.report.trained`)."""

from __future__ import annotations

import time

import numpy as np
import torch

from failmem.algos.agents import NetAgent, agent_spec, banks_for
from failmem.algos.finetune import FinetuneAgent
from failmem.envs.registry import make_env
from failmem.eval.protocol import EvalConfig, evaluate


def evaluate_policy(
    cfg,  # a failmem.config.TrainConfig
    net,
    tasks: int,
    episodes: int,
    context: str,
    pool: np.ndarray,
    batch: int | None = None,
    greedy: bool | None = None,
    seed: int = 0,
    tracer=None,
) -> dict:
    """The protocol on the first ``tasks`` tasks of ``pool`` (a split's ids: test, validation or train): the
    policy's most probable actions when ``greedy`` (default: ``cfg.eval.greedy``), else actions sampled with
    a generator seeded by ``seed``.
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
            pool,
        )
    finally:
        net.train(was_training)
    if tracer is not None:
        tracer.result = result
    return result.summary() | {"wall_s": round(time.perf_counter() - start, 1)}
