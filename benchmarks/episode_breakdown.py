"""Where a trained gridworld agent loses its later test episodes (issue 15's diagnostic).

    failmem eval RUN_DIR --tasks 500 --trace TRACE.npz        # the protocol, every step recorded
    python benchmarks/episode_breakdown.py RUN_DIR TRACE.npz [--out breakdown.json]

From the trace of the evaluation protocol (greedy actions, an empty bank at the start) and the privileged
layouts of the run's held-out tasks, it separates the two things an agent must do after a failure: know
which block is the goal, and walk there. Printed (and, with ``--out``, written as JSON):

- per test episode: the share that ends on the goal, on a trap and on nothing (a timeout), and how long
  the successful episodes are against the shortest walk to the goal; the timeouts split by their last 20
  actions: one action repeated (a move into a wall, which the gridworld does not execute: the view stays
  the same and so does the greedy action; with the mean probability the policy gives that move at the
  episode's last step), two alternating (back and forth), anything else; and of the episodes that follow
  a failure on a trap (no success yet), the share that ends on that same trap again (``same_trap_again``:
  the per-episode repetition that EndSame, which needs all K episodes on one trap, hides wherever an
  episode times out);
- success of the third episode grouped by what the first two left: the distinct traps failed on, the
  timeouts and whether a success came first (with greedy actions and a bank that only changes on failures,
  an episode after a success repeats it exactly);
- the first episode of each task that starts with *both* traps known (each failed on before, no success
  yet), where the answer is in the bank: its outcomes and, for runs trained with a goal head
  (``--ppo.goal-coef``), how often that head, read from the same trunk as the policy, names the goal at the
  episode's first step. A head that knows the goal while the episode still fails points at the walk, not
  at the reading of the bank;
- of the tasks whose first episode ended on a trap, the second episode's repeat grouped by how far that
  trap lies from the start (``repeat_by_trap_distance``), with the goal head's probability of that trap
  and the policy's least confident step in the episodes that repeat it and in those that turn away.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
from run_cli import emit, parse, run_parser

from failmem.envs.gridworld import distance_fields
from failmem.errors import ConfigError


def episode_rows(trace: dict) -> dict:
    """Per task and episode, int [n, K]: the index of its first step (-1: none) and its length, from the
    trace's ``valid``/``episode`` arrays."""
    valid, ep = trace["valid"], trace["episode"]
    n, k = trace["hit"].shape
    first = np.full((n, k), -1)
    length = np.zeros((n, k), np.int64)
    for j in range(k):
        here = valid & (ep == j)  # [S, n]
        length[:, j] = here.sum(0)
        first[:, j] = np.where(here.any(0), here.argmax(0), -1)
    return {"first": first, "length": length}


def timeout_kinds(trace: dict, rows: dict, tail: int = 20) -> np.ndarray:
    """Per task and episode, int [n, K]: how a timeout ended, from its last ``tail`` actions (``rows``: the
    episodes' first steps and lengths, :func:`episode_rows`): 1 the same action every step (a move into a
    wall: the gridworld does not execute it, so the view and the greedy action stay the same), 2 two actions
    alternating (back and forth), 3 anything else; 0 not a timeout."""
    action, hit = trace["action"], trace["hit"]
    kind = np.zeros(hit.shape, np.int64)
    for i, j in zip(*np.nonzero(hit < 0)):
        first, length = rows["first"][i, j], rows["length"][i, j]
        last = action[first : first + length, i][-tail:]
        if len(last) >= 3 and (last == last[0]).all():
            kind[i, j] = 1
        elif len(last) >= 3 and (last[2:] == last[:-2]).all():
            kind[i, j] = 2
        else:
            kind[i, j] = 3
    return kind


