import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import failmem.envs  # noqa: F401  (registers failmem/Gridworld-v0)
from failmem.envs.base import check_task_env
from failmem.envs.gridworld import (
    AGENT,
    FLOOR,
    MOVES,
    PALETTE,
    GridworldBatch,
    GridworldConfig,
    GridworldTasks,
    Layouts,
    reachable_blocks,
)
from failmem.errors import ConfigError

LEFT, RIGHT, UP, DOWN = 0, 1, 2, 3


def test_check_env_passes():
    env = gym.make("failmem/Gridworld-v0", num_train_tasks=50, num_test_tasks=10)
    check_env(env.unwrapped)


def test_batch_implements_protocol(small_cfg, small_tasks):
    check_task_env(GridworldBatch(small_cfg, 4, small_tasks))


def test_tasks_are_deterministic(small_cfg):
    a, b = GridworldTasks(small_cfg), GridworldTasks(small_cfg)
    np.testing.assert_array_equal(a.layouts.keys(), b.layouts.keys())
    other = GridworldTasks(GridworldConfig(num_train_tasks=2000, num_test_tasks=300, layout_seed=1))
    assert (a.layouts.keys() != other.layouts.keys()).mean() > 0.99


def test_train_and_test_disjoint_by_id_and_layout(paper_tasks):
    assert len(paper_tasks.train_tasks) == 40_000 and len(paper_tasks.test_tasks) == 500
    assert not np.intersect1d(paper_tasks.train_tasks, paper_tasks.test_tasks).size
    keys = paper_tasks.layouts.keys()
    assert not np.isin(keys[paper_tasks.test_tasks], keys[paper_tasks.train_tasks]).any()


def test_the_validation_split_is_disjoint_from_both_and_changes_neither(small_cfg):
    """Validation ids follow the test ids; no validation layout is a training or a held-out one; and adding
    the split leaves every training and held-out layout as it was (each split has its own random stream)."""
    from dataclasses import replace

    tasks = GridworldTasks(replace(small_cfg, num_val_tasks=400))
    assert tasks.val_tasks.tolist() == list(range(2300, 2700))
    keys = tasks.layouts.keys()
    assert not np.isin(keys[tasks.val_tasks], keys[np.concatenate([tasks.train_tasks, tasks.test_tasks])]).any()
    none = GridworldTasks(replace(small_cfg, num_val_tasks=0))
    assert len(none.val_tasks) == 0 and (none.layouts.keys() == keys[:2300]).all()
    env = GridworldBatch(small_cfg, 2, tasks)
    check_task_env(env)
    assert env.val_tasks.tolist() == tasks.val_tasks.tolist()


def test_test_layouts_that_repeat_training_layouts_are_rejected():
    # A 2x2 grid with one block has only 4*3*1 layouts, so the test split must skip the training ones.
    cfg = GridworldConfig(size=2, num_blocks=1, num_train_tasks=20, num_test_tasks=3, num_val_tasks=0)
    tasks = GridworldTasks(cfg)
    keys = tasks.layouts.keys()
    assert not np.isin(keys[tasks.test_tasks], keys[tasks.train_tasks]).any()


def test_every_layout_is_solvable_and_distinct_cells(paper_tasks):
    lay = paper_tasks.layouts
    assert reachable_blocks(lay, 16).all()
    cells = np.concatenate([lay.agent[:, None], lay.blocks], 1)  # [n, X+1, 2]
    flat = cells[..., 0] * 16 + cells[..., 1]
    assert all(len(set(row)) == 4 for row in flat[:2000])
    # The goal is uniform over the blocks.
    counts = np.bincount(lay.goal, minlength=3) / len(lay)
    assert np.all(np.abs(counts - 1 / 3) < 0.01)


