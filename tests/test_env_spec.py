"""A built-in env is its module's EnvSpec plus one registry line, and the core config names no env (issue 56).

The test builds a small extra env the way gridworld, miniworld and reacher are built (a settings dataclass,
a factory, its sizes under a preset, registered with ``register_builtin`` before the config is defined, as
the registry's own lines do), in a fresh interpreter, and trains it one rollout through ``failmem train``:
its settings become ``--corridor.*`` flags and a block of config.json, its preset's sizes apply, and having
no teacher it trains by the rule for envs without one.
"""

import json
import subprocess
import sys
import textwrap
from pathlib import Path

from failmem.envs import registry

TESTS = Path(__file__).resolve().parent

SCRIPT = textwrap.dedent(
    '''
    import dataclasses, sys
    sys.path.insert(0, sys.argv[1])
    import numpy as np
    import corridor
    from failmem.envs import registry
    from failmem.envs.adapter import GymTaskAdapter
    from failmem.envs.base import EnvSpec
    from failmem.errors import check_positive

    @dataclasses.dataclass
    class CorridorConfig:
        """The corridor's task splits."""

        num_train_tasks: int = 2000
        """Training tasks."""
        num_test_tasks: int = 200
        """Held-out tasks."""

        def validate(self):
            check_positive({"--corridor.num-train-tasks": self.num_train_tasks})

    def make(cfg, num_envs):
        n, m = cfg.num_train_tasks, cfg.num_test_tasks
        return GymTaskAdapter(corridor.Corridor, num_envs, train_tasks=np.arange(n), test_tasks=np.arange(n, n + m),
                              num_objects=corridor.DOORS, max_episode_steps=corridor.MAX_STEPS)

    registry.register_builtin(EnvSpec(
        name="corridor", settings=CorridorConfig, make=make,
        presets={"smoke": {"corridor.num_test_tasks": 8, "eval.tasks": 8, "ppo.trial_steps": 40}},
    ))
    from failmem.cli import main
    sys.exit(main(sys.argv[2:]))
    '''
)


def _failmem(*args):
    return subprocess.run(
        [sys.executable, "-c", SCRIPT, str(TESTS), *args], capture_output=True, text=True, timeout=300
    )


def test_an_env_built_like_the_built_in_ones_gets_its_flags_its_sizes_and_trains(tmp_path):
    run = tmp_path / "run"
    args = ("--env", "corridor", "--preset", "smoke", "--corridor.num-train-tasks", "40", "--total-steps", "160")
    proc = _failmem("train", *args, "--run-dir", str(run), "--threads", "1")
    assert proc.returncode == 0, proc.stderr[-2000:]
    config = json.loads((run / "config.json").read_text())
    assert config["corridor"] == {"num_train_tasks": 40, "num_test_tasks": 8}  # the flag, and the preset's size
    assert config["ppo"]["num_trials"] == 4  # the preset's size
    assert config["recipe"] == "label-free"  # no teacher: the rule for envs without one, and the log says so
    assert "--env corridor offers no teacher" in proc.stdout
    # the rule's trials of 5 episodes, each at most the env's step limit (its spec's 40-step trials give way)
    assert config["ppo"]["trial_episodes"] == 5 and config["ppo"]["trial_steps"] == 5 * 20
    rows = (run / "progress.csv").read_text().strip().splitlines()
    assert len(rows) >= 2 and int(rows[1].split(",")[0]) <= 4 * 100  # rollouts of 4 trials of at most 100 steps
    assert json.loads((run / "eval.json").read_text())["n_tasks"] == 8
    assert "--corridor.num-train-tasks" in _failmem("train", "--help").stdout


def test_the_core_config_reads_no_env_by_name():
    """config.py, recovery.py, runs.py and the evaluation runner import no env module and read no env's
    settings by name (``cfg.gridworld``): they take every env from the registry."""
    import ast

    src = TESTS.parent / "src" / "failmem"
    modules = {spec.make.__module__ for spec in registry.BUILTIN.values()}
    for path in ("config.py", "recovery.py", "runs.py", "eval/runner.py"):
        tree = ast.parse((src / path).read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute):
                assert node.attr not in registry.BUILTIN, (path, node.lineno, node.attr)
            if isinstance(node, ast.ImportFrom):
                assert node.module not in modules, (path, node.lineno, node.module)
