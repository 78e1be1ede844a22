"""Environments by name, so that configs and the command line can name them.

The built-in envs are the lines that register their module's ``SPEC`` (:class:`failmem.envs.base.EnvSpec`)
below: an env's settings, its sizes under each preset, its teacher and its oracle live in its own module,
and the core reaches them only through :data:`BUILTIN`. ``TrainConfig`` and :data:`EnvConfig` get one block
of settings per built-in env (``--gridworld.size``); a user's env is a factory found by
``--env package.module:factory`` or an entry point (docs/tasks.md) and has no block.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from functools import partial
from typing import Any

from failmem.envs import gridworld, miniworld_boxes, ur5_reacher
from failmem.envs.base import EnvSpec, TaskEnv, check_task_env
from failmem.errors import ConfigError

#: name -> spec of each built-in env, in the order of the lines that register them.
BUILTIN: dict[str, EnvSpec] = {}
#: name -> factory(EnvConfig, num_envs) -> TaskEnv: the built-in envs, those registered in this process and
#: those loaded by name.
ENVS: dict[str, Callable[[Any, int], TaskEnv]] = {}

_ENV_CONFIG_DOC = """Which environment, and the settings of each built-in one (a block per :data:`BUILTIN` spec,
named by it: ``cfg.gridworld``), at each env's class defaults. Fields: ``name`` (gridworld, miniworld,
reacher, ``package.module:factory`` or an entry point of the ``failmem.envs`` group), one block per built-in
env, and ``workers`` (subprocesses that step an env whose spec allows it; 0 steps it in this process)."""


def settings_fields(preset: str | None = None) -> list[tuple[str, type, Any]]:
    """One dataclass field per built-in env: its settings, at the class's defaults or at ``preset``'s."""

    def default(spec: EnvSpec):
        return dataclasses.field(default_factory=partial(spec.settings_at, preset) if preset else spec.settings)

    return [(spec.name, spec.settings, default(spec)) for spec in BUILTIN.values()]


def settings_class(name: str, preset: str | None = None, doc: str = "Each built-in env's settings.") -> type:
    """A dataclass of one block of settings per built-in env (:func:`settings_fields`), named ``name``."""
    return dataclasses.make_dataclass(name, settings_fields(preset), namespace={"__doc__": doc, "__module__": __name__})


def env_config(name: str, workers: int = 0, settings: Any = None):
    """An :data:`EnvConfig` for ``--env name``, with the built-in envs' blocks that ``settings`` holds (a
    TrainConfig, an EnvSettings; None: each env's class defaults)."""
    blocks = {n: getattr(settings, n) for n in BUILTIN if hasattr(settings, n)} if settings is not None else {}
    return EnvConfig(name=name, workers=workers, **blocks)


def _make_builtin(spec: EnvSpec, cfg: Any, num_envs: int) -> TaskEnv:
    """The built-in env ``spec`` at ``cfg``'s settings for it: in this process, or over ``cfg.workers``
    subprocesses where the spec allows it."""
    settings = getattr(cfg, spec.name)
    settings.validate()
    if cfg.workers < 0:
        raise ConfigError(f"--env-workers must be zero or positive (got {cfg.workers})")
    if cfg.workers and spec.subprocesses:
        from failmem.envs.subproc import SubprocTaskEnv

        return SubprocTaskEnv(partial(spec.make, settings), num_envs, cfg.workers)
    return spec.make(settings, num_envs)


def register_builtin(spec: EnvSpec) -> None:
    """List ``spec`` as a built-in env: ``--env NAME``, and a ``--NAME.*`` block of settings in every
    :data:`EnvConfig` and ``TrainConfig`` defined after it (so before :mod:`failmem.config` is imported, as
    the lines below are)."""
    global EnvConfig, EnvSettings
    BUILTIN[spec.name] = spec
    ENVS[spec.name] = partial(_make_builtin, spec)
    EnvSettings = settings_class("EnvSettings")
    fields = [("name", str, dataclasses.field(default="gridworld")), ("workers", int, 0)]
    EnvConfig = dataclasses.make_dataclass(
        "EnvConfig", fields, bases=(EnvSettings,), namespace={"__doc__": _ENV_CONFIG_DOC, "__module__": __name__}
    )


#: The env settings that make_env and the factories take (a dataclass made by register_builtin).
EnvConfig: type
#: Only the built-in envs' blocks of settings, at their classes' defaults (``failmem eval``'s for scripted agents).
EnvSettings: type
register_builtin(gridworld.SPEC)
register_builtin(miniworld_boxes.SPEC)
register_builtin(ur5_reacher.SPEC)


def builtin(name: str) -> EnvSpec | None:
    """The spec of the built-in env ``name`` (None for a user's env)."""
    return BUILTIN.get(name)


ENTRY_POINT_GROUP = "failmem.envs"
"""Packages declare envs for the ``failmem`` command under this entry-point group (pyproject.toml:
``[project.entry-points."failmem.envs"] mine = "my_package.tasks:make_my_tasks"``)."""


def register_env(name: str, factory: Callable[[Any, int], TaskEnv]) -> None:
    """Make ``factory`` available as ``--env NAME`` to code in this process (the ``failmem`` command finds
    envs by ``--env package.module:factory`` or through the ``failmem.envs`` entry-point group)."""
    ENVS[name] = factory


def _load(name: str, target: str, origin: str) -> Callable[[Any, int], TaskEnv]:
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


def resolve_env(name: str) -> Callable[[Any, int], TaskEnv] | None:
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
        known = sorted({n for n in ENVS if ":" not in n} | set(_entry_points()))  # not the module paths loaded
        raise ConfigError(f"--env must be one of {', '.join(known)} or package.module:factory (got {name!r})")


def make_env(cfg: Any, num_envs: int) -> TaskEnv:
    """Build ``num_envs`` batched copies of the environment ``cfg.name``."""
    check_env_name(cfg.name)
    env = resolve_env(cfg.name)(cfg, num_envs)
    check_task_env(env)
    return env


def episode_limit(name: str, settings: Any = None) -> int | None:
    """The step limit of an episode of ``--env name`` (``max_episode_steps``): a built-in env's from its
    block of ``settings`` (a TrainConfig; None: its class defaults) where the block has it, else from one
    copy of the env (:func:`user_env_facts` for a user's env). None where the env cannot be built
    (:func:`check_env_name` and the env's own checks say why at validation)."""
    spec = builtin(name)
    if spec is None:
        facts = user_env_facts(name)
        return facts and facts["max_episode_steps"]
    block = getattr(settings, name, None) or spec.settings()
    if hasattr(block, "max_episode_steps"):
        return int(block.max_episode_steps)
    facts = _facts(env_config(name, 0, settings))
    return facts and facts["max_episode_steps"]


@functools.cache
def user_env_facts(name: str) -> dict | None:
    """What the config layer asks of a user's env, from one copy built and closed once per name: its
    episode step limit (``max_episode_steps``) and whether it offers a teacher (``teacher``,
    :func:`failmem.envs.base.has_teacher`). None where it cannot be built."""
    return _facts(EnvConfig(name=name))


def _facts(cfg: Any) -> dict | None:
    from failmem.envs.base import has_teacher

    try:
        env = make_env(cfg, 1)
    except (ConfigError, TypeError, ValueError):
        return None
    try:
        return {"max_episode_steps": int(env.max_episode_steps), "teacher": has_teacher(env)}
    finally:
        if hasattr(env, "close"):
            env.close()
