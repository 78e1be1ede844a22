import os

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
