"""Tasks and batched environments.

Importing this package registers ``failmem/Gridworld-v0``, ``failmem/MiniWorldBoxes-v0`` and
``failmem/URReacher-v0`` with gymnasium (the last two import miniworld / pybullet only when made).
"""

import gymnasium as gym

from failmem.envs.base import TaskEnv, check_task_env
from failmem.envs.registry import ENVS, make_env

for _name, _entry in (
    ("failmem/Gridworld-v0", "failmem.envs.gridworld:GridworldEnv"),
    ("failmem/MiniWorldBoxes-v0", "failmem.envs.miniworld_boxes:MiniWorldBoxesEnv"),
    ("failmem/URReacher-v0", "failmem.envs.ur5_reacher:URReacherEnv"),
):
    if _name not in gym.registry:
        gym.register(_name, entry_point=_entry)

__all__ = ["ENVS", "TaskEnv", "check_task_env", "make_env"]
