"""A user's task with no teacher, written from docs/tasks.md alone: a corridor with three doors.

The agent walks a corridor of 7 cells (it starts in the middle); three doors, one red, one green and one
blue, open off it at cells that vary by task, and one of them (the task's goal) gives +5, the others -1 and
end the episode too. Opening ends an episode (success or failure); 20 steps without opening are a timeout.
The observation is a 3 x 7 image: the doors' colours on the top row, the agent on the middle one. It reports
``is_success`` and ``hit`` (the door opened) and no goal, and offers no teacher: failmem trains it by the
rule for envs without one. The optimum opens the nearest door not yet shown to fail: 1/3, 2/3, 1, 1, 1 by
test episode.

    failmem train --env corridor:make --run-dir runs/corridor      # with tests/ on PYTHONPATH
"""

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from failmem.envs.adapter import GymTaskAdapter

CELLS, DOORS, START, MAX_STEPS = 7, 3, 3, 20
LEFT, RIGHT, OPEN = 0, 1, 2
COLOURS = np.array([[230, 25, 75], [60, 180, 75], [0, 130, 200]], np.uint8)
NUM_TRAIN, NUM_TEST, NUM_VAL = 2000, 200, 200


def layout(task: int) -> tuple[np.ndarray, int]:
    """A task's door cells (door i at cell ``doors[i]``) and its goal door, from the task id alone."""
    rng = np.random.default_rng([7, task])
    return rng.choice(CELLS, DOORS, replace=False), int(rng.integers(DOORS))


class Corridor(gym.Env):
    observation_space = spaces.Box(0, 255, (3, CELLS, 3), np.uint8)
    action_space = spaces.Discrete(3)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.doors, self.goal = layout(int(options["task"]))
        self.pos, self.t = START, 0
        return self._obs(), {}

    def _obs(self) -> np.ndarray:
        obs = np.full((3, CELLS, 3), 255, np.uint8)
        obs[0, self.doors] = COLOURS
        obs[1, self.pos] = 0
        return obs

    def step(self, action):
        self.t += 1
        if action == OPEN and self.pos in self.doors:
            door = int(np.flatnonzero(self.doors == self.pos)[0])
            win = door == self.goal
            return self._obs(), 5.0 if win else -1.0, True, False, {"is_success": win, "hit": door}
        if action != OPEN:
            self.pos = int(np.clip(self.pos + (1 if action == RIGHT else -1), 0, CELLS - 1))
        return self._obs(), 0.0, False, self.t >= MAX_STEPS, {"is_success": False, "hit": -1}


def make(cfg, num_envs: int) -> GymTaskAdapter:
    """failmem's factory(EnvConfig, num_envs): the corridor on its train, test and validation tasks."""
    return GymTaskAdapter(
        Corridor,
        num_envs,
        train_tasks=np.arange(NUM_TRAIN),
        test_tasks=np.arange(NUM_TRAIN, NUM_TRAIN + NUM_TEST),
        val_tasks=np.arange(NUM_TRAIN + NUM_TEST, NUM_TRAIN + NUM_TEST + NUM_VAL),
        num_objects=DOORS,
        max_episode_steps=MAX_STEPS,
    )


def optimal_curve(tasks: np.ndarray, episodes: int = 5) -> list[float]:
    """Success by episode of the optimum on ``tasks``: the nearest door not yet shown to fail, each episode."""
    wins = np.zeros(episodes)
    for task in tasks:
        doors, goal = layout(int(task))
        order = sorted(range(DOORS), key=lambda d: (abs(doors[d] - START), doors[d]))
        for k in range(episodes):
            wins[k] += goal in order[: k + 1]  # the goal found by episode k, and kept to from then on
    return (wins / len(tasks)).tolist()
