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
    """Environment name: gridworld, miniworld, reacher, ``package.module:factory``, or an entry point of the
    ``failmem.envs`` group."""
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


ENTRY_POINT_GROUP = "failmem.envs"
"""Packages declare envs for the ``failmem`` command under this entry-point group (pyproject.toml:
``[project.entry-points."failmem.envs"] mine = "my_package.tasks:make_my_tasks"``)."""


def register_env(name: str, factory: Callable[[EnvConfig, int], TaskEnv]) -> None:
    """Make ``factory`` available as ``--env NAME`` to code in this process (the ``failmem`` command finds
    envs by ``--env package.module:factory`` or through the ``failmem.envs`` entry-point group)."""
    ENVS[name] = factory


def _load(name: str, target: str, origin: str) -> Callable[[EnvConfig, int], TaskEnv]:
    import importlib

    module_name, _, attr = target.partition(":")
    try:
        factory = getattr(importlib.import_module(module_name), attr)
    except Exception as err:  # an import error of the user's code, a missing name: one line
        raise ConfigError(f"--env {name}: cannot load {target} ({origin}): {type(err).__name__}: {err}") from None
    if not callable(factory):
        raise ConfigError(f"--env {name}: {target} is not a factory(EnvConfig, num_envs) -> TaskEnv")
    return factory


def _entry_points() -> dict:
    from importlib.metadata import entry_points

    return {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}


def resolve_env(name: str) -> Callable[[EnvConfig, int], TaskEnv] | None:
    """The factory of ``--env name``: a built-in or registered env, ``package.module:factory``, or an entry
    point of the ``failmem.envs`` group; None if there is none."""
    if name in ENVS:
        return ENVS[name]
    if ":" in name:
        module_name, _, attr = name.partition(":")
        if not module_name or not attr:
            raise ConfigError(f"--env {name}: write a factory as package.module:function")
        ENVS[name] = _load(name, name, "a module path")
        return ENVS[name]
    plugins = _entry_points()
    if name in plugins:
        ENVS[name] = _load(name, plugins[name], f"entry point of {ENTRY_POINT_GROUP}")
        return ENVS[name]
    return None


def check_env_name(name: str) -> None:
    if resolve_env(name) is None:
        known = sorted(set(ENVS) | set(_entry_points()))
        raise ConfigError(f"--env must be one of {', '.join(known)} or package.module:factory (got {name!r})")


def make_env(cfg: EnvConfig, num_envs: int) -> TaskEnv:
    """Build ``num_envs`` batched copies of the environment ``cfg.name``."""
    check_env_name(cfg.name)
    env = resolve_env(cfg.name)(cfg, num_envs)
    check_task_env(env)
    return env
