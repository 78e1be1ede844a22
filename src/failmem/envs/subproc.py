"""Run a TaskEnv's envs in worker processes: several envs per worker, observations in shared memory.

Envs that cost milliseconds per step in Python (MiniWorld, PyBullet) are stepped in ``workers`` processes
started with ``spawn`` (OpenGL and PyBullet contexts do not survive a fork). Each worker holds a
:class:`failmem.envs.adapter.GymTaskAdapter` over its share of the slots and writes its observations into
one shared uint8 array [B, H, W, C]; actions, rewards and the small info arrays travel through pipes. The
result behaves exactly like the in-process adapter (tested), so the trial engine does not know the
difference. ``render_states`` (the memory bank's reads) is split across the workers too.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
from collections.abc import Callable
from multiprocessing import shared_memory

import numpy as np


def _worker(make_adapter, lo: int, hi: int, shm_name: str, shape, conn) -> None:
    # Ctrl-C reaches the whole process group: the trainer decides when to stop (after its iteration, with a
    # checkpoint: failmem.runs.StopRequests) and closes its workers; a worker ends when its pipe does
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    adapter = make_adapter(hi - lo)
    shm = shared_memory.SharedMemory(name=shm_name)
    try:
        obs_all = np.ndarray(shape, np.uint8, buffer=shm.buf)
        mine = obs_all[lo:hi]
        while True:
            try:
                cmd, *args = conn.recv()
            except (EOFError, ConnectionError, KeyboardInterrupt):  # the trainer is gone (killed): stop quietly
                break
            if cmd == "reset":
                obs, info = adapter.reset(*args)
                mine[:] = obs
                conn.send(_small(info))
            elif cmd == "step":
                obs, reward, term, trunc, info = adapter.step(args[0])
                mine[:] = obs
                conn.send((reward, term, trunc, _small(info)))
            elif cmd == "render":
                conn.send(adapter.render_states(*args))
            elif cmd == "close":
                break
    finally:
        if hasattr(adapter, "close"):
            adapter.close()
        shm.close()
        conn.close()


SPEC_KEYS = (
    "single_observation_space",
    "single_action_space",
    "state_space",
    "train_tasks",
    "test_tasks",
    "val_tasks",
    "num_objects",
    "max_episode_steps",
    "draws_frames",
)


def _small(info: dict) -> dict:
    return {k: np.array(v) for k, v in info.items()}


class SubprocTaskEnv:
    """``num_envs`` slots over ``workers`` processes; implements :class:`failmem.envs.base.TaskEnv`.

    Args:
        make_adapter: picklable ``n -> GymTaskAdapter`` (a module-level function or a functools.partial).
        num_envs: B.
        workers: processes (each gets a contiguous share of the slots).
    """

    def __init__(self, make_adapter: Callable, num_envs: int, workers: int):
        workers = max(1, min(workers, num_envs))
        ctx = mp.get_context("spawn")
        bounds = np.linspace(0, num_envs, workers + 1).round().astype(int)
        self.slices = [(int(lo), int(hi)) for lo, hi in zip(bounds[:-1], bounds[1:])]
        self.num_envs = num_envs
        self.conns, self.procs, self._shm = [], [], None
        # The spaces and task splits come from a one-env adapter in a short-lived process, so that this
        # process never opens a GL context or a physics server itself.
        parent, child = ctx.Pipe()
        probe = ctx.Process(target=_spec_worker, args=(make_adapter, child), daemon=True)
        probe.start()
        for key, value in parent.recv().items():
            setattr(self, key, value)
        probe.join()
        shape = (num_envs, *self.single_observation_space.shape)
        self._shm = shared_memory.SharedMemory(create=True, size=int(np.prod(shape)))
        self.obs = np.ndarray(shape, np.uint8, buffer=self._shm.buf)
        for lo, hi in self.slices:
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(make_adapter, lo, hi, self._shm.name, shape, child), daemon=True)
            proc.start()
            self.conns.append(parent)
            self.procs.append(proc)

    def _gather(self, infos: list[dict]) -> dict:
        return {k: np.concatenate([i[k] for i in infos]) for k in infos[0]}

    def reset(self, task_ids: np.ndarray, mask: np.ndarray | None = None):
        task_ids = np.broadcast_to(np.asarray(task_ids, np.int64), (self.num_envs,))
        for conn, (lo, hi) in zip(self.conns, self.slices):
            conn.send(("reset", task_ids[lo:hi], None if mask is None else np.asarray(mask)[lo:hi]))
        return self.obs, self._gather([conn.recv() for conn in self.conns])

    def step(self, actions: np.ndarray):
        actions = np.asarray(actions)
        for conn, (lo, hi) in zip(self.conns, self.slices):
            conn.send(("step", actions[lo:hi]))
        parts = [conn.recv() for conn in self.conns]
        reward, term, trunc = (np.concatenate([p[i] for p in parts]) for i in range(3))
        return self.obs, reward, term, trunc, self._gather([p[3] for p in parts])

    def render_states(self, task_ids: np.ndarray, states: np.ndarray) -> np.ndarray:
        task_ids, states = np.asarray(task_ids), np.asarray(states)
        if len(task_ids) == 0:
            return np.zeros((0, *self.single_observation_space.shape), np.uint8)
        chunks = np.array_split(np.arange(len(task_ids)), len(self.conns))
        used = [(conn, idx) for conn, idx in zip(self.conns, chunks) if len(idx)]
        for conn, idx in used:
            conn.send(("render", task_ids[idx], states[idx]))
        return np.concatenate([conn.recv() for conn, _ in used])

    def close(self) -> None:
        for conn in self.conns:
            try:
                conn.send(("close",))
            except (BrokenPipeError, OSError):
                pass
        for p in self.procs:
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()
        self.conns, self.procs = [], []
        if self._shm is not None:
            self._shm.close()
            self._shm.unlink()
            self._shm = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


def _spec_worker(make_adapter, conn) -> None:
    adapter = make_adapter(1)
    spec = {key: getattr(adapter, key) for key in SPEC_KEYS}
    if callable(getattr(adapter, "untried_moves", None)):  # pure geometry: the parent process calls it
        spec["untried_moves"] = adapter.untried_moves
    conn.send(spec)
    if hasattr(adapter, "close"):
        adapter.close()
    conn.close()
