import dataclasses
import math

import numpy as np
import pytest

from failmem.envs.gridworld import GridworldBatch, GridworldOracle, distance_fields
from failmem.eval.metrics import error_modes, summarize, wilson_interval
from failmem.eval.protocol import EvalConfig, evaluate, evaluate_batch
from failmem.eval.scripted import RandomAgent
from failmem.memory import MemoryBank
from failmem.trials import Outcome, run_trials, write_trials


class Scripted:
    """Replays a fixed action table [T, B]; records what it was shown."""

    def __init__(self, actions):
        self.actions, self.t, self.seen = actions, 0, []

    def start(self, task_ids, memory):
        self.t = 0

    def restart(self, mask, memory, keep_context):
        pass

    def act(self, obs, prev_action, prev_reward, episode_start, info):
        self.seen.append((prev_action.copy(), prev_reward.copy(), episode_start.copy()))
        a = self.actions[self.t]
        self.t += 1
        return a, {"t": np.full(len(a), self.t)}

    def observe(self, reward, done):
        pass


def test_trial_records_episodes_inside_a_trial(small_cfg, small_tasks):
    env = GridworldBatch(small_cfg, 2, small_tasks)
    env.reset(np.array([0, 1]))
    # Slot 0: hand-made layout, goal to the right, trap to the left.
    lay = small_tasks.layouts
    lay_backup = (lay.agent[0].copy(), lay.blocks[0].copy(), lay.goal[0].copy())
    lay.agent[0], lay.blocks[0], lay.goal[0] = [5, 5], [[5, 7], [5, 3], [0, 0]], 0
    try:
        acts = np.array([[1, 1], [1, 0], [0, 1], [0, 0], [0, 2], [2, 2]])  # slot 0: goal in 2, trap in 2, cut
        agent = Scripted(acts)
        batch = run_trials(env, agent, np.array([0, 1]), num_steps=6, memory=[])
    finally:
        lay.agent[0], lay.blocks[0], lay.goal[0] = lay_backup
    assert batch.obs.shape == (6, 2, 64, 64, 3) and batch.actions.shape == (6, 2)
    assert batch.rewards[:, 0].tolist() == [0, 5, 0, -1, 0, 0]
    assert batch.episode_start[:, 0].tolist() == [True, False, True, False, True, False]
    assert batch.episode_index[:, 0].tolist() == [0, 0, 1, 1, 2, 2]
    assert batch.outcome[:, 0].tolist() == [-1, Outcome.SUCCESS, -1, Outcome.TRAP, -1, Outcome.CUT]
    assert batch.hit[:, 0].tolist() == [-1, 0, -1, 1, -1, -1]
    assert batch.states[2, 0].tolist() == [5, 5]  # back at the start after the success
    # The agent saw the previous action and reward, across the episode boundary.
    prev_a = [s[0][0] for s in agent.seen]
    prev_r = [s[1][0] for s in agent.seen]
    assert prev_a == [-1, 1, 1, 0, 0, 0] and prev_r == [0, 0, 5, 0, -1, 0]
    assert batch.prev_actions[:, 0].tolist() == prev_a
    assert batch.extras["t"][:, 0].tolist() == [1, 2, 3, 4, 5, 6]
    assert list(batch.episodes())[:3] == [
        (0, 0, 1, Outcome.SUCCESS),
        (0, 2, 3, Outcome.TRAP),
        (0, 4, 5, Outcome.CUT),
    ]
    slot0 = dataclasses.replace(batch, outcome=batch.outcome[:, :1])  # success, trap, cut
    assert slot0.success_rate() == 0.5 and slot0.success_rate_all() == 1 / 3

    bank = MemoryBank(8, 6, (2,), np.int16)
    failures = sum(o in (Outcome.TRAP, Outcome.TIMEOUT) for *_, o in batch.episodes())
    assert failures >= 1 and write_trials(bank, batch) == failures
    read = bank.read([0])
    assert read.slot_mask[0].sum() == 1
    assert read.states[-2:, 0, 0].tolist() == [[5, 5], [5, 4]] and read.rewards[-1, 0, 0] == -1
    assert any(o == Outcome.CUT for *_, o in batch.episodes())  # the cut episode is not a failure: not offered


