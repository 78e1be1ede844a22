"""The 3D MiniWorld room and the UR5 reacher: the task protocol, rules, touch detection, oracles, the
subprocess vector env, and training at smoke size."""

import json
import math
import os
import signal
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
from conftest import run_cli

import failmem.envs  # noqa: F401  (registers the gymnasium ids)
from failmem.envs.base import colour_mask
from failmem.envs.miniworld_boxes import AGENT_RADIUS, FORWARD, MiniWorldBoxesEnv, MiniWorldConfig, layout
from failmem.envs.registry import EnvConfig, make_env
from failmem.envs.ur5_reacher import ACTIONS, ReacherConfig, URReacherEnv, mesh_ur5_urdf
from failmem.envs.ur5_reacher import layout as arm_layout
from failmem.errors import ConfigError
from failmem.eval.runner import evaluate_scripted_cfg

cli = run_cli


@pytest.mark.parametrize("name", ["miniworld", "reacher"])
def test_task_protocol_and_disjoint_splits(name):
    env = make_env(EnvConfig(name=name), 2)  # make_env runs check_task_env
    assert env.single_observation_space.shape == (64, 64, 3) and env.num_objects == 3
    assert not set(env.train_tasks) & set(env.test_tasks)
    sizes = {"miniworld": (10_000, 1_000), "reacher": (1_000, 200)}[name]
    assert (len(env.train_tasks), len(env.test_tasks)) == sizes
    obs, info = env.reset(np.array([3, 3]))
    assert obs.dtype == np.uint8 and np.array_equal(obs[0], obs[1])  # a task is deterministic by its id
    again, _ = env.reset(np.array([4, 3]))
    assert not np.array_equal(again[0], again[1])
    # The bank's compact state draws back exactly the observation it came from (the banks keep either).
    rng = np.random.default_rng(0)
    for _ in range(40):
        obs, *_, info = env.step(rng.integers(0, env.single_action_space.n, 2))
        np.testing.assert_array_equal(env.render_states(env.task_ids, info["state"]), obs)


