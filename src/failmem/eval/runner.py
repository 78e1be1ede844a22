"""Evaluating scripted agents and trained runs with the protocol."""

from __future__ import annotations

from failmem.envs import registry
from failmem.envs.base import has_teacher
from failmem.envs.registry import BUILTIN, builtin, check_env_name, make_env
from failmem.errors import ConfigError
from failmem.eval.protocol import EvalConfig, evaluate
from failmem.eval.scripted import RandomAgent, TeacherAgent
from failmem.memory.bank import MemoryBank

#: Memory bank of the scripted oracle in the protocol: the paper's N = 8 failures of L = 6 steps.
ORACLE_BANK = {"capacity": 8, "length": 6}


def evaluate_scripted(
    agent: str,
    env: str,
    tasks: int,
    episodes: int,
    seed: int = 0,
    context: str = "episode",
    workers: int = 0,
    settings=None,
) -> dict:
    """The protocol's summary for the ``oracle``, ``teacher`` or ``random`` agent on ``env``, at its settings in
    ``settings`` (a ``registry.EnvSettings``; default: each env's class defaults)."""
    check_env_name(env)
    spec = builtin(env)
    vectorised = spec is not None and not spec.subprocesses  # a Python-stepped env: ~15 MB and a GL context a copy
    env_cfg = registry.env_config(env, workers, settings)
    return evaluate_scripted_cfg(agent, env_cfg, tasks, episodes, seed, context, 500 if vectorised else 50)


def evaluate_scripted_cfg(
    agent: str,
    env_cfg,
    tasks: int,
    episodes: int,
    seed: int = 0,
    context: str = "episode",
    batch: int = 500,
) -> dict:
    """The protocol's summary for a scripted agent on the environment ``env_cfg`` (an ``EnvConfig``)."""
    env = env_cfg.name
    probe = make_env(env_cfg, 1)
    if agent == "oracle":
        spec = builtin(env)
        if spec is None or spec.oracle is None:
            with_oracle = ", ".join(n for n, s in BUILTIN.items() if s.oracle is not None)
            raise ConfigError(
                f"--agent oracle supports --env {with_oracle} (got {env!r}; "
                "--agent teacher acts by the teacher of any env that offers one)"
            )
        settings = getattr(env_cfg, env)

        def make(n):
            return spec.oracle(settings, n)
    elif agent == "teacher":
        if not has_teacher(probe):
            raise ConfigError(f"--agent teacher needs an env that offers a teacher (untried_moves); {env} does not")

        def make(n):
            return TeacherAgent(probe, n, seed)
    else:

        def make(n):
            return RandomAgent(n, probe.single_action_space.n, seed)

    def env_factory(n):
        return make_env(env_cfg, n)  # gridworld task splits are generated once per process and shared

    cfg = EvalConfig(tasks=tasks, episodes=episodes, context=context, batch=batch)
    result = evaluate(env_factory, make, cfg, lambda: [MemoryBank.for_env(probe, **ORACLE_BANK)], probe.test_tasks)
    summary = result.summary()
    summary.update(agent=agent, env=env, context=context, seed=seed)
    return summary