def test_banks_written_at_each_episode_end_feed_the_next_episode(small_cfg, small_tasks):
    """With episode_banks, episode k of a trial starts with the failures of its episodes before k (newest
    last, the oldest evicted past N), as in the evaluation protocol; the snapshots are recorded."""
    cfg = dataclasses.replace(small_cfg, max_episode_steps=4)
    env = GridworldBatch(cfg, 6, small_tasks)
    tasks = np.arange(6)
    bank = MemoryBank(3, 2, env.state_space.shape, env.state_space.dtype)
    batch = run_trials(env, RandomAgent(6, 4, seed=1), tasks, 40, [bank.read(tasks, env.render_states)], [bank])
    by_episode = batch.memory_by_episode
    assert len(by_episode) >= 4 and by_episode[0][0] is batch.memory[0]
    checked = 0
    failures_per_trial = []
    for b in range(6):
        failed = []  # the last step of each of this trial's failures so far
        for k, (_, _, last, outcome) in enumerate(e for e in batch.episodes() if e[0] == b):
            snap = by_episode[k][0].index(np.array([b]))
            assert snap.slot_mask[0].sum() == min(3, len(failed))
            if failed:  # the newest stored episode is the trial's last failure, its final step last
                newest, t = snap.slot_mask[0].sum() - 1, failed[-1]
                assert snap.actions[-1, 0, newest] == batch.actions[t, b]
                assert snap.rewards[-1, 0, newest] == batch.rewards[t, b]
                np.testing.assert_array_equal(snap.obs[-1, 0, newest], batch.obs[t, b])
                checked += 1
            if outcome in (Outcome.TRAP, Outcome.TIMEOUT):
                failed.append(last)
        failures_per_trial.append(len(failed))
    assert checked > 10
    # Every failure that ended inside the trial was written once; the oldest were evicted past N = 3.
    assert bank.num_episodes() == sum(min(3, n) for n in failures_per_trial) < sum(failures_per_trial)
    assert write_trials(bank, batch, ended=False) == 0


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(50, 100)
    assert abs(lo - 0.4038) < 1e-3 and abs(hi - 0.5962) < 1e-3
    assert wilson_interval(0, 10)[0] == 0.0


def test_error_modes_hand_built():
    success = np.array(
        [
            [0, 0, 1, 0, 0],  # Success
            [0, 0, 0, 0, 0],  # NoHit
            [0, 0, 0, 0, 0],  # EndSame: trap 1 every time
            [0, 0, 0, 0, 0],  # EndDiff: two traps
            [0, 0, 0, 0, 0],  # EndDiff: a trap and timeouts
        ],
        bool,
    )
    hit = np.array([[1, 2, 0, 0, 0], [-1] * 5, [1] * 5, [1, 2, 1, 2, 1], [-1, 2, -1, -1, -1]])
    assert error_modes(success, hit).tolist() == ["Success", "NoHit", "EndSame", "EndDiff", "EndDiff"]
    s = summarize(success, np.zeros((5, 5)), np.ones((5, 5)), hit)
    assert s["error_modes"] == {"Success": 0.2, "EndDiff": 0.4, "EndSame": 0.2, "NoHit": 0.2}
    assert s["success_by_episode"] == [0, 0, 0.2, 0, 0]
    # Solved within k episodes: cumulative where success by episode is not (task 0 solved at episode 3 only).
    assert s["solved_within"] == [0, 0, 0.2, 0.2, 0.2] and s["solved_within"][-1] == s["error_modes"]["Success"]
    two = summarize(np.array([[1, 0, 0], [0, 1, 1]], bool), np.zeros((2, 3)), np.ones((2, 3)), np.zeros((2, 3), int))
    assert two["success_by_episode"] == [0.5, 0.5, 0.5] and two["solved_within"] == [0.5, 1.0, 1.0]


def test_distance_fields_route_around_blocks():
    blocks = np.array([[[0, 2], [0, 1], [1, 2]]])
    d = distance_fields(blocks, 4)
    assert d[0, 0, 0, 2] == 0
    assert d[0, 0, 0, 3] == 1
    assert d[0, 0, 0, 0] > 4  # must go around blocks 1 and 2
    assert d[0, 0, 0, 1] >= 1 << 20  # another block's cell


