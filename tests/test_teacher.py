"""The recovery training's teacher (:class:`failmem.envs.base.Teacher`) on every built-in env: acting by its
label is the scripted oracle, and the label is a function of what the agent was shown, not of the hidden goal."""

import numpy as np
import pytest

from failmem.envs import miniworld_boxes, ur5_reacher
from failmem.envs.base import has_teacher
from failmem.envs.registry import EnvConfig, make_env
from failmem.eval.protocol import EvalConfig, evaluate
from failmem.eval.runner import ORACLE_BANK, evaluate_scripted_cfg
from failmem.eval.scripted import TeacherAgent
from failmem.memory.bank import MemoryBank


def _episodes(env_name: str, agent: str, tasks: int, batch: int) -> np.ndarray:
    """Per held-out task and episode, success [tasks, 5], of the oracle or the teacher agent."""
    from failmem.envs.miniworld_boxes import MiniWorldOracle
    from failmem.envs.ur5_reacher import ReacherOracle

    cfg = EnvConfig(name=env_name)
    probe = make_env(cfg, 1)
    oracles = {
        "miniworld": lambda n: MiniWorldOracle(n, cfg.miniworld),
        "reacher": lambda n: ReacherOracle(n, cfg.reacher),
    }
    make = oracles[env_name] if agent == "oracle" else (lambda n: TeacherAgent(probe, n))
    result = evaluate(
        lambda n: make_env(cfg, n),
        make,
        EvalConfig(tasks=tasks, episodes=5, batch=batch),
        lambda: [MemoryBank.for_env(probe, **ORACLE_BANK)],
        probe.test_tasks,
    )
    return result.success


@pytest.mark.parametrize("env_name, tasks", [("miniworld", 24), ("reacher", 16)])
def test_acting_by_the_teacher_is_the_oracle_task_by_task(env_name, tasks):
    """The teacher agent knows only which object each stored episode (its hit) and each earlier episode of its
    context ended on; the oracle reads the failures from the stored trajectories' geometry. Their episodes
    agree on every held-out task, and the curve is the optimal one's shape."""
    teacher = _episodes(env_name, "teacher", tasks, batch=tasks // 2)
    oracle = _episodes(env_name, "oracle", tasks, batch=tasks // 2)
    np.testing.assert_array_equal(teacher, oracle)
    s = teacher.mean(0)
    assert s[2:].min() >= 0.9 and s[0] < s[1] < s[2]


def test_acting_by_the_gridworld_teacher_reaches_the_optimal_curve():
    """The gridworld oracle breaks ties between equally near blocks its own way, so the teacher agent is
    compared with the optimal curve min(k/3, 1) rather than task by task (300 held-out tasks)."""
    s = evaluate_scripted_cfg("teacher", EnvConfig(name="gridworld"), tasks=300, episodes=5)["success_by_episode"]
    assert abs(s[0] - 1 / 3) < 0.08 and abs(s[1] - 2 / 3) < 0.08 and min(s[2:]) == 1.0


def _states(env_name: str, rng, shape) -> np.ndarray:
    """Random states of the env's kind: cells, poses or arm states [*shape, D]."""
    if env_name == "gridworld":
        return rng.integers(0, 16, (*shape, 2))
    if env_name == "miniworld":
        return np.concatenate([rng.uniform(0.4, 3.6, (*shape, 2)), rng.uniform(0, 2 * np.pi, (*shape, 1))], -1)
    tip = np.stack([rng.uniform(0.15, 0.75, shape), rng.uniform(-0.35, 0.35, shape), rng.uniform(0.02, 0.4, shape)], -1)
    return np.concatenate([tip, np.zeros((*shape, 6))], -1)


@pytest.mark.parametrize("env_name", ["gridworld", "miniworld", "reacher"])
def test_the_label_is_a_function_of_what_was_shown(env_name, monkeypatch):
    """Changing only each task's hidden goal leaves the labels unchanged wherever no success was shown (the
    label reads the layout and the shown outcomes), and changes them once the goal is shown."""
    env = make_env(EnvConfig(name=env_name), 1)
    assert has_teacher(env)
    rng = np.random.default_rng(0)
    tasks = env.train_tasks[:40]
    states = _states(env_name, rng, (6, len(tasks)))
    traps = rng.random((6, len(tasks), 3)) < 0.3
    traps[..., 2] &= ~traps[..., :2].all(-1)  # at least one object not shown a trap
    known = traps.astype(np.int8)
    before = env.untried_moves(tasks, states, known)
    assert before.any(-1).mean() > 0.7  # a label on most steps (none on a block / an unreachable object)

    def shown_goal(goal):
        return np.where(np.arange(3) == goal[:, None], 2, 0).astype(np.int8)

    if env_name == "gridworld":
        lay = env.tasks.layouts
        old = lay.goal.copy()
        goal_before = old[tasks].copy()
        try:
            lay.goal[tasks] = (old[tasks] + 1) % 3
            after = env.untried_moves(tasks, states, known)
            shown_after = env.untried_moves(tasks, states, shown_goal(lay.goal[tasks]))
        finally:
            lay.goal[:] = old
    else:
        module = miniworld_boxes if env_name == "miniworld" else ur5_reacher
        cfg = EnvConfig().miniworld if env_name == "miniworld" else EnvConfig().reacher
        goal_before = np.array([module.layout(cfg, t)["goal"] for t in tasks])
        real = module.layout
        monkeypatch.setattr(module, "layout", lambda c, t: {**real(c, t), "goal": (real(c, t)["goal"] + 1) % 3})
        fresh = module.teacher(cfg)  # no layouts cached from before the change
        after = fresh(tasks, states, known)
        shown_after = fresh(tasks, states, shown_goal((goal_before + 1) % 3))
    np.testing.assert_array_equal(before, after)
    shown_before = env.untried_moves(tasks, states, shown_goal(goal_before))
    assert (shown_before != shown_after).any()  # a shown goal does move the label


@pytest.mark.parametrize("env_name", ["miniworld", "reacher"])
def test_the_failure_probe_walks_onto_each_trap_by_the_teacher(env_name):
    """The probe's stored failure is the teacher's walk onto trap k, on the room and the arm as on the grid:
    the scripted oracle, which reads a failure's object from its stored states, never ends its first
    episode on the trap it is shown, and shown every trap it goes to the goal."""
    from failmem.envs.miniworld_boxes import MiniWorldOracle
    from failmem.envs.ur5_reacher import ReacherOracle
    from failmem.report.probe import failure_probe

    cfg = EnvConfig(name=env_name)
    env = make_env(cfg, 4)
    oracle = {
        "miniworld": lambda n: MiniWorldOracle(n, cfg.miniworld),
        "reacher": lambda n: ReacherOracle(n, cfg.reacher),
    }
    tasks = np.asarray(env.test_tasks[:4])
    out = failure_probe(env, oracle[env_name], lambda: [MemoryBank.for_env(env, **ORACLE_BANK)], tasks, 80)
    pairs = out["shown"]["episodes"]
    assert pairs + out["walks_missed"] == 8 and pairs >= 6
    assert out["shown"]["on_shown"] == 0.0 and out["all"]["on_goal"] == 1.0
    assert out["empty"]["episodes"] == pairs and out["shown"]["on_goal"] >= out["empty"]["on_goal"]