def breakdown(
    trace: dict, goal: np.ndarray, shortest: np.ndarray, traps: int, block_distance: np.ndarray | None = None
) -> dict:
    """The tables of the module docstring, from a trace (``failmem.eval.trace``), each traced task's goal
    index and shortest walk to it (in trace order) and the number of traps per task; ``block_distance``
    (int [n, X], optional): the walk from each task's start to each of its blocks, for the repeat by
    distance."""
    hit, success = trace["hit"], trace["success"].astype(bool)
    n, k = hit.shape
    rows = episode_rows(trace)
    kinds = timeout_kinds(trace, rows) if "action" in trace else None
    per_episode = []
    for j in range(k):
        s = success[:, j]
        if kinds is not None:
            wall = np.flatnonzero(kinds[:, j] == 1)
            last = rows["first"][wall, j] + rows["length"][wall, j] - 1  # each wall timeout's last step
            p_wall = trace["probs"][last, wall, trace["action"][last, wall]] if "probs" in trace else []
            stuck = {
                "no_hit_wall": round(float((kinds[:, j] == 1).mean()), 4),
                "no_hit_back_and_forth": round(float((kinds[:, j] == 2).mean()), 4),
                "no_hit_other": round(float((kinds[:, j] == 3).mean()), 4),
                "no_hit_wall_p_action": round(float(np.mean(p_wall)), 4) if len(p_wall) else None,
            }
        else:
            stuck = {}
        repeat = {}
        if j > 0:  # after a failure on a trap (no success before): the same trap again?
            after = (hit[:, j - 1] >= 0) & ~success[:, :j].any(1)
            again = after & (hit[:, j] == hit[:, j - 1])
            repeat = {
                "after_a_trap": int(after.sum()),
                "same_trap_again": round(float(again.sum() / after.sum()), 4) if after.any() else None,
            }
        per_episode.append(
            {
                "episode": j + 1,
                "success": round(float(s.mean()), 4),
                "trap": round(float(((hit[:, j] >= 0) & ~s).mean()), 4),
                "no_hit": round(float((hit[:, j] < 0).mean()), 4),
                "success_length": round(float(rows["length"][s, j].mean()), 2) if s.any() else None,
                "success_shortest": round(float(shortest[s].mean()), 2) if s.any() else None,
                "success_optimal": round(float((rows["length"][s, j] == shortest[s]).mean()), 4) if s.any() else None,
                **stuck,
                **repeat,
            }
        )

    def before(i: int, j: int) -> tuple[int, int, bool]:
        traps = {int(h) for h, ok in zip(hit[i, :j], success[i, :j]) if h >= 0 and not ok}
        return len(traps), int((hit[i, :j] < 0).sum()), bool(success[i, :j].any())

    groups = []
    if k >= 3:
        count, wins = Counter(), Counter()
        for i in range(n):
            key = before(i, 2)
            count[key] += 1
            wins[key] += int(success[i, 2])
        for key in sorted(count):
            groups.append(
                {
                    "distinct_traps": key[0],
                    "timeouts": key[1],
                    "succeeded": key[2],
                    "tasks": count[key],
                    "episode3_success": round(wins[key] / count[key], 4),
                }
            )

    known = []  # (task, episode): the first episode with every trap known and no success yet
    for i in range(n):
        for j in range(1, k):
            t, _, won = before(i, j)
            if won:
                break
            if t == traps:
                known.append((i, j))
                break
    both = {"episodes": len(known)}
    if known:
        i, j = np.array(known).T
        s, h = success[i, j], hit[i, j]
        previous = hit[i, j - 1]
        both.update(
            success=round(float(s.mean()), 4),
            on_a_trap=round(float(((h >= 0) & ~s).mean()), 4),
            on_the_last_failure=round(float(((h == previous) & ~s).mean()), 4),
            no_hit=round(float((h < 0).mean()), 4),
            success_length=round(float(rows["length"][i, j][s].mean()), 2) if s.any() else None,
            success_shortest=round(float(shortest[i][s].mean()), 2) if s.any() else None,
        )
        if "goal_probs" in trace:
            p0 = trace["goal_probs"][rows["first"][i, j], i]  # [m, X] at each episode's first step
            right = p0.argmax(-1) == goal[i]
            both.update(
                goal_head_right=round(float(right.mean()), 4),
                goal_head_p_goal=round(float(p0[np.arange(len(i)), goal[i]].mean()), 4),
                success_if_head_right=round(float(s[right].mean()), 4) if right.any() else None,
                success_if_head_wrong=round(float(s[~right].mean()), 4) if (~right).any() else None,
            )
        probs = trace["probs"][rows["first"][i, j], i]  # [m, A]
        both["first_move_max_prob"] = round(float(np.nanmax(probs, -1).mean()), 4) if probs.size else None
    out = {"tasks": n, "per_episode": per_episode, "episode3_by_history": groups, "every_trap_known": both}
    if block_distance is not None and k >= 2:
        out["repeat_by_trap_distance"] = repeat_by_distance(trace, rows, block_distance)
    return out


