"""Tasks and batched environments.

Importing this package registers ``failmem/Gridworld-v0`` with gymnasium.
"""

import gymnasium as gym

from failmem.envs.base import TaskEnv, check_task_env
from failmem.envs.registry import ENVS, make_env

if "failmem/Gridworld-v0" not in gym.registry:
    gym.register("failmem/Gridworld-v0", entry_point="failmem.envs.gridworld:GridworldEnv")

__all__ = ["ENVS", "TaskEnv", "check_task_env", "make_env"]
