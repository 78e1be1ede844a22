"""failmem: meta-RL agents that learn to recover from their own failures using a per-task memory bank.

Importing the package registers its environments with gymnasium (``failmem/Gridworld-v0``,
``failmem/MiniWorldBoxes-v0``, ``failmem/URReacher-v0``), as miniworld and ale_py do: the entry points are
strings, so nothing heavy is imported until an env is made.
"""

__version__ = "0.1.0"

GYM_IDS = {
    "failmem/Gridworld-v0": "failmem.envs.gridworld:GridworldEnv",
    "failmem/MiniWorldBoxes-v0": "failmem.envs.miniworld_boxes:MiniWorldBoxesEnv",
    "failmem/URReacher-v0": "failmem.envs.ur5_reacher:URReacherEnv",
}


def register_gym_envs() -> None:
    """Register failmem's envs with gymnasium (idempotent)."""
    import gymnasium as gym

    for name, entry in GYM_IDS.items():
        if name not in gym.registry:
            gym.register(name, entry_point=entry)


register_gym_envs()