#: Bins of the walk from the start to the trap that episode 1 ended on (``repeat_by_distance``).
DISTANCE_BINS = ((1, 1), (2, 2), (3, 3), (4, 5), (6, 10**6))


def repeat_by_distance(trace: dict, rows: dict, block_distance: np.ndarray) -> list[dict]:
    """Of the tasks whose first episode ended on a trap, grouped by how far that trap lies from the start
    (DISTANCE_BINS, in steps): how many, the share whose second episode ends on it again, and for those
    that do and those that do not, the goal head's probability of that trap at episode 2's first step (a
    trunk that knows the trap is not the goal says about 0) and the policy's lowest top-action
    probability over episode 2's steps (how close the greedy walk came to turning away)."""
    hit, success = trace["hit"], trace["success"].astype(bool)
    failed = np.flatnonzero((hit[:, 0] >= 0) & ~success[:, 0])
    trap = hit[failed, 0]
    dist = block_distance[failed, trap]
    again = hit[failed, 1] == trap
    first = rows["first"][failed, 1]
    p_trap = trace["goal_probs"][first, failed, trap] if "goal_probs" in trace else None
    low = None
    if "probs" in trace:
        top = np.nanmax(trace["probs"], -1)  # [S, n]
        here = trace["valid"] & (trace["episode"] == 1)
        low = np.array([top[here[:, i], i].min() if here[:, i].any() else np.nan for i in failed])
    table = []
    for lo, hi in DISTANCE_BINS:
        m = (dist >= lo) & (dist <= hi)
        row = {
            "distance": f"{lo}" if lo == hi else (f"{lo}-{hi}" if hi < 10**6 else f">={lo}"),
            "tasks": int(m.sum()),
            "same_trap_again": round(float(again[m].mean()), 4) if m.any() else None,
        }
        for name, sel in (("again", m & again), ("turned", m & ~again)):
            if p_trap is not None:
                row[f"goal_head_p_trap_{name}"] = round(float(p_trap[sel].mean()), 4) if sel.any() else None
            if low is not None:
                row[f"lowest_top_prob_{name}"] = round(float(np.nanmean(low[sel])), 4) if sel.any() else None
        table.append(row)
    return table


def main():
    p = run_parser(__doc__, threads=False)
    p.add_argument("trace", type=Path, help="a failmem eval --trace file of this run")
    args = parse(p)
    from failmem.config import from_dict
    from failmem.envs.gridworld import GridworldTasks

    if not (args.run_dir / "config.json").is_file():
        raise SystemExit(str(ConfigError(f"run_dir: {args.run_dir} holds no config.json (not a run directory)")))
    cfg = from_dict(json.loads((args.run_dir / "config.json").read_text()))
    if cfg.env != "gridworld":
        raise SystemExit(str(ConfigError(f"the breakdown reads gridworld layouts (the run is on {cfg.env})")))
    if not args.trace.is_file():
        raise SystemExit(str(ConfigError(f"trace: no file {args.trace}; write one with failmem eval RUN --trace")))
    trace = dict(np.load(args.trace))
    lay = GridworldTasks(cfg.gridworld).layouts
    ids = trace["task_ids"]
    goal = lay.goal[ids].astype(np.int64)
    fields = distance_fields(lay.blocks[ids].astype(np.int64), cfg.gridworld.size)  # [n, X, W, W]
    start = lay.agent[ids].astype(np.int64)
    to_blocks = fields[np.arange(len(ids)), :, start[:, 0], start[:, 1]]  # [n, X]
    shortest = to_blocks[np.arange(len(ids)), goal]
    out = {
        "run": str(args.run_dir),
        "trace": str(args.trace),
        **breakdown(trace, goal, shortest, traps=cfg.gridworld.num_blocks - 1, block_distance=to_blocks),
    }
    emit(out, args.out)


if __name__ == "__main__":
    main()
