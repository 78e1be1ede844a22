"""Tasks and batched environments.

Importing ``failmem`` registers ``failmem/Gridworld-v0``, ``failmem/MiniWorldBoxes-v0`` and
``failmem/URReacher-v0`` with gymnasium (the last two import miniworld / pybullet only when made).
"""

from failmem import register_gym_envs
from failmem.envs.base import TaskEnv, check_task_env
from failmem.envs.registry import ENVS, make_env

register_gym_envs()

__all__ = ["ENVS", "TaskEnv", "check_task_env", "make_env"]
