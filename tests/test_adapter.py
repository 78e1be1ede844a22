"""A user's gymnasium env through the adapter, the trial engine, the bank and the evaluation protocol."""

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from failmem.envs.adapter import GymTaskAdapter
from failmem.envs.base import check_task_env
from failmem.eval.protocol import EvalConfig, evaluate
from failmem.memory import MemoryBank
from failmem.trials import Outcome, run_trials, write_trials


class ThreeDoors(gym.Env):
    """Task t: door t % 3 is the goal. Action d opens door d and ends the episode; action 3 waits."""

    observation_space = spaces.Box(0, 255, (4, 4, 3), np.uint8)
    action_space = spaces.Discrete(4)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.goal, self.t = int(options["task"]) % 3, 0
        return np.full((4, 4, 3), self.t, np.uint8), {}

    def step(self, action):
        self.t += 1
        obs = np.full((4, 4, 3), self.t, np.uint8)
        if action == 3:
            return obs, 0.0, False, self.t >= 5, {"is_success": False, "hit": -1}
        win = action == self.goal
        return obs, 5.0 if win else -1.0, True, False, {"is_success": win, "hit": int(action)}


class TryDoorsInOrder:
    """Opens the lowest door not yet in its failure bank (the bank stores raw frames: read the actions)."""

    def __init__(self, n):
        self.tried = np.zeros((n, 3), bool)

    def _from(self, memory):
        read = memory[0]
        last = read.actions[-1]  # [b, N]
        tried = np.zeros((len(last), 3), bool)
        for b, row in enumerate(last):
            tried[b, row[read.slot_mask[b]]] = True
        return tried

    def start(self, task_ids, memory):
        self.tried = self._from(memory)

    def restart(self, mask, memory, keep_context):
        self.tried[mask] = self._from(memory)

    def act(self, obs, prev_action, prev_reward, episode_start, info):
        return self.tried.argmin(1), {}

    def observe(self, reward, done):
        pass


def make(n):
    return GymTaskAdapter(ThreeDoors, n, np.arange(30), np.arange(30, 60), num_objects=3, max_episode_steps=5)


def test_adapter_is_a_task_env_and_runs_trials():
    env = make(4)
    check_task_env(env)
    agent = TryDoorsInOrder(4)
    bank = MemoryBank.for_env(env, capacity=8, length=2)
    batch = run_trials(env, agent, np.array([0, 1, 2, 3]), num_steps=6, memory=[bank.read(np.arange(4))])
    assert batch.obs.shape == (6, 4, 4, 4, 3)
    # Task 0 has door 0 as goal: every episode is one step and succeeds.
    assert (batch.outcome[:5, 0] == Outcome.SUCCESS).all()
    write_trials(bank, batch)
    assert bank.count(0) == 0 and bank.count(1) == 6  # six one-step failures: no restart within a trial


def test_protocol_through_the_adapter_reaches_the_optimal_curve():
    bank_factory = lambda: [MemoryBank.for_env(make(1), capacity=8, length=2)]  # noqa: E731
    result = evaluate(make, TryDoorsInOrder, EvalConfig(tasks=30, episodes=4), bank_factory, np.arange(30, 60))
    s = result.summary()
    assert s["success_by_episode"] == [1 / 3, 2 / 3, 1.0, 1.0]
    assert s["error_modes"]["Success"] == 1.0


def test_a_worker_whose_trainer_is_gone_stops_quietly():
    """A trainer killed mid-run closes its pipes: its env workers stop and clean up, with no traceback."""
    import multiprocessing as mp
    from multiprocessing import shared_memory

    from failmem.envs.subproc import _worker

    closed = []

    class Adapter:
        def close(self):
            closed.append(True)

    shm = shared_memory.SharedMemory(create=True, size=12)
    try:
        ours, theirs = mp.Pipe()
        ours.close()  # the trainer is gone
        _worker(lambda n: Adapter(), 0, 1, shm.name, (1, 2, 2, 3), theirs)  # returns instead of raising EOFError
        assert closed == [True]
    finally:
        shm.close()
        shm.unlink()
