"""The failure probe: does the agent read *which* block its stored failure ended on? (gridworld)

For each held-out task and each of its traps k, the agent starts a first episode with a bank that holds
exactly one failed episode: a shortest walk from the start onto trap k (its last L steps, the last one the
move onto k and its -1), as the agent's own failure would be stored. The same tasks are also run with an
empty bank. An agent that reads its bank ends the first episode on k far less often than 1/3 (it avoids the
trap it is shown) and finds the goal more often than with an empty bank; an agent that only needs *some*
bank (the bank ablation's "shuffled ~ own") ends on k about as often as it ends on any block.

The walks are built from the privileged layout (the scripted oracle's distance fields); the agent sees
them only as stored frames, actions and rewards, exactly like its own failures.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from failmem.envs.gridworld import MOVES, GridworldBatch, distance_fields
from failmem.memory.bank import MemoryBank, MemoryRead
from failmem.trials import Outcome, run_trials


def walk_to(blocks: np.ndarray, start: np.ndarray, k: int, size: int) -> tuple[np.ndarray, np.ndarray]:
    """A shortest walk from ``start`` onto block k around the other blocks: (states int16 [n, 2], the cell
    before each move; actions int64 [n]). blocks int [X, 2]."""
    field = distance_fields(blocks[None].astype(np.int64), size)[0, k]
    pos, states, actions = np.asarray(start, np.int64), [], []
    while field[pos[0], pos[1]] > 0:
        nxt = np.clip(pos[None] + MOVES, 0, size - 1)
        a = int(field[nxt[:, 0], nxt[:, 1]].argmin())
        states.append(pos.copy())
        actions.append(a)
        pos = nxt[a]
    return np.array(states, np.int16).reshape(-1, 2), np.array(actions, np.int64)


def first_episode_ends(batch) -> np.ndarray:
    """int64 [B]: the object each trial's first episode ended on (-1: none, a timeout or still running)."""
    ended = batch.outcome != Outcome.NONE  # [T, B]
    first = ended.argmax(0)
    return np.where(ended.any(0), batch.hit[first, np.arange(batch.num_trials)], -1)


def concat_reads(reads: list[MemoryRead]) -> MemoryRead:
    """One snapshot of the tasks of several snapshots, in order (axis 1 of the step arrays)."""
    steps = {
        f: None if getattr(reads[0], f) is None else np.concatenate([getattr(r, f) for r in reads], 1)
        for f in MemoryRead.STEP_ARRAYS
    }
    hits = None if reads[0].hits is None else np.concatenate([r.hits for r in reads])
    return MemoryRead(**steps, slot_mask=np.concatenate([r.slot_mask for r in reads]), hits=hits)