def test_reachability_detects_a_walled_block():
    # Block 0 in the corner (0, 0) walled in by blocks 1 and 2 at (0, 1) and (1, 0).
    lay = Layouts(
        agent=np.array([[5, 5]], np.int16),
        blocks=np.array([[[0, 0], [0, 1], [1, 0]]], np.int16),
        goal=np.array([0], np.int16),
    )
    assert reachable_blocks(lay, 16).tolist() == [[False, True, True]]


def _env_at(cfg, tasks, agent, blocks, goal):
    """A one-slot env with a hand-made layout."""
    env = GridworldBatch(cfg, 1, tasks)
    env.reset(np.array([0]))
    env.start[0], env.blocks[0], env.goal[0] = agent, blocks, goal
    env.pos[0] = agent
    env.obs[0] = env.render_layout(np.array([0]), np.array([agent]))
    env.obs[0] = FLOOR
    env._paint(np.array([0]), np.array(blocks), PALETTE[:3])
    env._paint(np.array([0]), np.array([agent]), AGENT)
    return env


def test_rewards_and_termination(small_cfg, small_tasks):
    env = _env_at(small_cfg, small_tasks, [5, 5], [[5, 6], [5, 4], [4, 5]], goal=0)
    _, r, term, trunc, info = env.step(np.array([RIGHT]))  # onto block 0: the goal
    assert (r[0], term[0], trunc[0], info["is_success"][0], info["hit"][0]) == (5.0, True, False, True, 0)
    assert env.pos[0].tolist() == [5, 5]  # restarted on the same task
    _, r, term, _, info = env.step(np.array([LEFT]))  # onto block 1: a trap
    assert (r[0], term[0], info["is_success"][0], info["hit"][0]) == (-1.0, True, False, 1)
    _, r, term, trunc, info = env.step(np.array([DOWN]))  # a free cell
    assert (r[0], term[0], trunc[0], info["hit"][0]) == (0.0, False, False, -1)


def test_timeout_after_max_episode_steps(small_tasks):
    cfg = GridworldConfig(num_train_tasks=2000, num_test_tasks=300, max_episode_steps=7)
    env = _env_at(cfg, small_tasks, [0, 0], [[15, 15], [15, 14], [14, 15]], goal=0)
    for t in range(7):
        _, r, term, trunc, _ = env.step(np.array([UP]))  # off the grid: not executed
        assert r[0] == 0 and not term[0]
        assert trunc[0] == (t == 6)
    assert env.t[0] == 0


def test_off_grid_moves_are_not_executed(small_cfg, small_tasks):
    env = _env_at(small_cfg, small_tasks, [0, 0], [[15, 15], [15, 14], [14, 15]], goal=0)
    for a in (LEFT, UP):
        env.step(np.array([a]))
        assert env.pos[0].tolist() == [0, 0]
    env = _env_at(small_cfg, small_tasks, [15, 0], [[0, 15], [0, 14], [1, 15]], goal=0)
    for a in (LEFT, DOWN):
        env.step(np.array([a]))
        assert env.pos[0].tolist() == [15, 0]
    env.step(np.array([RIGHT]))
    assert env.pos[0].tolist() == [15, 1]


@pytest.mark.parametrize("cell_px", [1, 4])
def test_image_matches_state(small_tasks, cell_px):
    cfg = GridworldConfig(num_train_tasks=2000, num_test_tasks=300, cell_px=cell_px)
    env = GridworldBatch(cfg, 16, small_tasks)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(rng.choice(env.train_tasks, 16))
    assert obs.shape == (16, 16 * cell_px, 16 * cell_px, 3) and obs.dtype == np.uint8
    for _ in range(300):
        obs, *_ = env.step(rng.integers(0, 4, 16))
        # Incremental repainting equals a full redraw of the state.
        np.testing.assert_array_equal(obs, env.render_layout(env.task_ids, env.pos))
    # And the image shows what the state says: agent black, block i in colour i, the rest white.
    img = obs[0][::cell_px, ::cell_px]
    assert (img[tuple(env.pos[0])] == 0).all()
    for i, (r, c) in enumerate(env.blocks[0]):
        assert (img[r, c] == PALETTE[i]).all()
    assert (img == 255).all(-1).sum() == 16 * 16 - 4


