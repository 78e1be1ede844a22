import numpy as np
import pytest

from failmem.errors import ConfigError
from failmem.memory import MemoryBank
from failmem.memory.bank import pool_by_episode


def episode(n, tag):
    """n steps whose states, actions and rewards all encode (tag, step)."""
    states = np.stack([np.full(n, tag), np.arange(n)], 1).astype(np.int16)
    return states, np.arange(n) % 4, np.full(n, float(tag), np.float32)


def test_capacity_and_fifo_order():
    bank = MemoryBank(capacity=3, length=4, state_shape=(2,), state_dtype=np.int16)
    for tag in range(5):
        assert bank.add(7, *episode(4, tag), success=False)
    read = bank.read([7])
    assert read.slot_mask.tolist() == [[True, True, True]]
    # The two oldest were evicted; the rest come oldest first.
    assert read.states[0, 0, :, 0].tolist() == [2, 3, 4]
    assert bank.count(7) == 3 and bank.num_episodes() == 3


def test_last_l_steps_right_aligned_with_masks():
    bank = MemoryBank(capacity=2, length=6, state_shape=(2,), state_dtype=np.int16)
    bank.add(1, *episode(10, 1), success=False)  # longer than L: keep the last 6 steps
    bank.add(1, *episode(3, 2), success=False)  # shorter: padded at the front
    read = bank.read([1])
    assert read.states.shape == (6, 1, 2, 2)  # [L, B, N, state]
    assert read.states[:, 0, 0, 1].tolist() == [4, 5, 6, 7, 8, 9]
    assert read.step_mask[:, 0, 0].all()
    assert read.step_mask[:, 0, 1].tolist() == [False, False, False, True, True, True]
    assert read.states[3:, 0, 1, 1].tolist() == [0, 1, 2]
    assert (read.states[:3, 0, 1] == 0).all() and (read.rewards[:3, 0, 1] == 0).all()


def test_length_80_keeps_whole_episodes():
    bank = MemoryBank(capacity=8, length=80, state_shape=(2,), state_dtype=np.int16)
    bank.add(0, *episode(80, 3), success=False)
    read = bank.read([0])
    assert read.step_mask[:, 0, 0].sum() == 80 and read.states[:, 0, 0, 1].tolist() == list(range(80))


def test_admission_rules():
    failures = MemoryBank(4, 3, (2,), np.int16, admit="failures")
    successes = MemoryBank(4, 3, (2,), np.int16, admit="successes")
    both = MemoryBank(4, 3, (2,), np.int16, admit="all")
    for success in (False, True, False):
        for bank in (failures, successes, both):
            bank.add(0, *episode(3, int(success)), success=success)
    assert failures.count(0) == 2 and (failures.read([0]).rewards[-1, 0, :2] == 0).all()
    assert successes.count(0) == 1 and successes.read([0]).rewards[-1, 0, 0] == 1
    assert both.count(0) == 3


def test_clear_when_full():
    bank = MemoryBank(2, 3, (2,), np.int16, admit="successes", when_full="clear")
    for tag in range(3):
        bank.add(0, *episode(3, tag), success=True)
    # Full after two; the third clears it first.
    assert bank.count(0) == 1 and bank.read([0]).states[0, 0, 0, 0] == 2


def test_banks_are_per_task_and_lazy():
    bank = MemoryBank(8, 6, (2,), np.int16)
    assert len(bank) == 0 and bank.nbytes() == 0
    bank.add(5, *episode(6, 1), success=False)
    bank.add(9, *episode(6, 2), success=True)  # a success is not admitted: no bank for task 9
    read = bank.read([9, 5, 100])
    assert len(bank) == 1
    assert read.slot_mask.tolist() == [[False] * 8, [True] + [False] * 7, [False] * 8]
    assert not read.step_mask[:, [0, 2]].any()


def test_read_renders_observations():
    bank = MemoryBank(2, 3, (2,), np.int16)
    bank.add(4, *episode(2, 1), success=False)

    def render(task_ids, states):
        out = np.zeros((len(states), 2, 2, 1), np.uint8)
        out[:, 0, 0, 0] = task_ids
        out[:, 1, 1, 0] = states[:, 1] + 10
        return out

    read = bank.read([4, 8], render)
    assert read.obs.shape == (3, 2, 2, 2, 2, 1)  # [L, B, N, H, W, C]
    assert read.obs[1:, 0, 0, 0, 0, 0].tolist() == [4, 4] and read.obs[1:, 0, 0, 1, 1, 0].tolist() == [10, 11]
    assert (read.obs[0] == 0).all() and (read.obs[:, 1] == 0).all()


