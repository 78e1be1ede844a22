"""Environments by name, so that configs and the command line can name them."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from failmem.envs.base import TaskEnv, check_task_env
from failmem.envs.gridworld import GridworldBatch, GridworldConfig
from failmem.envs.miniworld_boxes import MiniWorldConfig
from failmem.envs.ur5_reacher import ReacherConfig
from failmem.errors import ConfigError


@dataclass
class EnvConfig:
    """Which environment, and the settings of each built-in one."""

    name: str = "gridworld"
    """Environment name: gridworld, or one registered with register_env."""
    gridworld: GridworldConfig = field(default_factory=GridworldConfig)
    """Settings of the 2D gridworld."""
    miniworld: MiniWorldConfig = field(default_factory=MiniWorldConfig)
    """Settings of the 3D MiniWorld room."""
    reacher: ReacherConfig = field(default_factory=ReacherConfig)
    """Settings of the UR5 reacher."""
    workers: int = 0
    """Subprocesses that step the envs (MiniWorld, reacher); 0 steps them in this process."""


def _gridworld(cfg: EnvConfig, num_envs: int) -> TaskEnv:
    return GridworldBatch(cfg.gridworld, num_envs)


def _python_env(make_adapter, settings, cfg: EnvConfig, num_envs: int) -> TaskEnv:
    """An env of Python gym envs: in this process, or over ``cfg.workers`` subprocesses."""
    from functools import partial

    settings.validate()
    if cfg.workers < 0:
        raise ConfigError(f"--env-workers must be zero or positive (got {cfg.workers})")
    if cfg.workers:
        from failmem.envs.subproc import SubprocTaskEnv

        return SubprocTaskEnv(partial(make_adapter, settings), num_envs, cfg.workers)
    return make_adapter(settings, num_envs)


def _miniworld(cfg: EnvConfig, num_envs: int) -> TaskEnv:
    from failmem.envs import miniworld_boxes

    return _python_env(miniworld_boxes.make_adapter, cfg.miniworld, cfg, num_envs)


def _reacher(cfg: EnvConfig, num_envs: int) -> TaskEnv:
    from failmem.envs import ur5_reacher

    return _python_env(ur5_reacher.make_adapter, cfg.reacher, cfg, num_envs)


#: name -> factory(EnvConfig, num_envs) -> TaskEnv
ENVS: dict[str, Callable[[EnvConfig, int], TaskEnv]] = {
    "gridworld": _gridworld,
    "miniworld": _miniworld,
    "reacher": _reacher,
}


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