def test_render_states_matches_live_observation(small_cfg, small_tasks):
    env = GridworldBatch(small_cfg, 8, small_tasks)
    obs, info = env.reset(np.arange(8))
    for _ in range(20):
        obs, *_, info = env.step(np.random.default_rng(1).integers(0, 4, 8))
        np.testing.assert_array_equal(env.render_states(env.task_ids, info["state"]), obs)


def test_info_has_privileged_state(small_cfg, small_tasks):
    env = GridworldBatch(small_cfg, 3, small_tasks)
    _, info = env.reset(np.array([3, 4, 5]))
    lay = small_tasks.layouts
    np.testing.assert_array_equal(info["block_pos"], lay.blocks[[3, 4, 5]])
    np.testing.assert_array_equal(info["goal"], lay.goal[[3, 4, 5]])
    np.testing.assert_array_equal(info["task_id"], [3, 4, 5])
    np.testing.assert_array_equal(info["episode_index"], [0, 0, 0])
    env.blocks[0] = [[0, 0], [0, 1], [1, 0]]  # make slot 0's next move end its episode: a block next to it
    env.pos[0] = [1, 1]
    _, _, term, trunc, info = env.step(np.array([0, 0, 0]))  # left from (1, 1) onto (1, 0)
    assert term[0] and info["episode_index"].tolist() == (term | trunc).astype(int).tolist()
    single = gym.make("failmem/Gridworld-v0", num_train_tasks=50, num_test_tasks=10).unwrapped
    _, info = single.reset(options={"task": 7})
    assert (
        info["task_id"] == 7
        and info["episode_index"] == 0
        and {"agent_pos", "block_pos", "goal", "hit", "is_success"} <= set(info)
    )
    _, info = single.reset(options={"task": 7})
    assert info["episode_index"] == 1


def test_moves_table():
    assert MOVES.tolist() == [[0, -1], [0, 1], [-1, 0], [1, 0]]


@pytest.mark.parametrize(
    "kwargs, option",
    [
        ({"size": 1}, "--gridworld.size"),
        ({"num_blocks": 9}, "--gridworld.num-blocks"),
        ({"cell_px": 0}, "--gridworld.cell-px"),
    ],
)
def test_bad_config_names_the_option(kwargs, option):
    with pytest.raises(ConfigError, match=option):
        GridworldConfig(**kwargs).validate()


WALK_CORNERS = """
import itertools
from failmem.envs.gridworld import GridworldConfig, GridworldTasks
from failmem.errors import ConfigError
outcomes = []
for size, blocks, train, test, val in itertools.product((2, 3, 4), (1, 2, 3, 8, 15), (5, 2000), (5, 5000), (0, 500)):
    cfg = GridworldConfig(size=size, num_blocks=blocks, num_train_tasks=train, num_test_tasks=test, num_val_tasks=val,
                          cell_px=1)
    try:
        cfg.validate()
        tasks = GridworldTasks(cfg)
        assert len(tasks.test_tasks) == test and len(tasks.val_tasks) == val
        outcomes.append("ok")
    except ConfigError as err:
        assert "\\n" not in str(err) and "--gridworld." in str(err), err
        outcomes.append("error")
print(outcomes.count("ok"), outcomes.count("error"))
"""


def test_small_grids_end_with_tasks_or_a_one_line_error():
    """Every corner of the gridworld's options ends in seconds: with its tasks, or a ConfigError naming
    the option (before: a 2x2 grid with 3 blocks, or a held-out split larger than the grid's layouts,
    resampled forever). A subprocess with a timeout, so that a hang fails instead of stalling the suite."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", WALK_CORNERS], capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    ok, errors = map(int, proc.stdout.split())
    assert ok > 0 and errors > 0
