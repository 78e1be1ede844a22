"""Environments by name, so that configs and the command line can name them."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from failmem.envs.base import TaskEnv, check_task_env
from failmem.envs.gridworld import GridworldBatch, GridworldConfig
from failmem.errors import ConfigError


@dataclass
class EnvConfig:
    """Which environment, and the settings of each built-in one."""

    name: str = "gridworld"
    """Environment name: gridworld, or one registered with register_env."""
    gridworld: GridworldConfig = field(default_factory=GridworldConfig)
    """Settings of the 2D gridworld."""


def _gridworld(cfg: EnvConfig, num_envs: int) -> TaskEnv:
    return GridworldBatch(cfg.gridworld, num_envs)


#: name -> factory(EnvConfig, num_envs) -> TaskEnv
ENVS: dict[str, Callable[[EnvConfig, int], TaskEnv]] = {"gridworld": _gridworld}


def register_env(name: str, factory: Callable[[EnvConfig, int], TaskEnv]) -> None:
    """Make ``factory`` available as ``--env NAME`` in ``failmem train`` and ``failmem eval``."""
    ENVS[name] = factory


def check_env_name(name: str) -> None:
    if name not in ENVS:
        raise ConfigError(f"--env must be one of {', '.join(sorted(ENVS))} (got {name!r})")


def make_env(cfg: EnvConfig, num_envs: int) -> TaskEnv:
    """Build ``num_envs`` batched copies of the environment ``cfg.name``."""
    check_env_name(cfg.name)
    env = ENVS[cfg.name](cfg, num_envs)
    check_task_env(env)
    return env