def paint(task_ids, states):
    """A renderer whose frame encodes (task, state): [M, 2, 2, 3]."""
    out = np.zeros((len(states), 2, 2, 3), np.uint8)
    out[:, 0, 0, 0] = task_ids
    out[:, 0, 1, 1], out[:, 1, 0, 2] = np.asarray(states)[:, 0] % 256, np.asarray(states)[:, 1]
    return out


class Counting:
    def __init__(self):
        self.drawn = 0

    def __call__(self, task_ids, states):
        self.drawn += len(task_ids)
        return paint(task_ids, states)


@pytest.mark.parametrize("when_full", ["evict_oldest", "clear", "clear_successes"])
@pytest.mark.parametrize("frames_mb", [1.0, 300 / 2**20])  # every task's frames, or two tasks' (144 B each)
def test_kept_frames_are_the_frames_drawn_and_stay_within_the_budget(when_full, frames_mb):
    """A bank that keeps its episodes' frames reads the same observations as one that draws every step,
    draws nothing a second time while the frames fit, and holds at most ``frames_mb`` of them."""
    admit = "all" if when_full == "clear_successes" else "failures"
    keeping = MemoryBank(3, 4, (2,), np.int16, admit=admit, when_full=when_full, frames_mb=frames_mb)
    drawing = MemoryBank(3, 4, (2,), np.int16, admit=admit, when_full=when_full)
    count, rng = Counting(), np.random.default_rng(0)
    for _ in range(300):
        task, n = int(rng.integers(0, 6)), int(rng.integers(1, 7))
        states, actions, rewards = episode(n, int(rng.integers(0, 999)))
        success = bool(rng.random() < 0.3)
        for bank in (keeping, drawing):
            bank.add(task, states, actions, rewards, success=success, obs=paint(np.full(n, task), states))
        tasks = rng.integers(0, 6, int(rng.integers(1, 4)))
        np.testing.assert_array_equal(keeping.read(tasks, count).obs, drawing.read(tasks, paint).obs)
        assert keeping.frames_nbytes() <= frames_mb * 2**20
    before = keeping.frames_drawn  # stored steps drawn (not the one frame that tells an empty read's shape)
    keeping.read([1, 2], count), keeping.read([1, 2], count)
    if frames_mb >= 1:
        assert before == 0 and keeping.frames_drawn == 0  # every frame came with its episode
    else:
        assert before > 0 and keeping.frames_drawn - before <= 24  # the first of the two reads at most
    assert drawing.frames_nbytes() == 0 and drawing.frames_drawn > 0  # frames_mb 0 keeps none


def test_kept_frames_are_not_checkpointed_and_are_drawn_again():
    bank = MemoryBank(2, 3, (2,), np.int16, frames_mb=1)
    states, actions, rewards = episode(3, 5)
    bank.add(4, states, actions, rewards, success=False, obs=paint(np.full(3, 4), states))
    copy = MemoryBank(2, 3, (2,), np.int16, frames_mb=1)
    copy.load_state_dict(bank.state_dict())
    count = Counting()
    np.testing.assert_array_equal(copy.read([4], count).obs, bank.read([4], count).obs)
    assert count.drawn == 3  # the copy drew its 3 steps once; the original kept them
    copy.read([4], count)
    assert count.drawn == 3


def test_a_checkpoint_of_float32_states_loads_into_a_float64_bank():
    """The room's states were float32 until 2026-12-21 (float64 now, to draw exactly): old runs resume."""
    old = MemoryBank(2, 3, (3,), np.float32)
    old.add(5, np.full((3, 3), 0.1, np.float32), np.zeros(3), np.zeros(3), success=False)
    new = MemoryBank(2, 3, (3,), np.float64)
    new.load_state_dict(old.state_dict())
    assert new.read([5]).states.dtype == np.float64 and np.allclose(new.read([5]).states[:, 0, 0], 0.1)
    with pytest.raises(ValueError, match="differ"):
        MemoryBank(2, 3, (3,), np.int16).load_state_dict(old.state_dict())


def test_a_bank_keeps_frames_only_on_an_env_that_draws_them():
    from types import SimpleNamespace

    from gymnasium import spaces

    space = spaces.Box(0, 9, (2,), np.int16)
    assert MemoryBank.for_env(SimpleNamespace(state_space=space), 2, 3, frames_mb=64).frames_bytes == 0
    drawn = SimpleNamespace(state_space=space, draws_frames=True)
    assert MemoryBank.for_env(drawn, 2, 3, frames_mb=64).frames_bytes == 64 * 2**20