def oracle_eval(tasks, cfg, n_tasks, context, banks):
    def env_factory(n):
        return GridworldBatch(cfg, n, tasks)

    return evaluate(
        env_factory,
        lambda n: GridworldOracle(n, cfg.size, cfg.num_blocks),
        EvalConfig(tasks=n_tasks, context=context),
        banks,
        tasks.test_tasks,
    )


@pytest.mark.parametrize("context", ["episode", "trial"])
def test_oracle_reaches_the_optimal_curve(paper_tasks, context):
    """On the 500 test tasks: success by episode [1/3, 2/3, 1, 1, 1] within the binomial 99% interval."""
    from failmem.envs.gridworld import GridworldConfig

    banks = (lambda: [MemoryBank(8, 6, (2,), np.int16)]) if context == "episode" else (lambda: [])
    s = oracle_eval(paper_tasks, GridworldConfig(), 500, context, banks).summary()
    z99 = 2.5758
    for k, p in enumerate([1 / 3, 2 / 3, 1, 1, 1]):
        tol = z99 * math.sqrt(p * (1 - p) / 500)
        assert abs(s["success_by_episode"][k] - p) <= tol, (k, s["success_by_episode"])
    assert s["error_modes"]["Success"] == 1.0


def test_oracle_without_memory_repeats_its_trap(small_cfg, small_tasks):
    """No bank and a wiped context: the oracle cannot learn, so it ends on the same block every episode."""
    s = oracle_eval(small_tasks, small_cfg, 300, "episode", lambda: []).summary()
    assert s["success_by_episode"][0] == s["success_by_episode"][4]
    assert s["error_modes"]["EndSame"] == pytest.approx(1 - s["error_modes"]["Success"])


def test_eval_starts_with_an_empty_bank_and_admits_failures_only(small_cfg, small_tasks):
    env = GridworldBatch(small_cfg, 20, small_tasks)
    bank = MemoryBank(8, 6, (2,), np.int16)
    res = evaluate_batch(
        env, RandomAgent(20, 4, seed=0), small_tasks.test_tasks[:20], [bank], episodes=3, context="episode"
    )
    failures = (~res.success).sum(1)
    assert [bank.count(t) for t in small_tasks.test_tasks[:20]] == failures.tolist()
    assert res.lengths.max() <= small_cfg.max_episode_steps and res.lengths.min() >= 1


def test_trials_of_k_episodes_end_after_the_kth_and_pad_the_rest():
    """run_trials(max_episodes=K): each trial's steps after its K-th episode ended are padding (not valid, no
    reward, no outcome), and the record stops where the last trial ended."""
    from failmem.envs.gridworld import GridworldBatch, GridworldConfig
    from failmem.eval.scripted import RandomAgent
    from failmem.trials import Outcome, run_trials

    env = GridworldBatch(GridworldConfig(size=4, cell_px=1, max_episode_steps=6, num_train_tasks=32), 8)
    batch = run_trials(env, RandomAgent(8, 4, seed=0), env.train_tasks[:8], 60, [], max_episodes=2)
    ended = (batch.outcome != Outcome.NONE) & (batch.outcome != Outcome.CUT)
    for b in range(8):
        ends = np.flatnonzero(ended[:, b])
        assert len(ends) == 2  # 2 episodes of at most 6 steps fit in 60
        assert batch.valid[: ends[1] + 1, b].all() and not batch.valid[ends[1] + 1 :, b].any()
        assert (batch.rewards[ends[1] + 1 :, b] == 0).all()
    assert batch.num_steps == max(np.flatnonzero(ended[:, b])[-1] for b in range(8)) + 1 <= 12
    assert batch.num_valid_steps == sum(np.flatnonzero(ended[:, b])[1] + 1 for b in range(8))


