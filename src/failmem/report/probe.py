"""The failure probe: does the agent read *which* object its stored failure ended on? (any env with a teacher)

For each held-out task and each of its traps k, the agent starts a first episode with a bank that holds
exactly one failed episode: a walk from the task's start onto trap k (its last L steps, the last one the
move onto k and its -1), as the agent's own failure would be stored. The same tasks are also run with an
empty bank. An agent that reads its bank ends the first episode on k far less often than 1/3 (it avoids the
trap it is shown) and finds the goal more often than with an empty bank; an agent that only needs *some*
bank (the bank ablation's "shuffled ~ own") ends on k about as often as it ends on any block.

The walks are the env's own episodes, acted by its teacher (:class:`failmem.envs.base.Teacher`) told that
every object but k is a trap: on the gridworld a shortest walk onto k, in the 3D room the scripted oracle's
walk to box k, on the arm its reach. The agent sees them only as stored frames, actions and rewards, exactly
like its own failures. A walk that ends elsewhere (the room's walk brushes another box in about 2% of
rooms) or runs past the episode's step limit is left out, and counted (``walks_missed``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from failmem.memory.bank import MemoryBank, MemoryRead
from failmem.trials import Outcome, run_trials


def task_goals(env, tasks: np.ndarray) -> np.ndarray:
    """int64 [len(tasks)]: each task's goal object, from the env's reset info (ConfigError if it has none)."""
    from failmem.trials import task_goal

    b, goals = env.num_envs, []
    for start in range(0, len(tasks), b):
        chunk = np.asarray(tasks[start : start + b], np.int64)
        _, info = env.reset(np.resize(chunk, b))
        goal = task_goal(info)
        if goal is None:
            from failmem.errors import ConfigError

            raise ConfigError("the failure probe needs each task's goal: the env reports none (info 'goal' at reset)")
        goals.append(goal[: len(chunk)])
    return np.concatenate(goals) if goals else np.zeros(0, np.int64)


def teacher_walks(env, tasks: np.ndarray, steps: int) -> tuple[dict, np.ndarray]:
    """Every task's walk onto each of its traps, acted by the env's teacher (told that every other object
    is a trap), in chunks of ``env.num_envs``.

    Returns ({(task, k): (states [n, *state_shape], actions int64 [n], rewards float32 [n])} for the walks
    whose episode ended on k within ``steps`` steps, goal int64 [len(tasks)] from the env's reset info)."""
    from failmem.eval.scripted import TeacherAgent

    x, b = env.num_objects, env.num_envs
    goal = dict(zip((int(t) for t in tasks), task_goals(env, np.asarray(tasks)).tolist()))
    pairs = [(int(t), k) for t in tasks for k in range(x) if k != goal[int(t)]]
    walks = {}
    for start in range(0, len(pairs), b):
        chunk = pairs[start : start + b]
        pad = chunk + [chunk[-1]] * (b - len(chunk))
        targets = np.array([k for _, k in pad])
        told = np.where(np.arange(x) == targets[:, None], 0, 1)  # every object but k shown a trap
        agent = TeacherAgent(env, b, told=told)
        batch = run_trials(env, agent, np.array([t for t, _ in pad]), steps, [], max_episodes=1)
        for bslot, first, last, outcome in batch.episodes():
            if bslot >= len(chunk):
                continue
            t, k = chunk[bslot]
            if outcome == Outcome.TRAP and int(batch.hit[last, bslot]) == k:
                span = slice(first, last + 1)
                walks[(t, k)] = (batch.states[span, bslot], batch.actions[span, bslot], batch.rewards[span, bslot])
    return walks, np.array([goal[int(t)] for t in tasks], np.int64)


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
    env,
    make_agent: Callable[[int], object],
    make_bank: Callable[[], list[MemoryBank]],
    tasks: np.ndarray,
    steps: int,
) -> dict:
    """Run the probe on ``tasks`` (held-out ids) in chunks of ``env.num_envs`` trials.

    Args:
        env: a TaskEnv with a teacher whose task splits hold ``tasks``.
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
    one that does not: near 1, since the greedy walk is the same). ``walks_missed``: the (task, trap) pairs
    left out because the teacher's walk onto the trap ended elsewhere (with ``all``, a task is left out if
    any of its walks is)."""
    x, b = env.num_objects, env.num_envs
    walks, goals = teacher_walks(env, np.asarray(tasks), steps)
    goal_of = dict(zip((int(t) for t in tasks), goals))
    traps = {int(t): [k for k in range(x) if k != goal_of[int(t)]] for t in tasks}
    pairs = [(t, k) for t in traps for k in traps[t] if all((t, j) in walks for j in traps[t])]
    missed = sum(len(v) for v in traps.values()) - len(pairs)
    trap = np.array([k for _, k in pairs])  # the shown trap of each pair, in every condition
    goal = np.array([goal_of[t] for t, _ in pairs])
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
                    stored = [j for j in traps[t] if j != k] + [k]
                for j in stored:
                    states, actions, rewards = walks[(t, j)]
                    for bank in banks:
                        bank.add(t, states, actions, rewards, success=False, hit=j)  # failure banks only
                reads.append([bank.read(np.array([t]), env.render_states) for bank in banks])
            memory = [concat_reads([r[i] for r in reads]) for i in range(len(reads[0]))]
            batch = run_trials(env, make_agent(b), ids, steps, memory)
            ends.append(first_episode_ends(batch)[: len(chunk)])
        ends_by[condition] = np.concatenate(ends) if ends else np.zeros(0, np.int64)
        out[condition] = _shares(ends_by[condition], trap, goal)
    own = ends_by["empty"] == trap
    out["shown_own"] = _shares(ends_by["shown"][own], trap[own], goal[own])
    out["walks_missed"] = missed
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


def probe_run(run_dir, tasks: int | None = None, bf16: str = "saved", device: str = "auto") -> dict:
    """``failmem probe RUN_DIR``: the probe with a run's latest weights (or a checkpoint file's), frozen,
    greedy, on its first ``tasks`` held-out tasks (None: all of them), on ``device`` (auto, cpu or cuda;
    ``bf16``: see :func:`failmem.runs.with_bf16`). ConfigError for a run on an env without a
    teacher."""
    import torch

    from failmem.algos.agents import NetAgent, banks_for
    from failmem.envs.base import has_teacher
    from failmem.errors import ConfigError
    from failmem.train import trainer_from_run

    trainer = trainer_from_run(run_dir, bf16, device)
    cfg = trainer.cfg
    if not has_teacher(trainer.env):
        raise ConfigError(
            f"the failure probe walks onto each trap by the env's teacher (untried_moves); --env {cfg.env} "
            "offers none (GymTaskAdapter(..., teacher=fn))"
        )
    pool = np.asarray(trainer.env.test_tasks)
    tasks = len(pool) if tasks is None else tasks
    if not 1 <= tasks <= len(pool):
        raise ConfigError(f"--tasks must be between 1 and {len(pool)}, the run's held-out tasks (got {tasks})")
    trainer.net.eval()
    gen = torch.Generator().manual_seed(0)
    steps = int(trainer.env.max_episode_steps)
    result = failure_probe(
        trainer.env,
        lambda n: NetAgent(trainer.net, n, steps, gen, deterministic=True),
        lambda: banks_for(cfg, trainer.spec, trainer.env),
        pool[:tasks],
        steps,
    )
    return {"run": str(run_dir), "agent": cfg.agent, "env_steps": trainer.env_steps, **result}