def test_state_dict_round_trip():
    bank = MemoryBank(3, 4, (2,), np.int16)
    rng = np.random.default_rng(0)
    for _ in range(20):
        bank.add(
            int(rng.integers(0, 5)),
            *episode(int(rng.integers(1, 9)), int(rng.integers(0, 99))),
            success=False,
        )
    copy = MemoryBank(3, 4, (2,), np.int16)
    copy.load_state_dict(bank.state_dict())
    a, b = bank.read(np.arange(6)), copy.read(np.arange(6))
    for name in ("states", "actions", "rewards", "step_mask", "slot_mask"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    # Later writes continue the same FIFO.
    for bk in (bank, copy):
        bk.add(2, *episode(4, 123), success=False)
    np.testing.assert_array_equal(bank.read([2]).states, copy.read([2]).states)
    with pytest.raises(ValueError, match="differ"):
        MemoryBank(4, 4, (2,), np.int16).load_state_dict(bank.state_dict())


def test_bad_settings_name_the_option():
    # admit and when_full are an agent's (AgentSpec.banks), not flags: a programming error names the argument.
    with pytest.raises(ValueError, match="MemoryBank's admit must be one of failures, successes, all"):
        MemoryBank(8, 6, (2,), np.int16, admit="some")
    with pytest.raises(ValueError, match="MemoryBank's when_full must be one of"):
        MemoryBank(8, 6, (2,), np.int16, when_full="keep")
    with pytest.raises(ConfigError, match="--memory.capacity"):
        MemoryBank(0, 6, (2,), np.int16)
    with pytest.raises(ConfigError, match="--memory.frames-mb"):
        MemoryBank(8, 6, (2,), np.int16, frames_mb=-1)


def test_paper_scale_fits_in_ram():
    """40,000 tasks x 8 episodes x 6 steps: the bank stores agent cells, not 23 GB of pixels."""
    bank = MemoryBank(8, 6, (2,), np.int16)
    for task in range(40_000):
        for tag in range(8):
            bank.add(task, *episode(6, tag), success=False)
    assert bank.num_episodes() == 320_000
    assert bank.nbytes() < 50e6


def test_pool_by_episode_keeps_each_snapshot_as_a_multiset():
    """Successive snapshots share episodes (stored once in the pool); an episode stored twice stays twice."""
    bank = MemoryBank(3, 2, (1,), np.int16)
    ep = lambda v: (np.full((2, 1), v), np.array([0, 1]), np.array([0.0, -1.0]))  # noqa: E731
    reads = [bank.read([7, 8])]
    for v in (1, 1, 2, 3):  # task 7 stores 1, 1 (a repeated failure), then 2 and 3 (evicting the 1s)
        bank.add(7, *ep(v), success=False)
        reads.append(bank.read([7, 8]))
    pool, visible = pool_by_episode(reads)
    assert visible.shape == (5, 2, pool.slot_mask.shape[1])
    assert visible[:, 0].sum(1).tolist() == [0, 1, 2, 3, 3] and not visible[:, 1].any()
    assert pool.slot_mask[0].sum() == 4  # 1, the second 1, 2, 3
    for k, read in enumerate(reads):
        got = sorted(int(pool.states[-1, 0, p, 0]) for p in np.flatnonzero(visible[k, 0]))
        want = sorted(int(read.states[-1, 0, n, 0]) for n in np.flatnonzero(read.slot_mask[0]))
        assert got == want


def test_clear_successes_when_full_keeps_the_failures_in_order():
    """Memory S&F Mix (paper 3.4): when the one bank is full, its successes are cleared."""
    bank = MemoryBank(4, 3, (2,), np.int16, admit="all", when_full="clear_successes")
    for tag, success in [(1, False), (2, True), (3, False), (4, True)]:
        bank.add(0, *episode(3, tag), success=success, hit=tag)
    bank.add(0, *episode(3, 5), success=False, hit=5)  # full: both successes go, the failures stay
    read = bank.read([0])
    assert bank.count(0) == 3 and read.states[-1, 0, :3, 0].tolist() == [1, 3, 5]
    assert read.hits[0].tolist() == [1, 3, 5, -1]
    for tag in (6, 7):
        bank.add(0, *episode(3, tag), success=False)
    # Full of failures only: the oldest is evicted, as FIFO would.
    assert bank.read([0]).states[-1, 0, :, 0].tolist() == [3, 5, 6, 7]
    again = MemoryBank(4, 3, (2,), np.int16, admit="all", when_full="clear_successes")
    again.load_state_dict(bank.state_dict())
    assert again.read([0]).states[-1, 0, :, 0].tolist() == [3, 5, 6, 7]