@pytest.mark.parametrize("env_id", ["failmem/MiniWorldBoxes-v0", "failmem/URReacher-v0"])
def test_gymnasium_check_env(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_miniworld_touch_is_a_real_contact_and_ends_the_episode():
    env = MiniWorldBoxesEnv()
    gap = AGENT_RADIUS + env.cfg.box_size * math.sqrt(2) / 2

    def clear_approach(task):  # box 0 has room on its -x side and no other box near that path
        boxes = layout(env.cfg, task)["boxes"]
        start = boxes[0] - [gap + 0.31, 0]
        return start[0] > AGENT_RADIUS + 0.05 and all(np.linalg.norm(b - start) > gap + 0.5 for b in boxes[1:])

    env.reset(options={"task": next(t for t in range(200) if clear_approach(t))})
    box = env.boxes[0]
    # Facing the box, 0.31 m short of contact (about 1.1 m between centres): MiniWorld's near() already
    # fires, but a forward move still fits, so it is no touch.
    env.set_pose([box.pos[0] - (gap + 0.31), box.pos[2], 0.0])
    assert env.world.near(env.world.agent, box)
    _, reward, terminated, _, info = env.step(FORWARD)
    assert not terminated and info["hit"] == -1 and reward == 0
    # The next forward move would overlap the box: that is the touch, and the agent stays at contact.
    _, reward, terminated, _, info = env.step(FORWARD)
    assert terminated and info["hit"] == 0 and reward in (5.0, -1.0) and info["is_success"] == (reward == 5.0)
    dist = math.hypot(env.world.agent.pos[0] - box.pos[0], env.world.agent.pos[2] - box.pos[2])
    assert gap <= dist < gap + 0.02


def test_the_room_camera_height_decides_whether_a_box_ahead_is_seen():
    """A 0.6 m box about a metre ahead lies below MiniWorld's view from 1.5 m; the cpu preset's 0.8 m camera
    draws it (benchmarks/archive/room_view.py), in the env's frames and in the bank's frames of stored poses alike."""
    task = next(t for t in range(200) if layout(MiniWorldConfig(), t)["boxes"][0][0] > 1.6)
    red = {}
    for h in (1.5, 0.8):
        env = MiniWorldBoxesEnv(cfg=MiniWorldConfig(obs_px=48, cam_height=h))
        env.reset(options={"task": task})
        box = env.boxes[0]
        pose = np.array([box.pos[0] - 1.1, box.pos[2], 0.0], np.float32)  # facing +x, towards box 0
        env.set_pose(pose)
        view = env.world.render_obs().astype(int)
        red[h] = int(colour_mask(view, 0).sum())
        stored = env.render_states(np.array([task]), pose[None])[0]
        np.testing.assert_array_equal(stored, view)
        env.close()
    assert red[1.5] == 0 and red[0.8] > 100, red


def test_miniworld_actions_and_timeout():
    cfg = MiniWorldConfig(max_episode_steps=5)
    env = MiniWorldBoxesEnv(cfg=cfg)
    _, info = env.reset(options={"task": 1})
    pose = info["state"]
    _, _, _, _, info = env.step(0)  # turn left 18 degrees
    assert info["state"][2] == pytest.approx(pose[2] + math.radians(18), abs=1e-5)
    assert np.allclose(info["state"][:2], pose[:2])
    for _ in range(4):
        _, _, terminated, truncated, info = env.step(0)
    assert truncated and not terminated and not info["is_success"]


def test_the_arm_field_of_view_draws_its_balls_larger_when_narrower():
    """``--reacher.cam-fov``: the same state drawn with a narrower view shows more ball pixels (the
    benchmark that measured it, benchmarks/archive/arm_view.py), in the env's frames and the bank's alike."""
    counts = {}
    for fov in (50.0, 30.0):
        env = URReacherEnv(cfg=ReacherConfig(obs_px=48, cam_fov=fov))
        _, info = env.reset(options={"task": 3})
        view = env.render_obs().astype(int)
        np.testing.assert_array_equal(env.render_states(np.array([3]), info["state"][None])[0], view)
        counts[fov] = int(colour_mask(view, 0).sum())  # red
        env.close()
    assert counts[30.0] > 1.5 * counts[50.0] > 0, counts


def test_the_cpu_preset_looks_down_on_the_arms_table():
    """``--reacher.cam-eye`` / ``--reacher.cam-target``: the cpu preset's camera is over the table, the
    image's top towards the arm's base (-x) and its right +y, so each ball is drawn where its xy says; the
    frames draw back from their states; a camera the image's up cannot be set for is refused in one line."""
    from failmem.config import preset
    from failmem.envs.ur5_reacher import ARM_TOP_CAMERA

    cfg = preset("cpu", "reacher").reacher
    assert (cfg.cam_eye, cfg.cam_target, cfg.cam_fov) == tuple(ARM_TOP_CAMERA.values())
    assert preset("paper", "reacher").reacher.cam_eye == ReacherConfig().cam_eye
    env = URReacherEnv(cfg=cfg)
    for task in (3, 4, 5):
        _, info = env.reset(options={"task": task})
        view = env.render_obs().astype(int)
        np.testing.assert_array_equal(env.render_states(np.array([task]), info["state"][None])[0], view)
        balls = arm_layout(cfg, task)["balls"]
        masks = [colour_mask(view, i) for i in range(3)]
        rows = [np.flatnonzero(m.any(1)).mean() for m in masks]
        cols = [np.flatnonzero(m.any(0)).mean() for m in masks]
        for i, j in [(0, 1), (0, 2), (1, 2)]:  # two balls 5 cm apart or more along an axis are drawn in order
            dx, dy = balls[j, :2] - balls[i, :2]
            assert abs(dx) < 0.05 or np.sign(rows[j] - rows[i]) == np.sign(dx), (task, i, j)
            assert abs(dy) < 0.05 or np.sign(cols[j] - cols[i]) == np.sign(dy), (task, i, j)
    env.close()
    with pytest.raises(ConfigError, match="--reacher.cam-eye must not be straight in line"):
        ReacherConfig(cam_eye=(2.0, 0.0, 0.0), cam_target=(0.0, 0.0, 0.0)).validate()


def _action(dx, dy, dz):
    return int(np.flatnonzero(np.isclose(ACTIONS, [dx, dy, dz]).all(1))[0])


def test_reacher_moves_by_the_action_and_touches_along_the_segment():
    env = URReacherEnv()
    _, info = env.reset(options={"task": 0})
    tip = info["priv_tip"]
    _, _, _, _, info = env.step(_action(0.04, 0, 0))
    assert np.allclose(info["priv_tip"], tip + [0.04, 0, 0], atol=2e-3)
    # Put the tip just above a ball and move down: the touch ends the episode with the ball's label.
    ball = info["priv_balls"][1]
    env.move_tip(ball + [0, 0, 0.11])
    down = _action(0, 0, -0.04)
    _, reward, terminated, _, info = env.step(down)
    assert not terminated
    _, reward, terminated, _, info = env.step(down)
    assert terminated and info["hit"] == 1 and reward in (5.0, -1.0)


def test_reacher_primitive_arm_matches_the_mesh_model():
    try:
        mesh = mesh_ur5_urdf()
    except Exception:
        pytest.skip("example-robot-data is not installed")
    prim = URReacherEnv()
    ref = URReacherEnv(cfg=ReacherConfig(arm="mesh"))
    rng = np.random.default_rng(0)
    for q in rng.uniform(-math.pi, math.pi, (50, 6)):
        prim.set_joints(q)
        ref.set_joints(q)
        assert np.allclose(prim.tip(), ref.tip(), atol=1e-4), mesh


@pytest.mark.parametrize("name", ["miniworld", "reacher"])
def test_oracle_reaches_the_optimal_curve(name):
    summary = evaluate_scripted_cfg("oracle", EnvConfig(name=name), tasks=40, episodes=4, batch=20)
    s = summary["success_by_episode"]
    # Optimal [1/3, 2/3, 1, 1]; 40 tasks: a wide binomial band on the first two, near-certainty after.
    assert 0.1 <= s[0] <= 0.6 and 0.45 <= s[1] <= 0.9 and s[2] >= 0.95 and s[3] >= 0.95


def test_subprocess_env_equals_the_in_process_env():
    cfg = EnvConfig(name="reacher")
    local = make_env(cfg, 3)
    remote = make_env(EnvConfig(name="reacher", workers=2), 3)
    try:
        tasks = np.array([5, 6, 7])
        a, ia = local.reset(tasks)
        b, ib = remote.reset(tasks)
        assert np.array_equal(a, b)
        rng = np.random.default_rng(0)
        for _ in range(25):
            act = rng.integers(0, 27, 3)
            a, ra, ta, tra, ia = local.step(act)
            b, rb, tb, trb, ib = remote.step(act)
            assert np.array_equal(a, b) and np.array_equal(ra, rb) and np.array_equal(ta, tb)
            assert np.array_equal(ia["state"], ib["state"]) and np.array_equal(ia["hit"], ib["hit"])
        assert np.array_equal(local.render_states(tasks, ia["state"]), remote.render_states(tasks, ib["state"]))
        known = np.array([[1, 0, 0], [0, 0, 0], [0, 2, 0]], np.int8)  # the teacher comes through the workers
        assert np.array_equal(
            local.untried_moves(tasks, ia["state"], known), remote.untried_moves(tasks, ib["state"], known)
        )
    finally:
        remote.close()


def test_env_workers_outlive_a_ctrl_c_so_that_the_trainer_can_end_its_iteration():
    """Ctrl-C reaches the trainer and its env workers (one process group). The trainer stops at the end of
    its iteration, with a checkpoint (failmem.runs.StopRequests), so a worker must go on stepping until the
    trainer closes it; it ends when its pipe does."""
    remote = make_env(EnvConfig(name="reacher", workers=1), 2)
    workers = list(remote.procs)
    try:
        remote.reset(np.array([5, 6]))
        for proc in workers:
            os.kill(proc.pid, signal.SIGINT)
        time.sleep(0.5)
        assert workers and all(proc.is_alive() for proc in workers)
        obs, *_ = remote.step(np.array([3, 4]))
        assert obs.shape[0] == 2
    finally:
        remote.close()
    assert not any(proc.is_alive() for proc in workers)


@pytest.mark.parametrize("env", ["miniworld", "reacher"])
@pytest.mark.parametrize("agent", ["memory", "snail"])
def test_agents_train_and_evaluate_on_the_pixel_envs(tmp_path, env, agent):
    run_dir = tmp_path / f"{env}-{agent}"
    cli("train", "--env", env, "--preset", "smoke", "--agent", agent, "--run-dir", str(run_dir), "--threads", "1")
    config = json.loads((run_dir / "config.json").read_text())
    assert config["env"] == env and config[env]["num_train_tasks"] == 16
    saved = json.loads((run_dir / "eval.json").read_text())
    assert saved["n_tasks"] == 8 and saved["env"] == env


def test_every_view_size_trains_or_is_refused_in_one_line(tmp_path):
    """--miniworld.obs-px 32 under the DQN CNN (kernels larger than its input) is one line naming the encoders
    that fit; the same view with the small CNN trains."""
    args = ["train", "--env", "miniworld", "--preset", "smoke", "--miniworld.obs-px", "32", "--threads", "1"]
    proc = subprocess.run(
        [sys.executable, "-m", "failmem.cli", *args, "--model.encoder", "nature", "--run-dir", str(tmp_path / "a")],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "--model.encoder nature needs images of at least 36x36" in proc.stderr and "small" in proc.stderr
    cli(*args, "--model.encoder", "small", "--run-dir", str(tmp_path / "b"))
    assert json.loads((tmp_path / "b" / "config.json").read_text())["miniworld"]["obs_px"] == 32


def test_keeping_the_banks_frames_changes_no_weight_and_saves_draws(tmp_path):
    """The room trained with the banks keeping their frames (--memory.frames-mb, the default) ends with the
    same weights as with every stored step drawn at every read, and its banks drew fewer frames."""
    from dataclasses import replace

    import torch

    from failmem.config import preset
    from failmem.train import Trainer

    cfg = replace(preset("smoke", env="miniworld"), threads=1, total_steps=3 * 8 * 20)
    runs = {}
    for frames_mb in (0, 64):
        memory = replace(cfg.memory, frames_mb=frames_mb)
        trainer = Trainer(replace(cfg, memory=memory, run_dir=tmp_path / f"mb{frames_mb}"), quiet=True)
        trainer.run()
        runs[frames_mb] = trainer
    a, b = runs[0].state_dict()["model"], runs[64].state_dict()["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert runs[64].banks[0].frames_nbytes() > 0 and runs[0].banks[0].frames_nbytes() == 0
    assert runs[64].banks[0].frames_drawn < runs[0].banks[0].frames_drawn