def failure_probe(
    env: GridworldBatch,
    make_agent: Callable[[int], object],
    make_bank: Callable[[], list[MemoryBank]],
    tasks: np.ndarray,
    steps: int,
) -> dict:
    """Run the probe on ``tasks`` (held-out ids) in chunks of ``env.num_envs`` trials.

    Args:
        env: a gridworld batch (its task splits hold ``tasks``).
        make_agent: ``make_agent(num_envs)`` -> an Agent (weights frozen; greedy for the test-time rule).
        make_bank: fresh, empty banks as the agent reads them; the failure goes into each bank that admits
            failures (the success bank of Memory S&F stays empty).
        tasks: the held-out task ids.
        steps: steps of each trial (the first episode ends within the env's episode limit).

    Returns ``shown`` (first episodes that started with one failure on a trap k), ``all`` (a failure on
    every trap, the one on k stored last) and ``empty`` (the same tasks with an empty bank), each with the
    share of first episodes that ended on k (``on_shown``; for ``empty``, on the same trap k), on the goal
    (``on_goal``), on the other traps (``on_other``; for ``all``, the traps stored before k) and on nothing
    (``no_hit``), and the number of first episodes (``episodes``). ``shown_own`` is ``shown`` on the pairs
    (task, k) whose empty-bank episode ended on k: shown the failure its own first choice would make, as
    in its second test episode after a failed first (an agent that reads its bank: ``on_shown`` near 0;
    one that does not: near 1, since the greedy walk is the same)."""
    lay, size, x = env.tasks.layouts, env.cfg.size, env.cfg.num_blocks
    pairs = [(int(t), k) for t in tasks for k in range(x) if k != lay.goal[t]]
    trap = np.array([k for _, k in pairs])  # the shown trap of each pair, in every condition
    goal = lay.goal[[t for t, _ in pairs]]
    b = env.num_envs
    out, ends_by = {}, {}
    for condition in ("shown", "all", "empty"):
        ends = []
        for start in range(0, len(pairs), b):
            chunk = pairs[start : start + b]
            pad = chunk + [chunk[-1]] * (b - len(chunk))  # fill every slot; the padding is dropped
            ids = np.array([t for t, _ in pad])
            # One bank per slot: a task with two traps is two slots, each shown its own failure.
            reads = []
            for t, k in pad:
                banks = make_bank()
                stored = {"shown": [k], "empty": []}.get(condition)
                if stored is None:  # all: every trap, k last
                    stored = [j for j in range(x) if j not in (k, lay.goal[t])] + [k]
                for j in stored:
                    states, actions = walk_to(lay.blocks[t], lay.agent[t], j, size)
                    rewards = np.zeros(len(actions), np.float32)
                    rewards[-1] = -1.0
                    for bank in banks:
                        bank.add(t, states, actions, rewards, success=False, hit=j)  # failure banks only
                reads.append([bank.read(np.array([t]), env.render_states) for bank in banks])
            memory = [concat_reads([r[i] for r in reads]) for i in range(len(reads[0]))]
            batch = run_trials(env, make_agent(b), ids, steps, memory)
            ends.append(first_episode_ends(batch)[: len(chunk)])
        ends_by[condition] = np.concatenate(ends)
        out[condition] = _shares(ends_by[condition], trap, goal)
    own = ends_by["empty"] == trap
    out["shown_own"] = _shares(ends_by["shown"][own], trap[own], goal[own])
    return out


def _shares(end: np.ndarray, k: np.ndarray, goal: np.ndarray) -> dict:
    """How first episodes ended (``end``: the object, -1 none) against the shown trap k and the goal."""
    if len(end) == 0:
        return {"episodes": 0, "on_shown": None, "on_goal": None, "on_other": None, "no_hit": None}
    other = (end >= 0) & (end != k) & (end != goal)
    return {
        "episodes": int(len(end)),
        "on_shown": round(float(np.mean(end == k)), 4),
        "on_goal": round(float(np.mean(end == goal)), 4),
        "on_other": round(float(np.mean(other)), 4),
        "no_hit": round(float(np.mean(end < 0)), 4),
    }


def probe_run(run_dir, tasks: int | None = None) -> dict:
    """``failmem probe RUN_DIR``: the probe with a gridworld run's latest weights, frozen, greedy, on its first
    ``tasks`` held-out tasks (None: all of them). ConfigError for a run on another env."""
    import torch

    from failmem.algos.agents import NetAgent, make_banks
    from failmem.algos.train import trainer_from_run
    from failmem.errors import ConfigError

    trainer = trainer_from_run(run_dir)
    cfg = trainer.cfg
    if cfg.env != "gridworld":
        raise ConfigError(f"the failure probe walks gridworld layouts (the run is on {cfg.env})")
    pool = np.asarray(trainer.env.test_tasks)
    tasks = len(pool) if tasks is None else tasks
    if not 1 <= tasks <= len(pool):
        raise ConfigError(f"--tasks must be between 1 and {len(pool)}, the run's held-out tasks (got {tasks})")
    trainer.net.eval()
    gen = torch.Generator().manual_seed(0)
    steps = cfg.gridworld.max_episode_steps
    result = failure_probe(
        trainer.env,
        lambda n: NetAgent(trainer.net, n, steps, gen, deterministic=True),
        lambda: make_banks(trainer.spec, trainer.env, cfg.memory.capacity, cfg.memory.length),
        pool[:tasks],
        steps,
    )
    return {"run": str(run_dir), "agent": cfg.agent, "env_steps": trainer.env_steps, **result}