def test_the_end_of_a_trial_of_k_episodes_is_terminal_for_the_advantages():
    """GAE over a padded trial: the step that ends the K-th episode bootstraps from nothing (V = 0 after it),
    whatever value the network put on the padding, and the padding's advantages are 0."""
    import torch

    from failmem.algos.ppo import PPOConfig, RolloutTensors
    from failmem.trials import TrialBatch

    t, b = 4, 1
    valid = np.array([[True], [True], [False], [False]])
    batch = TrialBatch(
        task_ids=np.zeros(b, np.int64), obs=np.zeros((t, b, 2, 2, 3), np.uint8), states=np.zeros((t, b, 2), np.int16),
        actions=np.zeros((t, b), np.int64), prev_actions=np.zeros((t, b), np.int64),
        prev_rewards=np.zeros((t, b), np.float32), rewards=np.array([[0.0], [5.0], [0.0], [0.0]], np.float32),
        episode_start=np.zeros((t, b), bool), episode_index=np.zeros((t, b), np.int16),
        outcome=np.full((t, b), -1, np.int8), hit=np.full((t, b), -1),
        extras={"value": np.array([[1.0], [2.0], [7.0], [9.0]], np.float32), "logprob": np.zeros((t, b), np.float32)},
        valid=valid,
    )  # fmt: skip
    cfg = PPOConfig(gamma=0.5, gae_lambda=1.0)
    data = RolloutTensors.from_batch(batch, cfg, "cpu", share_frames=False)
    # delta_1 = 5 - 2 (nothing after), delta_0 = 0 + 0.5 * 2 - 1; A_0 = delta_0 + 0.5 * delta_1
    torch.testing.assert_close(data.advantages[:, 0], torch.tensor([0.0 + 0.5 * 3.0, 3.0, 0.0, 0.0]))


def _record(outcome, hit, rewards=None):
    """A TrialBatch of the given outcome and hit columns ([T, B]), the other arrays placeholders."""
    from failmem.trials import TrialBatch

    outcome, hit = np.array(outcome, np.int8).T, np.array(hit, np.int64).T  # given per trial, stored [T, B]
    t, b = outcome.shape
    z = np.zeros((t, b))
    return TrialBatch(
        task_ids=np.arange(b), obs=np.zeros((t, b, 1, 1, 3), np.uint8), states=z, actions=z.astype(np.int64),
        prev_actions=z.astype(np.int64), prev_rewards=z.astype(np.float32),
        rewards=np.zeros((t, b), np.float32) if rewards is None else np.array(rewards, np.float32).T,
        episode_start=z.astype(bool), episode_index=z.astype(np.int16), outcome=outcome, hit=hit,
    )  # fmt: skip


def test_avoidable_failures_are_timeouts_repeated_traps_and_failures_after_the_goal_was_found():
    """What --ppo.avoidable-penalty penalises, from the record's outcomes and hits alone: an optimal trial
    (trap 0, trap 1, the goal 2, the goal again) has none."""
    N, S, TR, TO, C = Outcome.NONE, Outcome.SUCCESS, Outcome.TRAP, Outcome.TIMEOUT, Outcome.CUT
    batch = _record(
        outcome=[
            [N, TR, N, TR, N, S, S, C],  # optimal: two traps, then the goal twice
            [TR, N, TR, N, TO, N, N, C],  # trap 0, trap 0 again, a timeout
            [S, N, TR, TO, N, TR, N, N],  # the goal, then a trap, a timeout, another trap: all avoidable
        ],
        hit=[
            [-1, 0, -1, 1, -1, 2, 2, -1],
            [0, -1, 0, -1, -1, -1, -1, -1],
            [1, -1, 0, -1, -1, 2, -1, -1],
        ],
    )
    got = batch.avoidable_failures().T.astype(int).tolist()
    assert got[0] == [0] * 8
    assert got[1] == [0, 0, 1, 0, 1, 0, 0, 0]
    assert got[2] == [0, 0, 1, 1, 0, 1, 0, 0]


def test_the_avoidable_penalty_changes_the_training_returns_only():
    from failmem.algos.ppo import PPOConfig, RolloutTensors

    N, TR = Outcome.NONE, Outcome.TRAP
    batch = _record(outcome=[[TR, N, TR, N]], hit=[[0, -1, 0, -1]], rewards=[[-1, 0, -1, 0]])
    batch.extras = {"value": np.zeros((4, 1), np.float32), "logprob": np.zeros((4, 1), np.float32)}
    cfg = PPOConfig(avoidable_penalty=2.0, gamma=1.0, gae_lambda=1.0)
    data = RolloutTensors.from_batch(batch, cfg, "cpu", share_frames=False)
    assert data.returns[:, 0].tolist() == [-4.0, -3.0, -3.0, 0.0]  # -1 - (1 + 2): the repeat costs 2 more
    assert batch.rewards[:, 0].tolist() == [-1, 0, -1, 0]  # the record keeps the env's rewards
    plain = RolloutTensors.from_batch(batch, PPOConfig(gamma=1.0, gae_lambda=1.0), "cpu", share_frames=False)
    assert plain.returns[:, 0].tolist() == [-2.0, -1.0, -1.0, 0.0]


