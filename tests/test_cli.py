"""Every command end to end, as a user types it: in this process (``conftest.run_cli``: the same parser,
errors and exit codes), except one test of the installed entry point itself."""

import json
import shutil
import subprocess
import sys

import pytest
from conftest import run_cli as run

from failmem.cli import main


def test_the_installed_entry_point_runs():
    """The one real interpreter: the console script (or ``python -m failmem.cli``) parses and exits 0 / 2."""
    exe = shutil.which("failmem")
    cmd = [exe] if exe else [sys.executable, "-m", "failmem.cli"]
    ok = subprocess.run([*cmd, "--help"], capture_output=True, text=True, timeout=600)
    assert ok.returncode == 0 and "commands:" in ok.stdout
    bad = subprocess.run([*cmd, "fly"], capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "unknown command" in bad.stderr


def test_eval_oracle_json_reproduces_the_optimal_curve():
    out = json.loads(run("eval", "--agent", "oracle", "--env", "gridworld", "--json").stdout)
    assert out["n_tasks"] == 500 and len(out["success_by_episode"]) == 5
    assert set(out["error_modes"]) == {"Success", "EndDiff", "EndSame", "NoHit"}
    assert out["error_modes"]["Success"] == 1.0
    for k, p in enumerate([1 / 3, 2 / 3, 1, 1, 1]):
        lo, hi = out["success_by_episode_ci95"][k]
        assert lo <= p <= hi
    assert len(out["return_by_episode"]) == 5


def test_eval_oracle_takes_the_envs_settings_and_a_run_refuses_them(tmp_path):
    """--gridworld.num-blocks 5 --episodes 6: the oracle's curve is min(k / 5, 1); a run is evaluated on its own
    config, so the env flags beside a RUN_DIR are refused in one line."""
    five = ("--gridworld.num-blocks", "5", "--episodes", "6")
    out = json.loads(run("eval", "--agent", "oracle", *five, "--json").stdout)
    for k, p in enumerate([0.2, 0.4, 0.6, 0.8, 1, 1]):
        lo, hi = out["success_by_episode_ci95"][k]
        assert lo <= p <= hi
    proc = run("eval", str(tmp_path), "--gridworld.num-blocks", "5", check=False)
    assert proc.returncode == 2 and "the env flags are for a scripted agent" in proc.stderr


def test_eval_random_table(capsys):
    assert main(["eval", "--agent", "random", "--tasks", "20", "--episodes", "2", "--seed", "3"]) == 0
    text = capsys.readouterr().out
    assert "error modes" in text and "20 held-out (test) tasks" in text
    assert main(["eval", "--agent", "random", "--tasks", "5", "--split", "val"]) == 2
    assert "--split val chooses a run's tasks" in capsys.readouterr().err


def test_bench_env_json():
    out = json.loads(
        run(
            "bench",
            "env",
            "--env",
            "gridworld",
            "--cell-px",
            "1",
            "--num-envs",
            "8",
            "--steps",
            "50",
            "--json",
        ).stdout
    )
    assert out["obs_shape"] == [16, 16, 3] and out["env_steps_per_s"] > 0


@pytest.mark.parametrize(
    "args, needle",
    [
        (["eval", "--agent", "nope"], "--agent must be one of oracle, teacher, random"),
        (["eval", "--env", "atari"], "--env must be one of"),
        (["eval", "--tasks", "501"], "--tasks must be between 1 and 500"),
        (["eval", "--episodes", "0"], "--episodes must be positive"),
        (["eval", "--context", "forever"], "--context must be one of episode, trial"),
        (["eval", "--threads", "-1"], "--threads must be zero or positive"),
        (["bench", "env", "--num-envs", "0"], "--num-envs must be positive"),
        (["bench", "env", "--cell-px", "0"], "--gridworld.cell-px must be positive"),
        (["bench"], "bench needs a target"),
        (["fly"], "unknown command"),
    ],
)
def test_bad_input_gets_one_line(args, needle):
    proc = run(*args, check=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr


def test_help():
    assert "commands:" in run("--help").stdout
    assert "--episodes" in run("eval", "--help").stdout
