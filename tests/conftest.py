import contextlib
import io
import os
import subprocess

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

from failmem.envs.gridworld import GridworldConfig, GridworldTasks  # noqa: E402


@pytest.fixture(scope="session")
def small_cfg():
    """A small split: fast to generate, same rules."""
    return GridworldConfig(num_train_tasks=2000, num_test_tasks=300)


@pytest.fixture(scope="session")
def small_tasks(small_cfg):
    return GridworldTasks(small_cfg)


@pytest.fixture(scope="session")
def paper_tasks():
    """The default (paper) splits: 40,000 training tasks, 500 held-out."""
    return GridworldTasks(GridworldConfig())


@pytest.fixture
def plain_and_traced():
    """``run(env, net, tasks, steps, memory, seed)``: the same seeded trials twice through ``run_trials``,
    with a NetAgent that does not and one that does trace (``agent.trace``): (plain, traced)."""
    import torch

    from failmem.algos.agents import NetAgent
    from failmem.trials import run_trials

    def run(env, net, tasks, steps, memory, seed):
        batches = []
        for trace in (False, True):
            agent = NetAgent(net, len(tasks), steps, torch.Generator().manual_seed(seed))
            agent.trace = trace
            batches.append(run_trials(env, agent, tasks, steps, memory))
        return tuple(batches)

    return run


def run_cli(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    """``failmem ARGS`` in this process (``failmem.cli.main``): the same parsing, errors and exit codes as the
    installed command, without a second interpreter importing torch (3 s each on 2 cores). Returns what
    ``subprocess.run(..., capture_output=True, text=True)`` would; ``check`` asserts the exit code is 0. The
    tests of the entry point itself and of a killed process keep a real subprocess."""
    import torch

    from failmem.cli import main

    out, err, threads = io.StringIO(), io.StringIO(), torch.get_num_threads()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in args])
        except SystemExit as exit_:  # --help, or a parser that exits itself
            code = exit_.code if isinstance(exit_.code, int) else 1
        finally:
            torch.set_num_threads(threads)  # --threads of one command does not outlive it
    proc = subprocess.CompletedProcess(["failmem", *map(str, args)], code, out.getvalue(), err.getvalue())
    if check:
        assert code == 0, proc.stderr[-2000:]
    return proc