def test_arrival_counts_count_each_frame_over_the_trials_episodes_and_reset_per_trial():
    """--ppo.novelty-coef's count: how often the trial showed the frame a step leads to before it, across
    its episodes; -1 where the step ends an episode, on the rollout's last step and before padding."""
    N, TR = Outcome.NONE, Outcome.TRAP
    batch = _record(outcome=[[N, TR, N, N, TR, N], [N, N, N, N, N, N]], hit=[[-1, 0, -1, -1, 0, -1]] * 2)
    cells = np.array([[5, 6, 7, 5, 6, 8], [1, 2, 1, 2, 1, 2]]).T  # frame ids [T, B]: trial 0 resets to 5 at t = 2
    batch.episode_start = np.array([[1, 0, 1, 0, 0, 1], [1, 0, 0, 0, 0, 0]], bool).T
    batch.valid = np.array([[1] * 6, [1, 1, 1, 1, 0, 0]], bool).T
    got = batch.arrival_counts(cells).T.tolist()
    # trial 0: 5->6 (new), 6 ends the episode, 7->5 (seen at t=0), 5->6 (seen at t=1), 6 ends, last step
    assert got[0] == [0, -1, 1, 1, -1, -1]
    # trial 1: 1->2 new, 2->1 seen once, 1->2 seen once, 2->1 seen twice; then padding
    assert got[1] == [0, 1, 1, -1, -1, -1]


def test_the_novelty_bonus_rewards_first_visits_until_the_first_success_in_training_only():
    """--ppo.novelty-coef: coef on each step onto a frame the trial has not shown, in episodes that end on an
    object (not in a timeout), none from the trial's first success on; the record keeps the env's rewards."""
    from failmem.algos.ppo import PPOConfig, RolloutTensors, novelty_bonus

    N, S, TR, TO = Outcome.NONE, Outcome.SUCCESS, Outcome.TRAP, Outcome.TIMEOUT
    outcome = [[N, N, TO, N, N, TR, N, N, S, N, N]]
    batch = _record(outcome=outcome, hit=[[-1] * 5 + [0, -1, -1, 2, -1, -1]], rewards=[[0] * 5 + [-1, 0, 0, 5, 0, 0]])
    # a timeout over cells 1 2 3, a trap after 1 4 5, the goal after 1 6 2, then the goal found: 1 7 8
    batch.obs = np.repeat(np.array([1, 2, 3, 1, 4, 5, 1, 6, 2, 1, 7])[:, None, None, None, None], 3, -1)
    batch.obs = batch.obs.astype(np.uint8)
    batch.episode_start[[0, 3, 6, 9], 0] = True
    bonus = novelty_bonus(batch, 0.5)[:, 0]
    assert bonus.tolist() == [0, 0, 0, 0.5, 0.5, 0, 0.5, 0, 0, 0, 0]
    batch.extras = {"value": np.zeros((11, 1), np.float32), "logprob": np.zeros((11, 1), np.float32)}
    cfg = PPOConfig(novelty_coef=0.5, gamma=1.0, gae_lambda=1.0)
    data = RolloutTensors.from_batch(batch, cfg, "cpu", share_frames=False)
    assert data.returns[0, 0].item() == 4 + 1.5
    assert batch.rewards[:, 0].tolist() == [0] * 5 + [-1, 0, 0, 5, 0, 0]


class OneLayout:
    """The task splits of a gridworld with one hand-made layout (task 0 train, task 1 the same, held out)."""

    def __init__(self, agent, blocks, goal):
        from failmem.envs.gridworld import Layouts

        self.layouts = Layouts(
            agent=np.array([agent, agent], np.int16), blocks=np.array([blocks, blocks], np.int16),
            goal=np.array([goal, goal], np.int16),
        )  # fmt: skip
        self.train_tasks, self.test_tasks = np.array([0]), np.array([1])

    def check_task_ids(self, task_ids):
        return np.asarray(task_ids, np.int64)


