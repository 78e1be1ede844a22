"""failmem among gymnasium, Stable-Baselines3 and CleanRL habits: registration on import, the standard
episode statistics wrappers, machine-readable --json output, the user's env through the command line,
and the trial wrapper for other libraries' recurrent agents."""

import csv
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import pytest

from failmem.envs.trial_wrapper import TrialWrapper

ROOT = Path(__file__).resolve().parents[1]
SMALL = {
    "failmem/Gridworld-v0": {
        "cell_px": 1,
        "size": 6,
        "max_episode_steps": 6,
        "num_train_tasks": 20,
        "num_test_tasks": 5,
    },
    "failmem/MiniWorldBoxes-v0": {"max_episode_steps": 6, "num_train_tasks": 4, "num_test_tasks": 2},
    "failmem/URReacher-v0": {"max_episode_steps": 6, "num_train_tasks": 4, "num_test_tasks": 2},
}


def cli(*args, env=None, check=True):
    proc = subprocess.run(
        [sys.executable, "-m", "failmem.cli", *args], capture_output=True, text=True, timeout=600, cwd=ROOT, env=env
    )
    if check:
        assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def test_importing_failmem_registers_its_envs():
    code = (
        "import failmem, gymnasium as gym; env = gym.make('failmem/Gridworld-v0'); print(env.observation_space.shape)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "sys.modules" not in proc.stderr


def _one_episode(env):
    env.reset(seed=0, options={"task": 0})
    for _ in range(50):
        _, _, term, trunc, info = env.step(0)
        if term or trunc:
            return info
    raise AssertionError("no episode ended")


@pytest.mark.parametrize("env_id", list(SMALL))
def test_record_episode_statistics_and_sb3_monitor_wrap_every_env(env_id):
    info = _one_episode(gym.wrappers.RecordEpisodeStatistics(gym.make(env_id, **SMALL[env_id])))
    assert set(info["episode"]) >= {"r", "l", "t"} and "episode_index" in info or env_id != "failmem/Gridworld-v0"
    monitor = pytest.importorskip("stable_baselines3.common.monitor")
    info = _one_episode(monitor.Monitor(gym.make(env_id, **SMALL[env_id])))
    assert set(info["episode"]) == {"r", "l", "t"}


def test_trial_wrapper_runs_one_task_for_the_trial():
    from gymnasium.utils.env_checker import check_env

    env = TrialWrapper(gym.make("failmem/Gridworld-v0", **SMALL["failmem/Gridworld-v0"]), trial_steps=20)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=1, options={"task": 3})
    assert obs["prev_action"] == env.action_space.n and obs["episode_start"] == 1 and info["task"] == 3
    ended, t = 0, 0
    while True:
        action = (t // 3) % 4  # walks; 6-step episodes end inside the trial
        obs, reward, term, trunc, info = env.step(action)
        t += 1
        assert info["task"] == 3 and not trunc
        assert obs["prev_action"] == action and obs["prev_reward"][0] == reward
        if term:
            break
        assert obs["episode_start"] == int(info["episode_ended"])
        ended += info["episode_ended"]
    assert t == 20 and ended >= 2 and info["episode_index"] == ended


def _user_package(tmp_path: Path) -> dict:
    """A package outside failmem with a factory, declared as an entry point of failmem.envs too."""
    pkg = tmp_path / "doors_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(
        textwrap.dedent(
            """
            import gymnasium as gym
            import numpy as np
            from gymnasium import spaces
            from failmem.envs.adapter import GymTaskAdapter

            class Doors(gym.Env):
                observation_space = spaces.Box(0, 255, (4, 4, 3), np.uint8)
                action_space = spaces.Discrete(4)

                def reset(self, *, seed=None, options=None):
                    super().reset(seed=seed)
                    self.goal, self.t = int(options["task"]) % 3, 0
                    return np.full((4, 4, 3), 0, np.uint8), {"priv_goal": self.goal}

                def step(self, action):
                    self.t += 1
                    obs = np.full((4, 4, 3), 40 * self.t % 256, np.uint8)
                    if action == 3:
                        return obs, 0.0, False, self.t >= 5, {"is_success": False, "hit": -1, "priv_goal": self.goal}
                    win = int(action) == self.goal
                    info = {"is_success": win, "hit": int(action), "priv_goal": self.goal}
                    return obs, 5.0 if win else -1.0, True, False, info

            def make(cfg, num_envs):
                return GymTaskAdapter(Doors, num_envs, np.arange(60), np.arange(60, 80), num_objects=3,
                                      max_episode_steps=5)

            def doors_teacher(task_ids, states, known):
                # the first door that may still be the goal (the oracle's move); waiting is never taught
                cand = np.where((known == 2).any(-1, keepdims=True), known == 2, known != 1)
                first = np.cumsum(cand, -1) == 1
                moves = np.zeros((*np.shape(known)[:-1], 4), bool)
                moves[..., :3] = first & cand
                return moves  # [..., B, 4], the shape of known but for the last axis

            def make_taught(cfg, num_envs):
                return GymTaskAdapter(Doors, num_envs, np.arange(60), np.arange(60, 80), num_objects=3,
                                      max_episode_steps=5, teacher=doors_teacher)
            """
        )
    )
    dist = tmp_path / "doors_pkg-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: doors-pkg\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[failmem.envs]\ndoors = doors_pkg:make\n")
    return dict(os.environ, PYTHONPATH=f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")


@pytest.mark.parametrize("name", ["doors_pkg:make", "doors"])
def test_a_users_env_trains_and_evaluates_through_the_command(tmp_path, name):
    env = _user_package(tmp_path)
    run_dir = tmp_path / "run"
    cli("train", "--preset", "smoke", "--env", name, "--run-dir", str(run_dir), "--threads", "1",
        "--eval.tasks", "8", "--eval-during-tasks", "4", env=env)  # fmt: skip
    out = json.loads(cli("eval", str(run_dir), "--tasks", "8", "--threads", "1", "--json", env=env).stdout)
    assert out["env"] == name and out["n_tasks"] == 8


def test_a_users_env_gets_the_recovery_training_if_it_offers_a_teacher_and_says_so_if_not(tmp_path):
    """No silent fallback: an env without a teacher trains by the label-free rule with one log line naming how to
    offer one, and refuses --recipe recovery in one line; the same env with a teacher gets the recipe."""
    env = _user_package(tmp_path)
    plain, taught = tmp_path / "plain", tmp_path / "taught"
    common = ("--preset", "smoke", "--threads", "1", "--eval.tasks", "4", "--eval-during-tasks", "4")
    out = cli(
        "train", "--env", "doors_pkg:make", "--run-dir", str(plain), "--eval-every-steps", "80", *common, env=env
    ).stdout
    assert "offers no teacher" in out and "GymTaskAdapter(..., teacher=fn)" in out
    # An env without a validation split: the evaluations during training read the test split, and say so.
    assert "has no validation split" in out and "test" in (plain / "eval_during.csv").read_text().splitlines()[1]
    assert json.loads((plain / "config.json").read_text())["recipe"] == "label-free"
    proc = cli("train", "--env", "doors_pkg:make", "--recipe", "recovery", "--run-dir", str(tmp_path / "r"),
               *common, env=env, check=False)  # fmt: skip
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "--recipe recovery needs an env that offers a teacher" in proc.stderr
    out = cli("train", "--env", "doors_pkg:make_taught", "--run-dir", str(taught), *common, env=env).stdout
    assert "offers no teacher" not in out
    config = json.loads((taught / "config.json").read_text())
    assert config["recipe"] == "recovery" and config["ppo"]["distil_coef"] > 0
    with open(taught / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows and all(float(r["path_acc"]) >= 0 for r in rows) and rows[-1]["path_loss"] != ""


def test_a_users_env_in_a_comparison(tmp_path):
    env = _user_package(tmp_path)
    out = tmp_path / "cmp"
    cli("compare", "--spec", "smoke", "--env", "doors", "--variants", "memory", "--seeds", "0", "--out", str(out),
        "--parallel", "1", "--quiet", env=env)  # fmt: skip
    config = json.loads((out / "runs" / "memory-s0" / "config.json").read_text())
    assert config["env"] == "doors" and (out / "runs" / "memory-s0" / "eval.json").is_file()


def test_a_bad_env_module_is_one_line(tmp_path):
    proc = cli("train", "--preset", "smoke", "--env", "no_such_pkg_xyz:make", "--run-dir", str(tmp_path / "r"),
               check=False)  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "cannot load no_such_pkg_xyz:make" in proc.stderr


@pytest.mark.parametrize(
    "args",
    [
        ["eval", "--agent", "oracle", "--env", "gridworld", "--tasks", "10", "--json"],
        ["eval", "--agent", "oracle", "--env", "miniworld", "--tasks", "3", "--episodes", "2", "--json"],
        ["eval", "--agent", "random", "--env", "reacher", "--tasks", "2", "--episodes", "2", "--json"],
        ["bench", "env", "--env", "gridworld", "--steps", "20", "--json"],
        ["bench", "env", "--env", "miniworld", "--num-envs", "2", "--steps", "5", "--json"],
        ["bench", "env", "--env", "reacher", "--num-envs", "2", "--steps", "5", "--json"],
        ["bench", "train", "--preset", "smoke", "--rollouts", "1", "--json"],
        ["bench", "train", "--preset", "smoke", "--env", "miniworld", "--rollouts", "1", "--json"],
    ],
)
def test_json_output_is_one_document(args):
    out = cli(*args).stdout
    json.loads(out)  # nothing else on stdout: library messages went to stderr


def test_json_output_of_a_trained_run(tmp_path):
    cli("train", "--preset", "smoke", "--run-dir", str(tmp_path / "run"), "--threads", "1")
    json.loads(cli("eval", str(tmp_path / "run"), "--tasks", "8", "--json").stdout)


@pytest.mark.slow  # 30 s on 2 cores: outside CI's 10 minutes (pytest -m slow)
def test_peers_benchmark_trains_and_evaluates_a_peer_with_the_protocol(tmp_path):
    pytest.importorskip("sb3_contrib")
    proc = subprocess.run(
        [sys.executable, "benchmarks/peers.py", "--steps", "320", "--envs", "4", "--tasks", "6", "--failmem", "",
         "--train-tasks", "50", "--threads", "1", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=600, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads(proc.stdout.strip().splitlines()[-1])
    peer = doc["agents"]["sb3-lstm"]
    assert peer["env_steps"] >= 320 and len(peer["eval"]["success_by_episode"]) == 5
    assert (tmp_path / "peers.md").read_text().count("| sb3-lstm |") == 1


def test_a_users_env_without_a_teacher_trains_by_the_default_and_says_which_rule(tmp_path):
    """tests/corridor.py, a task written from docs/tasks.md alone (no teacher, no goal label, a hit label):
    it is a TaskEnv with disjoint splits, its optimum is 1/3, 2/3, 1, 1, 1, and ``failmem train --env
    corridor:make`` trains it by the rule for envs without a teacher, its log line naming the rule."""
    import importlib.util

    from failmem.envs.base import check_task_env
    from failmem.recovery import default_recipe

    spec = importlib.util.spec_from_file_location("corridor", ROOT / "tests" / "corridor.py")  # by path: no clash
    corridor = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(corridor)
    env = corridor.make(None, 4)
    check_task_env(env)
    assert len(env.val_tasks) == corridor.NUM_VAL and not hasattr(env, "untried_moves")
    best = corridor.optimal_curve(env.test_tasks)
    assert 0.2 < best[0] < 0.5 and 0.55 < best[1] < 0.8 and best[2:] == [1.0, 1.0, 1.0]
    run = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=f"{ROOT / 'tests'}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    # A process of its own, as a user runs it: the factory it loads is registered in that process only.
    proc = cli("train", "--env", "corridor:make", "--preset", "smoke", "--run-dir", str(run), "--threads", "1", env=env)
    rule = default_recipe("cpu", "corridor:make")
    assert json.loads((run / "config.json").read_text())["recipe"] == rule
    assert f"offers no teacher (the scripted oracle's move, untried_moves), so it trains by the {rule} rule" in (
        proc.stdout
    )