class EpisodeScript:
    """Plays one action list per episode (the last action repeats), and records what each episode was given:
    the bank snapshot its restart brought and, at its first step, the previous action and reward."""

    def __init__(self, episodes):
        self.episodes, self.k, self.i = episodes, 0, 0
        self.banks, self.first_steps = [], []

    def start(self, task_ids, memory):
        self.k, self.i, self.banks = 0, 0, [memory[0].copy()]

    def restart(self, mask, memory, keep_context):
        self.k, self.i = self.k + 1, 0
        self.banks.append(memory[0].copy())

    def act(self, obs, prev_action, prev_reward, episode_start, info):
        if self.i == 0:
            self.first_steps.append((int(prev_action[0]), float(prev_reward[0]), bool(episode_start[0])))
        moves = self.episodes[min(self.k, len(self.episodes) - 1)]
        a = moves[min(self.i, len(moves) - 1)]
        self.i += 1
        return np.array([a]), {}

    def observe(self, reward, done):
        pass


@pytest.mark.parametrize("context", ["episode", "trial"])
def test_a_scripted_trial_through_the_protocol(context):
    """Five scripted test episodes on one hand-made 6x6 layout, checked by hand: each episode's success,
    length, return and hit; the bank that each episode starts with (empty, then the failures before it,
    newest last, the success not admitted, the last L steps of each); and the previous action and reward at
    each episode's first step (wiped with an episode context, carried with a trial context)."""
    from dataclasses import replace

    from failmem.agent import NO_ACTION
    from failmem.envs.gridworld import GridworldConfig

    left, right, down = 0, 1, 3
    # The agent starts at (0, 0); block 0 (a trap) at (0, 2), block 1 (a trap) at (2, 0), block 2 (the goal) at (3, 3).
    tasks = OneLayout(agent=(0, 0), blocks=[(0, 2), (2, 0), (3, 3)], goal=2)
    cfg = replace(GridworldConfig(), size=6, num_blocks=3, cell_px=1, max_episode_steps=8)
    env = GridworldBatch(cfg, 1, tasks)
    script = EpisodeScript(
        [
            [right, right],  # trap 0 in 2 steps
            [down, down],  # trap 1 in 2 steps
            [left],  # against the wall until the time limit: a timeout of 8 steps
            [right, down, down, down, right, right],  # the goal in 6 steps
            [right, right],  # trap 0 again
        ]
    )
    bank = MemoryBank(8, 3, (2,), np.int16)  # L = 3: the last three steps of each failure
    res = evaluate_batch(env, script, np.array([1]), [bank], episodes=5, context=context)
    assert res.success[0].tolist() == [False, False, False, True, False]
    assert res.lengths[0].tolist() == [2, 2, 8, 6, 2]
    assert res.returns[0].tolist() == [-1.0, -1.0, 0.0, 5.0, -1.0]
    assert res.hit[0].tolist() == [0, 1, -1, 2, 0]
    # The bank each episode started with: its stored failures' hits, oldest first.
    stored = [read.hits[0, read.slot_mask[0]].tolist() for read in script.banks]
    assert stored == [[], [0], [0, 1], [0, 1, -1], [0, 1, -1]]
    # Episode 2's snapshot holds episode 1 whole (2 steps < L): the start cell, then (0, 1), and its -1.
    read = script.banks[1]
    steps = read.step_mask[:, 0, 0]
    assert steps.sum() == 2 and read.states[steps, 0, 0].tolist() == [[0, 0], [0, 1]]
    assert read.rewards[steps, 0, 0].tolist() == [0.0, -1.0]
    # Episode 4's holds the timeout's last 3 of 8 steps, all at the start cell (a move into the wall stays).
    read = script.banks[3]
    slot = int(np.flatnonzero(read.slot_mask[0])[-1])
    steps = read.step_mask[:, 0, slot]
    assert steps.sum() == 3 and read.states[steps, 0, slot].tolist() == [[0, 0]] * 3
    assert bank.count(1) == 4  # four failures in all: the success never entered
    # The previous action and reward at each episode's first step.
    if context == "episode":
        assert script.first_steps == [(NO_ACTION, 0.0, True)] * 5
    else:
        assert script.first_steps == [
            (NO_ACTION, 0.0, True), (right, -1.0, True), (down, -1.0, True), (left, 0.0, True), (right, 5.0, True)
        ]  # fmt: skip
