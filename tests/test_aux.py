"""The auxiliary heads of --ppo.goal-coef, --ppo.hit-coef and --ppo.path-coef: their labels, their losses,
and that they leave the policy's function alone."""

from collections import deque

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from failmem.algos.agents import NetAgent, agent_spec, make_banks, make_policy
from failmem.algos.labels import check_heads, path_labels
from failmem.algos.labels import goal_shown as shown_the_goal
from failmem.algos.losses import aux_losses, distil_loss, label_distil_loss
from failmem.algos.ppo import PPO, PPOConfig, RolloutTensors
from failmem.config import TrainConfig, preset, validate
from failmem.envs.gridworld import MOVES, GridworldBatch, GridworldConfig
from failmem.errors import ConfigError
from failmem.memory.bank import MemoryBank, pool_by_episode
from failmem.models.policy import MemoryTensors, ModelConfig
from failmem.trials import Outcome, run_trials, write_trials

TINY = ModelConfig(cnn_dim=32, embed_dim=16, tc_filters=4, attn_key=8, attn_value=8, heads=2, hidden=32)


def test_the_bank_keeps_each_episodes_hit_through_eviction_and_checkpoints():
    bank = MemoryBank(capacity=2, length=3, state_shape=(2,), state_dtype=np.int16)
    for hit in (0, 2, 1):  # the third evicts the first
        bank.add(7, np.zeros((4, 2), np.int16), np.zeros(4), np.zeros(4), success=False, hit=hit)
    bank.add(7, np.zeros((2, 2), np.int16), np.zeros(2), np.zeros(2), success=True, hit=2)  # not admitted
    read = bank.read(np.array([7, 8]))
    assert read.hits.tolist() == [[2, 1], [-1, -1]]  # oldest first; an empty bank reads -1
    again = MemoryBank(capacity=2, length=3, state_shape=(2,), state_dtype=np.int16)
    again.load_state_dict(bank.state_dict())
    assert again.read(np.array([7])).hits.tolist() == [[2, 1]]
    old = bank.state_dict()
    old.pop("hits")  # a checkpoint from before the banks kept hits
    again.load_state_dict(old)
    assert again.read(np.array([7])).hits.tolist() == [[-1, -1]]


def test_pool_by_episode_carries_the_hits_of_its_slots():
    bank = MemoryBank(capacity=4, length=2, state_shape=(2,), state_dtype=np.int16)
    first = bank.read(np.array([0]))
    bank.add(0, np.ones((2, 2), np.int16), np.zeros(2), np.zeros(2), success=False, hit=1)
    second = bank.read(np.array([0]))
    bank.add(0, 2 * np.ones((2, 2), np.int16), np.zeros(2), np.zeros(2), success=False, hit=-1)
    third = bank.read(np.array([0]))
    pool, visible = pool_by_episode([first, second, third])
    assert pool.hits[0, pool.slot_mask[0]].tolist() == [1, -1]
    assert visible[:, 0].sum(1).tolist() == [0, 1, 2]


def _rollout(write: str):
    torch.manual_seed(0)
    cfg = GridworldConfig(size=4, cell_px=1, num_train_tasks=50, num_test_tasks=10, max_episode_steps=8)
    env = GridworldBatch(cfg, 4)
    spec = agent_spec("memory")
    banks = make_banks(spec, env, 8, 4)
    net = make_policy(spec, env, TINY, 24, 4, goal_classes=3, hit_classes=4, path_head=True, reach_classes=3)
    gen = torch.Generator().manual_seed(0)
    tasks = np.array([0, 1, 2, 3])
    for _ in range(2):
        memory = [bank.read(tasks, env.render_states) for bank in banks]
        episode_banks = banks if write == "episode" else None
        batch = run_trials(env, NetAgent(net, 4, 24, gen), tasks, 24, memory, episode_banks=episode_banks)
        for bank in banks:
            write_trials(bank, batch, ended=write != "episode")
    return env, net, batch


@pytest.mark.parametrize("write", ["trial", "episode"])
def test_the_labels_are_the_envs_goal_and_the_stored_episodes_hits(write):
    env, net, batch = _rollout(write)
    assert batch.goal.tolist() == env.tasks.layouts.goal[batch.task_ids].tolist()
    data = RolloutTensors.from_batch(batch, PPOConfig(), "cpu")
    mem = data.memory[0]
    assert mem.slot_mask.any()
    stored = mem.hits[mem.slot_mask]
    # Only failures enter: a trap's index (0..2, never the goal) or -1 for a timeout.
    goals = data.goal[:, None].expand_as(mem.hits)[mem.slot_mask]
    assert ((stored == -1) | ((stored >= 0) & (stored < 3) & (stored != goals))).all()
    assert (mem.hits[~mem.slot_mask] == -1).all()
    traps = (batch.outcome == Outcome.TRAP).sum()
    assert traps > 0 and (stored >= 0).any()


def test_aux_losses_are_masked_cross_entropies():
    t, b, n, x = 5, 3, 4, 3
    gen = torch.Generator().manual_seed(0)
    goal_logits = torch.randn(t, b, x, generator=gen)
    hit_logits = torch.randn(n, b, x + 1, generator=gen)
    goal = torch.tensor([0, 2, 1])
    hits = torch.tensor([[1, -1, 0, 0], [2, 0, 0, 0], [0, 0, 0, 0]])
    slot_mask = torch.tensor([[True, True, False, False], [True, False, False, False], [False] * 4])
    mem = MemoryTensors(None, None, None, None, slot_mask, hits=hits)
    out = aux_losses({"goal": goal_logits, "hit": [hit_logits]}, goal, [mem])
    expect_goal = F.cross_entropy(goal_logits.reshape(-1, x), goal.repeat(t))
    torch.testing.assert_close(out["goal_loss"], expect_goal)
    # Three stored episodes: (b0, slot0) hit 1, (b0, slot1) a timeout -> class 3, (b1, slot0) hit 2.
    rows = [(0, 0, 1), (0, 1, 3), (1, 0, 2)]
    expect_hit = sum(F.cross_entropy(hit_logits[s, j][None], torch.tensor([c])) for j, s, c in rows) / 3
    torch.testing.assert_close(out["hit_loss"], expect_hit)
    none = aux_losses(
        {"hit": [hit_logits]}, None, [MemoryTensors(None, None, None, None, slot_mask & False, hits=hits)]
    )
    assert none["hit_loss"].item() == 0.0 and none["hit_acc"].item() == 0.0


def test_the_heads_leave_the_policy_and_the_cached_step_unchanged():
    env, net, batch = _rollout("trial")
    data = RolloutTensors.from_batch(batch, PPOConfig(), "cpu", share_frames=False)
    args = (data.obs, data.prev_actions, data.prev_rewards, data.episode_start, data.memory)
    with torch.no_grad():
        logits, values = net(*args)
        logits2, values2, heads = net(*args, aux=True)
    assert torch.equal(logits, logits2) and torch.equal(values, values2)
    assert heads["goal"].shape == (24, 4, 3) and heads["hit"][0].shape == (8, 4, 4)
    assert heads["path"].shape == (24, 4, 4) and heads["reach"].shape == (24, 4, 3, 4)
    # The rollout's log-probabilities (the cached step) are the full pass's: the first ratio is 1.
    ppo = PPO(net, PPOConfig(epochs=1, minibatch_trials=4, goal_coef=0.5, hit_coef=0.5, path_coef=0.5))
    moves = path_labels(env, batch, "goal", own_record=False)
    data = RolloutTensors.from_batch(batch, ppo.cfg, "cpu", path_moves=moves)
    stats = ppo.update(data, torch.Generator().manual_seed(0))
    assert stats["first_ratio_dev"] < 1e-5
    assert 0 < stats["goal_loss"] and 0 <= stats["goal_acc"] <= 1 and stats["hit_loss"] > 0
    assert 0 < stats["path_loss"] and 0 <= stats["path_acc"] <= 1
    with pytest.raises(ValueError, match="path head"):  # a label the env did not give is an error, not a 0
        ppo.update(RolloutTensors.from_batch(batch, ppo.cfg, "cpu"), torch.Generator().manual_seed(0))


def _walk_lengths(blocks: np.ndarray, goal: int, size: int) -> np.ndarray:
    """Breadth-first search from the goal over free cells (the other blocks are walls): int [W, W], -1 where
    the goal cannot be reached and on the traps."""
    dist = np.full((size, size), -1)
    traps = {tuple(c) for k, c in enumerate(blocks) if k != goal}
    dist[tuple(blocks[goal])] = 0
    queue = deque([tuple(blocks[goal])])
    while queue:
        r, c = queue.popleft()
        for dr, dc in MOVES:
            n = (r + dr, c + dc)
            if 0 <= n[0] < size and 0 <= n[1] < size and dist[n] < 0 and n not in traps:
                dist[n] = dist[r, c] + 1
                queue.append(n)
    return dist


def test_the_goal_label_is_the_first_steps_of_the_shortest_walks_to_the_goal():
    """The path head's label against a breadth-first search, on every free cell of 30 tasks (walls
    included: a move off the grid stays put and is never on a shortest walk)."""
    size = 6
    env = GridworldBatch(GridworldConfig(size=size, cell_px=1, num_train_tasks=30, num_test_tasks=5), 30)
    lay, tasks = env.tasks.layouts, np.arange(30)
    cells = np.stack(np.meshgrid(np.arange(size), np.arange(size), indexing="ij"), -1).reshape(-1, 1, 2)
    moves = env.untried_moves(tasks, np.broadcast_to(cells, (size * size, 30, 2)), shown_the_goal(lay.goal[tasks], 3))
    checked = 0
    for b in tasks:
        dist = _walk_lengths(lay.blocks[b], int(lay.goal[b]), size)
        for i, (r, c) in enumerate(cells[:, 0]):
            want = np.zeros(len(MOVES), bool)
            if dist[r, c] > 0:
                for a, (dr, dc) in enumerate(MOVES):
                    n = (min(max(r + dr, 0), size - 1), min(max(c + dc, 0), size - 1))
                    want[a] = dist[n] == dist[r, c] - 1
                assert want.any()
                checked += 1
            assert moves[i, b].tolist() == want.tolist(), (b, r, c)
    assert checked > 25 * 30


def test_the_path_loss_is_minus_the_log_probability_of_the_set_of_shortest_moves():
    gen = torch.Generator().manual_seed(0)
    logits = torch.randn(2, 3, 4, generator=gen)
    moves = torch.zeros(2, 3, 4, dtype=torch.bool)
    moves[0, 0, 1] = True  # one shortest move
    moves[0, 1, [0, 3]] = True  # two
    moves[1, 2, :] = True  # every move
    # (0, 2), (1, 0) and (1, 1): on a block or cut off from the goal, no label
    out = aux_losses({"path": logits}, None, [], moves)
    p = torch.softmax(logits, -1)
    expect = -(p[0, 0, 1].log() + (p[0, 1, 0] + p[0, 1, 3]).log() + p[1, 2].sum().log()) / 3
    torch.testing.assert_close(out["path_loss"], expect)
    top = logits.argmax(-1)
    right = int(top[0, 0] == 1) + int(top[0, 1] in (0, 3)) + 1
    torch.testing.assert_close(out["path_acc"], torch.tensor(right / 3))


def test_the_distillation_is_the_kl_from_the_path_head_to_the_policy_on_the_labelled_steps():
    gen = torch.Generator().manual_seed(1)
    policy = torch.randn(2, 3, 4, generator=gen, requires_grad=True)
    head = torch.randn(2, 3, 4, generator=gen, requires_grad=True)
    valid = torch.tensor([[True, False, True], [False, True, True]])
    loss = distil_loss(policy, head, valid)
    p, q = torch.softmax(head, -1), torch.softmax(policy, -1)
    kl = (p * (p.log() - q.log())).sum(-1)  # KL(head || policy) at each step
    torch.testing.assert_close(loss, kl[valid].mean())
    loss.backward()
    assert head.grad is None  # the head is the teacher: no gradient reaches it
    assert policy.grad[~valid].abs().max() == 0 and policy.grad[valid].abs().max() > 0
    same = distil_loss(head.detach(), head.detach(), valid)  # a policy that is the head: nothing to learn
    torch.testing.assert_close(same, torch.tensor(0.0), atol=1e-6, rtol=0)
    assert distil_loss(policy, head, torch.zeros_like(valid)) == 0  # no labelled step: no loss


def test_the_label_distillation_is_the_policys_log_probability_of_the_labelled_moves():
    """--ppo.distil-from label (DAgger): -log of the policy's probability summed over each step's labelled
    moves, on the labelled steps only; zero for a policy that puts all its mass on them."""
    gen = torch.Generator().manual_seed(2)
    policy = torch.randn(2, 3, 4, generator=gen, requires_grad=True)
    moves = torch.zeros(2, 3, 4, dtype=torch.bool)
    moves[0, 0, [1, 3]] = True
    moves[1, 2, 0] = True  # step (0, 1) and others: no label
    loss = label_distil_loss(policy, moves)
    p = torch.softmax(policy, -1)
    expected = -(torch.log(p[0, 0, 1] + p[0, 0, 3]) + torch.log(p[1, 2, 0])) / 2
    torch.testing.assert_close(loss, expected)
    loss.backward()
    valid = moves.any(-1)
    assert policy.grad[~valid].abs().max() == 0 and policy.grad[valid].abs().max() > 0
    sure = torch.where(moves, torch.tensor(30.0), torch.tensor(-30.0))
    torch.testing.assert_close(label_distil_loss(sure, moves), torch.tensor(0.0), atol=1e-6, rtol=0)
    assert label_distil_loss(policy, torch.zeros_like(moves)) == 0


def test_the_label_distillation_needs_a_label_the_agents_inputs_determine():
    ppo = PPOConfig(path_coef=0.5, distil_coef=0.5, distil_from="label", path_target="goal")
    with pytest.raises(ConfigError, match="--ppo.distil-from label .* --ppo.path-target untried"):
        ppo.validate()
    with pytest.raises(ConfigError, match="--ppo.distil-from"):
        PPOConfig(distil_from="teacher").validate()
    PPOConfig(path_coef=0.5, distil_coef=0.5, distil_from="label", path_target="untried").validate()


def test_the_ppo_loss_adds_the_weighted_distillation_and_a_run_logs_it(tmp_path):
    """--ppo.distil-coef end to end: the trainer logs the KL, and on one rollout the loss with the weight c is
    the loss without it plus c times the KL (the head is the same teacher either way)."""
    import csv
    from dataclasses import replace

    from failmem.config import preset
    from failmem.train import Trainer

    cfg = replace(preset("smoke"), run_dir=tmp_path / "run", threads=1)
    cfg = replace(cfg, ppo=replace(cfg.ppo, path_coef=0.5, path_target="untried", distil_coef=2.0))
    trainer = Trainer(cfg, quiet=True)
    trainer.run()
    rows = list(csv.DictReader(open(tmp_path / "run" / "progress.csv")))
    assert len(rows) == 2 and all(float(r["distil_loss"]) > 0 for r in rows)
    batch = trainer.collect()
    data = RolloutTensors.from_batch(batch, cfg.ppo, trainer.device, path_moves=trainer.path_labels(batch))
    idx = torch.arange(batch.num_trials)
    with_it, stats = trainer.ppo.loss(data, idx)
    trainer.ppo.cfg = replace(cfg.ppo, distil_coef=0.0)
    without, plain = trainer.ppo.loss(data, idx)
    assert "distil_loss" not in plain
    torch.testing.assert_close(with_it, without + 2.0 * stats["distil_loss"])
    trainer.ppo.cfg = replace(cfg.ppo, distil_from="label")  # DAgger: the label, not the head, is the target
    by_label, label_stats = trainer.ppo.loss(data, idx)
    torch.testing.assert_close(by_label, without + 2.0 * label_stats["distil_loss"])
    assert not torch.isclose(label_stats["distil_loss"], stats["distil_loss"])


def test_act_by_head_makes_the_net_act_by_the_path_head_or_both():
    """benchmarks/act_by_head.py swaps the logits the net acts by, and nothing else."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from act_by_head import act_by

    env, net, batch = _rollout("trial")
    data = RolloutTensors.from_batch(batch, PPOConfig(), "cpu", share_frames=False)
    args = (data.obs, data.prev_actions, data.prev_rewards, data.episode_start, data.memory)
    with torch.no_grad():
        logits, values, heads = net(*args, aux=True)
        act_by(net, "path")
        by_path, values_path = net(*args)
        act_by(net, "both")
        by_both, _ = net(*args)
    torch.testing.assert_close(by_path, heads["path"])
    assert torch.equal(values_path, values) and not torch.allclose(by_path, logits)
    torch.testing.assert_close(by_both, torch.log_softmax(logits, -1) + torch.log_softmax(heads["path"], -1))


def test_the_traced_goal_probabilities_are_the_full_passs_goal_head(plain_and_traced):
    """``failmem eval --trace`` records the goal head's belief at every step (goal_probs): the cached step's
    numbers are the full pass's, and tracing leaves the actions alone."""
    env, net, batch = _rollout("trial")
    plain, traced = plain_and_traced(env, net, batch.task_ids, 24, batch.memory, seed=3)
    assert np.array_equal(plain.actions, traced.actions) and "goal_probs" not in plain.extras
    data = RolloutTensors.from_batch(traced, PPOConfig(), "cpu", share_frames=False)
    with torch.no_grad():
        _, _, heads = net(data.obs, data.prev_actions, data.prev_rewards, data.episode_start, data.memory, aux=True)
    probs = torch.as_tensor(traced.extras["goal_probs"])
    assert probs.shape == (24, 4, 3)
    torch.testing.assert_close(probs, torch.softmax(heads["goal"], -1), rtol=1e-4, atol=1e-5)


def test_the_hit_head_learns_to_read_which_block_failed():
    """Supervised on the hit loss alone, the memory reader's v_tau comes to tell the failed block: the
    check that the label is readable from what the bank stores (the last frame before the move, the move
    and its -1)."""
    torch.manual_seed(0)
    cfg = GridworldConfig(size=6, cell_px=1, num_train_tasks=200, num_test_tasks=10, max_episode_steps=30)
    env = GridworldBatch(cfg, 32)
    spec = agent_spec("memory")
    banks = make_banks(spec, env, 4, 3)
    net = make_policy(spec, env, TINY, 30, 3, hit_classes=4)
    gen = torch.Generator().manual_seed(0)
    rng = np.random.default_rng(0)
    for _ in range(3):  # fill the banks of some tasks with random failures
        tasks = rng.choice(200, 32, replace=False)
        memory = [bank.read(tasks, env.render_states) for bank in banks]
        batch = run_trials(env, NetAgent(net, 32, 30, gen), tasks, 30, memory)
        write_trials(banks[0], batch)
    tasks = np.array([t for t in range(200) if banks[0].count(t)][:64])
    mem = MemoryTensors.from_read(banks[0].read(tasks, env.render_states), "cpu")
    labels = mem.hits[mem.slot_mask]
    majority = max((labels == c).float().mean().item() for c in range(-1, 3))
    assert len(labels) > 100 and majority < 0.5  # no class alone gets near the bar below
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    first = None
    for _ in range(150):
        trajs, _ = net.embed_memory([mem])
        out = aux_losses({"hit": [net.recovery.hit(trajs[0])]}, None, [mem])
        first = out["hit_acc"].item() if first is None else first
        opt.zero_grad()
        out["hit_loss"].backward()
        opt.step()
    assert out["hit_acc"].item() > 0.9 > first


def test_bad_aux_options_are_one_line_errors():
    cfg = preset("smoke")
    with pytest.raises(ConfigError, match="--ppo.goal-coef"):
        validate(TrainConfig(**{**cfg.__dict__, "ppo": PPOConfig(goal_coef=-1.0)}))
    from failmem.train import Trainer

    ppo = PPOConfig(num_trials=4, trial_steps=20, minibatch_trials=2, hit_coef=0.5)
    bad = TrainConfig(**{**cfg.__dict__, "agent": "snail", "ppo": ppo})
    with pytest.raises(ConfigError, match="--ppo.hit-coef.*--agent snail"):
        Trainer(bad, quiet=True)
    with pytest.raises(ConfigError, match="--ppo.path-coef"):
        validate(TrainConfig(**{**cfg.__dict__, "ppo": PPOConfig(path_coef=-0.5)}))
    with pytest.raises(ConfigError, match="--ppo.distil-coef"):
        validate(TrainConfig(**{**cfg.__dict__, "ppo": PPOConfig(distil_coef=-0.1)}))
    with pytest.raises(ConfigError, match="--ppo.distil-coef 0.5 .*needs the path head.*--ppo.path-coef"):
        validate(TrainConfig(**{**cfg.__dict__, "ppo": PPOConfig(distil_coef=0.5)}))
    with pytest.raises(ConfigError, match="--ppo.path-target.*goal.*untried"):
        validate(TrainConfig(**{**cfg.__dict__, "ppo": PPOConfig(path_target="oracle")}))
    with pytest.raises(ConfigError, match=r"--ppo.reach-discount must lie in \(0, 1\] \(got 0.0"):
        validate(TrainConfig(**{**cfg.__dict__, "ppo": PPOConfig(reach_discount=0.0)}))
    from failmem.algos.agents import policy_for

    class NoWalks:  # an env that names its objects but offers no teacher
        num_objects = 3

    with pytest.raises(ConfigError, match="--ppo.path-coef needs an env that offers a teacher"):
        bad = TrainConfig(**{**cfg.__dict__, "ppo": PPOConfig(path_coef=0.5)})
        policy_for(bad, agent_spec("memory"), NoWalks(), "episode")


def test_the_failure_probe_shows_the_oracle_a_trap_it_then_avoids():
    """The scripted oracle reads its bank: shown a failure on trap k, it never ends its first episode on k;
    shown a failure on every trap, it goes to the goal; with an empty bank it walks to the nearest block,
    which is sometimes k."""
    from failmem.envs.gridworld import GridworldOracle
    from failmem.report.probe import failure_probe, teacher_walks

    cfg = GridworldConfig(size=8, cell_px=1, num_train_tasks=50, num_test_tasks=40)
    env = GridworldBatch(cfg, 16)
    lay = env.tasks.layouts
    tasks = np.asarray(env.test_tasks)
    walks, goal = teacher_walks(env, tasks, 80)
    np.testing.assert_array_equal(goal, lay.goal[tasks])
    assert len(walks) == 2 * len(tasks)  # every trap of every task reached (the goal is read, not walked to)
    assert all(k != lay.goal[t] for t, k in walks)
    for (t, k), (states, actions, rewards) in walks.items():  # a shortest walk from the start onto block k
        end = states[-1] + MOVES[actions[-1]]
        assert (end == lay.blocks[t, k]).all() and (states[0] == lay.agent[t]).all()
        assert len(actions) == _walk_lengths(lay.blocks[t], k, 8)[tuple(lay.agent[t])]  # breadth-first search
        assert rewards[-1] == -1.0 and not rewards[:-1].any()
    out = failure_probe(
        env,
        lambda n: GridworldOracle(n, 8, 3),
        lambda: [MemoryBank.for_env(env, 8, 6)],
        np.asarray(env.test_tasks),
        80,
    )
    assert out["shown"]["episodes"] == out["empty"]["episodes"] == 80
    assert out["shown"]["on_shown"] == 0.0 and out["empty"]["on_shown"] > 0.2
    assert out["shown"]["on_goal"] > out["empty"]["on_goal"]
    assert out["shown"]["no_hit"] == out["empty"]["no_hit"] == 0.0
    assert out["all"]["episodes"] == 80 and out["all"]["on_goal"] == 1.0 and out["walks_missed"] == 0
    # shown the trap its empty-bank walk ends on, it never goes back there: it ends on another block
    own = out["shown_own"]
    assert own["episodes"] == round(out["empty"]["on_shown"] * 80) > 0
    assert own["on_shown"] == 0.0 and own["on_goal"] + own["on_other"] == 1.0
    # an oracle that never sees the failure (its bank admits successes only) walks there again every time
    blind = failure_probe(
        env,
        lambda n: GridworldOracle(n, 8, 3),
        lambda: [MemoryBank.for_env(env, 8, 6, admit="successes")],
        np.asarray(env.test_tasks),
        80,
    )
    assert blind["shown_own"]["episodes"] == own["episodes"] and blind["shown_own"]["on_shown"] == 1.0


def test_a_restart_embeds_only_the_episodes_new_to_a_bank():
    """A success leaves the failure bank as it was, and a failure added to a full bank only shifts the
    others (FIFO): NetAgent.restart embeds just the new episodes, and the state it reaches (the vectors of
    the stored slots, the slot masks and the next step's outputs) equals embedding every bank again."""
    torch.manual_seed(0)
    env = GridworldBatch(GridworldConfig(size=4, cell_px=1, num_train_tasks=50, num_test_tasks=10), 4)
    net = make_policy(agent_spec("memory"), env, TINY, 24, 4)
    bank = MemoryBank.for_env(env, 3, 4)
    tasks = np.array([0, 1, 2, 3])
    for t in tasks:
        for e in range(3 if t == 2 else 1):  # task 2's bank is full
            bank.add(t, np.full((2, 2), e, np.int16), [0, 1], [0.0, -1.0], False, hit=0)
    agent = NetAgent(net, 4, 24, deterministic=True)
    agent.start(tasks, [bank.read(tasks, env.render_states)])
    embedded = []
    original = net.embed_bank
    net.embed_bank = lambda i, mem: (embedded.append(mem.step_mask.shape[1:]), original(i, mem))[1]
    mask = np.array([True, True, True, False])
    bank.add(1, np.ones((3, 2), np.int16), [2, 2, 3], [0.0, 0.0, -1.0], False, hit=2)  # a second episode
    bank.add(2, np.ones((3, 2), np.int16), [2, 2, 3], [0.0, 0.0, -1.0], False, hit=2)  # evicts the oldest
    reads = [bank.read(tasks[mask], env.render_states)]
    agent.restart(mask, reads, keep_context=True)
    assert embedded == [(1, 2)]  # tasks 1 and 2: one new episode each, in one batch
    full = NetAgent(net, 4, 24, deterministic=True)
    full.start(tasks, [bank.read(tasks, env.render_states)])
    stored = full.state.slot_mask[0].T  # [N, B]
    assert torch.equal(agent.state.slot_mask[0], full.state.slot_mask[0])
    torch.testing.assert_close(agent.state.traj[0][stored], full.state.traj[0][stored], rtol=1e-5, atol=1e-6)
    obs, _ = env.reset(tasks)
    args = (np.zeros(4, np.int64), np.zeros(4, np.float32), np.ones(4, bool), {})
    mine, theirs = agent.act(obs, *args)[1], full.act(obs, *args)[1]
    np.testing.assert_allclose(mine["logprob"], theirs["logprob"], rtol=1e-5, atol=1e-6)
    before = len(embedded)
    agent.restart(mask, reads, keep_context=True)  # nothing changed: nothing is embedded
    assert len(embedded) == before


@pytest.mark.parametrize("target", ["goal", "untried"])
def test_a_run_with_the_path_head_logs_its_loss_and_accuracy(tmp_path, target):
    """--ppo.path-coef end to end: the trainer asks the env for each rollout's labels and logs the head."""
    import csv
    from dataclasses import replace

    from failmem.config import preset
    from failmem.train import Trainer

    cfg = replace(preset("smoke", recipe="paper"), run_dir=tmp_path / "run", threads=1)
    cfg = replace(cfg, ppo=replace(cfg.ppo, path_coef=0.5, path_target=target))
    Trainer(cfg, quiet=True).run()
    rows = list(csv.DictReader(open(tmp_path / "run" / "progress.csv")))
    assert len(rows) == 2 and all(float(r["path_loss"]) > 0 and 0 <= float(r["path_acc"]) <= 1 for r in rows)
    assert rows[0]["goal_loss"] == ""  # the other heads stay off


@pytest.mark.parametrize("train_context, own", [("agent", True), ("trial", True), ("episode", False)])
def test_the_untried_label_counts_the_trial_only_where_the_agent_sees_it(tmp_path, train_context, own):
    """With a trial context (the paper's rule, ``agent`` resolved to the memory agent's ``trial``) the label
    counts the blocks the trial itself showed; with an episode context only the bank's."""
    from dataclasses import replace

    from failmem.config import preset
    from failmem.train import Trainer

    cfg = preset("smoke")  # a 6x6 grid and 40 steps a trial: the random policy fails and goes on
    cfg = replace(
        cfg, run_dir=tmp_path / "run", threads=1, train_context=train_context, gridworld=replace(cfg.gridworld, size=6)
    )
    ppo = replace(cfg.ppo, path_coef=0.5, path_target="untried", trial_steps=40)
    trainer = Trainer(replace(cfg, ppo=ppo), quiet=True)
    batch = trainer.collect()
    env = trainer.env
    want = env.untried_moves(batch.task_ids, batch.states, batch.shown_outcomes(env.num_objects, own_record=own))
    other = env.untried_moves(batch.task_ids, batch.states, batch.shown_outcomes(env.num_objects, not own))
    np.testing.assert_array_equal(trainer.path_labels(batch), want)
    assert (want != other).any()  # the rollout has episodes after a failure: the choice shows


def test_untried_moves_walk_to_the_nearest_block_not_shown_to_be_a_trap():
    """The untried label against breadth-first searches, on every free cell of 30 tasks, for each thing the
    agent may have been shown: nothing, the nearest block a trap, both traps, the goal."""
    size = 6
    env = GridworldBatch(GridworldConfig(size=size, cell_px=1, num_train_tasks=30, num_test_tasks=5), 30)
    lay, tasks = env.tasks.layouts, np.arange(30)
    cells = np.stack(np.meshgrid(np.arange(size), np.arange(size), indexing="ij"), -1).reshape(-1, 1, 2)
    cells = np.broadcast_to(cells, (size * size, 30, 2))
    walks = [[_walk_lengths(lay.blocks[b], x, size) for x in range(3)] for b in tasks]  # [B][X] [W, W]
    start = lay.agent
    for case in ("nothing", "nearest", "traps", "goal"):
        shown = np.zeros((30, 3), np.int8)
        for b in tasks:
            goal = int(lay.goal[b])
            if case == "nearest":
                nearest = min(range(3), key=lambda x: walks[b][x][tuple(start[b])] % 1000)
                shown[b, nearest] = 2 if nearest == goal else 1
            elif case == "traps":
                shown[b] = 1
                shown[b, goal] = 0
            elif case == "goal":
                shown[b, goal] = 2
        moves = env.untried_moves(tasks, cells, np.broadcast_to(shown, (size * size, 30, 3)))
        for b in tasks:
            goal_shown = (shown[b] == 2).any()
            candidates = [x for x in range(3) if (shown[b, x] == 2 if goal_shown else shown[b, x] != 1)]
            for i, (r, c) in enumerate(cells[:, 0]):
                d = {x: walks[b][x][r, c] for x in candidates if walks[b][x][r, c] > 0}
                want = np.zeros(len(MOVES), bool)
                for x in (x for x in d if d[x] == min(d.values())):
                    for a, (dr, dc) in enumerate(MOVES):
                        n = (min(max(r + dr, 0), size - 1), min(max(c + dc, 0), size - 1))
                        want[a] |= walks[b][x][n] == d[x] - 1
                assert moves[i, b].tolist() == want.tolist(), (case, b, r, c)
        if case in ("traps", "goal"):  # one candidate, the goal: the goal's walks
            np.testing.assert_array_equal(moves, env.untried_moves(tasks, cells, shown_the_goal(lay.goal[tasks], 3)))


def test_shown_outcomes_follow_the_banks_and_the_trials_own_record():
    """What the untried label counts as shown: the stored failures of the snapshot each episode read, the
    trial's own earlier episodes only where the context spans the trial, and never the step of the hit."""
    for write in ("trial", "episode"):
        env, net, batch = _rollout(write)
        shown = batch.shown_outcomes(3, own_record=False)
        snaps = batch.memory_by_episode or [batch.memory]
        for t in range(batch.num_steps):
            for b in range(batch.num_trials):
                read = snaps[int(batch.episode_index[t, b]) if batch.memory_by_episode else 0][0]
                stored = set(read.hits[b, read.slot_mask[b]].tolist()) - {-1}
                want = [(2 if x == batch.goal[b] else 1) if x in stored else 0 for x in range(3)]
                assert shown[t, b].tolist() == want
        own = batch.shown_outcomes(3, own_record=True)
        assert (own >= shown).all()
        for b, _first, last, outcome in batch.episodes():
            if outcome in (Outcome.TRAP, Outcome.SUCCESS) and last + 1 < batch.num_steps:
                x = int(batch.hit[last, b])
                assert own[last + 1 :, b, x].min() == (2 if x == batch.goal[b] else 1)
    assert (own > shown).any()  # the trials' own hits added something


def test_the_oracles_moves_are_untried_moves():
    """The scripted oracle, rolled out over trials with its banks, moves along the untried label at every
    step from which a candidate can be reached (the label is the oracle's rule, from the same facts)."""
    from failmem.envs.gridworld import GridworldOracle

    cfg = GridworldConfig(size=8, cell_px=1, num_train_tasks=64, num_test_tasks=8, max_episode_steps=40)
    env = GridworldBatch(cfg, 16)
    banks = make_banks(agent_spec("memory"), env, 8, 6)
    tasks = np.arange(16)
    for trial in range(2):  # the first trial fails on traps in its own record, the second reads them stored
        memory = [bank.read(tasks, env.render_states) for bank in banks]
        batch = run_trials(env, GridworldOracle(16, 8, 3), tasks, 60, memory)
        for bank in banks:
            write_trials(bank, batch)
        labels = env.untried_moves(tasks, batch.states, batch.shown_outcomes(3, own_record=True))
        valid = labels.any(-1)
        assert valid.mean() > 0.9
        assert labels[valid, batch.actions[valid]].all()
        assert (batch.outcome == Outcome.TRAP).any() if trial == 0 else batch.memory[0].hits.max() >= 0


def test_the_hindsight_goal_is_the_object_of_the_trials_first_success_and_needs_no_hidden_label():
    """``--ppo.goal-label hindsight``: the label is what the trial showed (the object its first successful
    episode ended on), which is the env's goal wherever a trial succeeded, and -1 where none did."""
    env, net, batch = _rollout("episode")
    found = batch.found_goal()
    won = (batch.outcome == Outcome.SUCCESS).any(0)
    assert won.any() and (~won).any()  # the rollout holds both kinds of trial
    assert (found[won] == batch.goal[won]).all()
    assert (found[~won] == -1).all()
    # From the record alone: the env's goal is never read.
    batch.goal = None
    assert batch.found_goal().tolist() == found.tolist()
    data = RolloutTensors.from_batch(batch, PPOConfig(goal_label="hindsight"), "cpu")
    assert data.goal.tolist() == found.tolist()


def test_the_goal_loss_skips_the_trials_without_a_label():
    t, x = 4, 3
    logits = torch.randn(t, 3, x, generator=torch.Generator().manual_seed(1))
    goal = torch.tensor([2, -1, 0])
    mask = torch.ones(t, 3, dtype=torch.bool)
    mask[3, 2] = False
    out = aux_losses({"goal": logits}, goal, [], mask=mask)
    kept = torch.cat([logits[:, 0], logits[:3, 2]])
    target = torch.tensor([2] * 4 + [0] * 3)
    torch.testing.assert_close(out["goal_loss"], F.cross_entropy(kept, target))
    none = aux_losses({"goal": logits}, torch.tensor([-1, -1, -1]), [])
    assert none["goal_loss"].item() == 0.0 and none["goal_acc"].item() == 0.0


def _reach_record():
    """One trial, by hand: trap 0, trap 1, then the goal 2, and a step cut by the trial's end."""
    from test_trials_and_eval import _record

    N, S, TR, C = Outcome.NONE, Outcome.SUCCESS, Outcome.TRAP, Outcome.CUT
    return _record(outcome=[[N, TR, N, TR, N, N, S, C]], hit=[[-1, 0, -1, 1, -1, -1, 2, -1]])


def test_the_reach_labels_come_from_the_record_alone():
    """Each step's label is the object its episode ended on (none for the cut one), and the distillation's
    objects are those the trial has not shown to fail: with ``left`` only where one is left (after both
    traps, and after the goal was found, object 2); with ``untried`` all of them at every step."""
    from failmem.algos.labels import reach_labels

    batch = _reach_record()
    ended_on, allowed = reach_labels(batch, 3, own_record=True)
    assert ended_on[:, 0].tolist() == [0, 0, 1, 1, 2, 2, 2, -1]
    one = lambda a: [int(np.flatnonzero(r)[0]) if r.sum() == 1 else -1 for r in a[:, 0]]  # noqa: E731
    assert one(allowed) == [-1, -1, -1, -1, 2, 2, 2, 2] and allowed.sum(-1).max() == 1
    _, unseen = reach_labels(batch, 3, own_record=False)  # a context that does not span the trial, no bank
    assert not unseen.any()
    _, eliminated = reach_labels(batch, 3, own_record=True, target="eliminated")  # before the goal was found
    assert one(eliminated) == [-1, -1, -1, -1, 2, 2, 2, -1] and eliminated.sum(-1).max() == 1
    _, untried = reach_labels(batch, 3, own_record=True, target="untried")  # every object not shown to fail
    assert untried[:, 0].astype(int).tolist() == [[1, 1, 1], [1, 1, 1], [0, 1, 1], [0, 1, 1]] + [[0, 0, 1]] * 4
    _, bank_only = reach_labels(batch, 3, own_record=False, target="untried")  # nothing shown: all three
    assert bank_only.all()
    with pytest.raises(ValueError, match="untried"):
        reach_labels(batch, 3, own_record=True, target="nearest")


@pytest.mark.parametrize("reach_input", ["trunk", "frame"])
def test_the_reach_head_on_the_frame_reads_the_step_alone(reach_input):
    """``--model.reach-input frame``: the reach head's logits at a step are a function of that step's frame
    (a changed history leaves them, not the policy's); on the trunk they follow the history too."""
    from dataclasses import replace

    from failmem.models.policy import TrialPolicy

    torch.manual_seed(0)
    cfg = replace(TINY, reach_input=reach_input)
    net = TrialPolicy((16, 16, 3), 4, cfg, trial_steps=6, memory_length=2, num_banks=0, reach_classes=3)
    gen = torch.Generator().manual_seed(1)
    obs = torch.randint(0, 256, (6, 2, 16, 16, 3), dtype=torch.uint8, generator=gen)
    prev_a = torch.randint(0, 4, (6, 2), generator=gen)
    prev_r, start = torch.zeros(6, 2), torch.zeros(6, 2, dtype=torch.bool)
    start[0] = True
    logits, _, heads = net(obs, prev_a, prev_r, start, [], aux=True)
    assert heads["reach"].shape == (6, 2, 3, 4)
    other = obs.clone()
    other[:3] = torch.randint(0, 256, (3, 2, 16, 16, 3), dtype=torch.uint8, generator=gen)  # another history
    logits2, _, heads2 = net(other, prev_a, prev_r, start, [], aux=True)
    assert not torch.allclose(logits[5], logits2[5])  # the policy reads the history
    assert torch.allclose(heads["reach"][5], heads2["reach"][5]) == (reach_input == "frame")
    with pytest.raises(ConfigError, match="--model.reach-input.*trunk.*frame"):
        replace(TINY, reach_input="history").validate()


def test_the_reach_weights_favour_the_steps_near_their_object():
    """discount ** (steps left to the object) on every step of an episode that ended on one; 0 on the cut
    episode; the weighted loss is the weighted mean of the per-step cross-entropies."""
    from failmem.algos.labels import reach_weights
    from failmem.algos.losses import reach_losses

    batch = _reach_record()
    assert batch.steps_to_end()[:, 0].tolist() == [1, 0, 1, 0, 2, 1, 0, -1]
    w = reach_weights(batch.steps_to_end(), 0.5, batch.ended_on())[:, 0]
    np.testing.assert_allclose(w, [0.5, 1, 0.5, 1, 0.25, 0.5, 1, 0])
    gen = torch.Generator().manual_seed(4)
    reach = torch.randn(8, 1, 3, 4, generator=gen)
    actions = torch.randint(0, 4, (8, 1), generator=gen)
    ended_on = torch.as_tensor(batch.ended_on())
    out = reach_losses(
        reach, actions, ended_on, weight=torch.as_tensor(reach_weights(batch.steps_to_end(), 0.5, batch.ended_on()))
    )
    ce = [F.cross_entropy(reach[i, 0, ended_on[i, 0]][None], actions[i, 0][None]) for i in range(7)]
    want = sum(wi * c for wi, c in zip(w[:7].tolist(), ce)) / float(w.sum())
    torch.testing.assert_close(out["reach_loss"], want)
    ones = reach_losses(reach, actions, ended_on, weight=torch.ones(8, 1))
    torch.testing.assert_close(ones["reach_loss"], reach_losses(reach, actions, ended_on)["reach_loss"])


def test_the_reach_loss_and_its_distillation_by_hand():
    from failmem.algos.losses import reach_distil_loss, reach_losses

    gen = torch.Generator().manual_seed(3)
    t, b, x, a = 4, 2, 3, 4
    reach = torch.randn(t, b, x, a, generator=gen)
    logits = torch.randn(t, b, a, generator=gen)
    actions = torch.randint(0, a, (t, b), generator=gen)
    ended_on = torch.tensor([[0, -1], [0, 2], [1, 2], [-1, 2]])
    out = reach_losses(reach, actions, ended_on)
    rows = [(i, j) for i in range(t) for j in range(b) if ended_on[i, j] >= 0]
    want = sum(F.cross_entropy(reach[i, j, ended_on[i, j]][None], actions[i, j][None]) for i, j in rows) / len(rows)
    torch.testing.assert_close(out["reach_loss"], want)
    target = torch.tensor([[-1, 1], [-1, -1], [2, -1], [-1, -1]])
    allowed = torch.nn.functional.one_hot(target.clamp(min=0), x).bool() & (target >= 0)[..., None]
    got = reach_distil_loss(logits, reach, allowed)
    want = (
        sum(
            distil_loss(
                logits[i, j][None, None], reach[i, j, target[i, j]][None, None], torch.ones(1, 1, dtype=torch.bool)
            )
            for i, j in [(0, 1), (2, 0)]
        )
        / 2
    )
    torch.testing.assert_close(got, want)


def test_the_reach_distillation_walks_to_the_allowed_object_the_policy_follows_most():
    """With several objects allowed (``--ppo.reach-target untried``) the target is the allowed one whose walk
    the policy's distribution agrees with most, never one not allowed; a temperature below 1 sharpens the
    head's distribution (its logits divided by it); no step allowed, no loss."""
    from failmem.algos.losses import reach_distil_loss

    big = 6.0
    # one step, 3 objects, 4 moves: the walks toward objects 0, 1, 2 are moves 0, 1, 2; the policy leans to 0,
    # then 1, never 2
    reach = torch.full((1, 1, 3, 4), -big)
    for j in range(3):
        reach[0, 0, j, j] = big
    logits = torch.tensor([[[2.0, 1.0, -5.0, -5.0]]])
    kl = lambda j: distil_loss(logits, reach[:, :, j], torch.ones(1, 1, dtype=torch.bool))  # noqa: E731
    allowed = torch.tensor([[[True, True, True]]])
    torch.testing.assert_close(reach_distil_loss(logits, reach, allowed), kl(0))
    allowed = torch.tensor([[[False, True, True]]])  # object 0 shown to fail: its walk is out
    torch.testing.assert_close(reach_distil_loss(logits, reach, allowed), kl(1))
    hot = reach_distil_loss(logits, reach, allowed, temperature=0.5)
    want = distil_loss(logits, reach[:, :, 1] * 2, torch.ones(1, 1, dtype=torch.bool))
    torch.testing.assert_close(hot, want)
    assert reach_distil_loss(logits, reach, torch.zeros(1, 1, 3, dtype=torch.bool)).item() == 0.0
    # mix: the mean of the walks toward the allowed objects, here 1 and 2, whatever the policy leans to
    p = torch.softmax(reach[0, 0], -1)
    mean = ((p[1] + p[2]) / 2).log()[None, None]
    mixed = reach_distil_loss(logits, reach, allowed, choice="mix")
    torch.testing.assert_close(mixed, distil_loss(logits, mean, torch.ones(1, 1, dtype=torch.bool)))
    one = torch.tensor([[[False, True, False]]])
    torch.testing.assert_close(reach_distil_loss(logits, reach, one, choice="mix"), kl(1))
    # near: the allowed object the steps head puts nearest, here 2 (object 0, nearer still, is not allowed)
    steps = torch.tensor([[[0.5, 3.0, 1.0]]])
    torch.testing.assert_close(reach_distil_loss(logits, reach, allowed, choice="near", steps=steps), kl(2))
    torch.testing.assert_close(reach_distil_loss(logits, reach, one, choice="near", steps=steps), kl(1))


def test_the_steps_head_learns_how_long_each_walk_took():
    """reach_steps_loss: at each step of an episode that ended on object j, (prediction toward j - log(1 +
    the steps left))^2, mean over those steps; none on a cut episode or outside the mask."""
    from failmem.algos.losses import reach_steps_loss

    batch = _reach_record()
    ended_on = torch.as_tensor(batch.ended_on())
    left = torch.as_tensor(batch.steps_to_end())
    steps = torch.arange(8 * 3, dtype=torch.float32).reshape(8, 1, 3) / 10
    got = reach_steps_loss(steps, ended_on, left)
    rows = [(i, int(ended_on[i, 0])) for i in range(8) if ended_on[i, 0] >= 0]
    want = sum((steps[i, 0, j] - np.log1p(int(left[i, 0]))) ** 2 for i, j in rows) / len(rows)
    torch.testing.assert_close(got, torch.as_tensor(want, dtype=torch.float32))
    mask = torch.zeros(8, 1, dtype=torch.bool)
    assert reach_steps_loss(steps, ended_on, left, mask).item() == 0.0


@pytest.mark.parametrize(
    "discount, reach_input, target, choice",
    [(1.0, "trunk", "left", "follow"), (0.9, "frame", "eliminated", "mix"), (0.9, "frame", "untried", "near")],
)
def test_a_run_with_the_reach_head_learns_from_its_own_walks(tmp_path, discount, reach_input, target, choice):
    """On a small grid whose episodes end on blocks: the reach head's loss and its distillation are logged, and
    the first epoch still replays the rollout exactly (with the discounted relabelling too)."""
    import csv
    from dataclasses import replace

    from failmem.config import preset
    from failmem.train import Trainer

    cfg = replace(preset("smoke", agent="snail", recipe="label-free"), agent="snail", threads=1, total_steps=480)
    cfg = replace(cfg, gridworld=replace(cfg.gridworld, size=5, max_episode_steps=10), run_dir=tmp_path / "run")
    ppo = dict(trial_episodes=3, trial_steps=30, reach_coef=0.5, reach_distil_coef=0.5, reach_discount=discount)
    ppo |= dict(reach_target=target, reach_temperature=0.5 if target == "untried" else 1.0, reach_choice=choice)
    cfg = replace(cfg, ppo=replace(cfg.ppo, **ppo), model=replace(cfg.model, reach_input=reach_input))
    Trainer(cfg, quiet=True).run()
    rows = list(csv.DictReader(open(tmp_path / "run" / "progress.csv")))
    assert all(float(r["first_ratio_dev"]) < 1e-5 for r in rows)
    assert any(float(r["reach_loss"]) > 0 for r in rows) and all(r["reach_distil_loss"] != "" for r in rows)
    assert all((r["reach_steps_loss"] != "") == (choice == "near") for r in rows)  # the steps head where built


def test_the_shown_label_comes_from_the_record_alone_and_equals_what_the_env_would_say():
    """``--ppo.shown-coef``'s label, per step and object: nothing, a failure or a success shown (the bank's
    stored episodes, and the trial's own earlier ones where the context spans the trial); read with the
    record's own goal (``found_goal``) it is the label the env's hidden goal gives, and needs no goal."""
    env, net, batch = _rollout("episode")
    for own in (False, True):
        want = batch.shown_outcomes(3, own_record=own)  # the env's goal tells success from failure
        found = batch.found_goal()
        hidden, batch.goal = batch.goal, None
        got = batch.shown_outcomes(3, own_record=own, goal=found)
        batch.goal = hidden
        np.testing.assert_array_equal(got, want)
        assert (got == 1).any() and (own == (got == 2).any())  # a bank holds failures only
    data = RolloutTensors.from_batch(batch, PPOConfig(shown_coef=0.5), "cpu", shown=got)
    assert data.shown.dtype == torch.int64 and data.shown.tolist() == got.tolist()


def test_the_shown_loss_is_a_cross_entropy_per_object_over_the_steps_inside_the_trials():
    t, b, x = 4, 3, 3
    g = torch.Generator().manual_seed(2)
    logits = torch.randn(t, b, x, 3, generator=g)
    shown = torch.randint(0, 3, (t, b, x), generator=g)
    mask = torch.ones(t, b, dtype=torch.bool)
    mask[3, 2] = mask[0, 1] = False
    out = aux_losses({"shown": logits}, None, [], mask=mask, shown=shown)
    want = F.cross_entropy(logits[mask].reshape(-1, 3), shown[mask].reshape(-1))
    torch.testing.assert_close(out["shown_loss"], want)
    assert out["shown_acc"].item() == (logits[mask].argmax(-1) == shown[mask]).float().mean().item()
    with pytest.raises(ValueError, match="the shown head needs"):
        aux_losses({"shown": logits}, None, [], mask=mask)


@pytest.mark.parametrize("agent", ["memory", "snail"])
def test_a_run_with_the_shown_head_logs_it_and_replays_its_first_epoch(tmp_path, agent):
    """On 3-episode trials by the label-free rule, each agent's shown head learns from its own record (the
    memory agent's bank, SNAIL's trial); its loss and accuracy are logged, the first epoch replays the rollout
    exactly, and an env without objects refuses the option by name."""
    import csv
    from dataclasses import replace

    from failmem.train import Trainer

    cfg = replace(preset("smoke", agent=agent, recipe="label-free"), agent=agent, threads=1, total_steps=480)
    cfg = replace(cfg, gridworld=replace(cfg.gridworld, size=5, max_episode_steps=10), run_dir=tmp_path / "run")
    cfg = replace(cfg, ppo=replace(cfg.ppo, trial_episodes=3, trial_steps=30, shown_coef=0.5))
    trainer = Trainer(cfg, quiet=True)
    assert trainer.net.recovery.shown is not None
    trainer.run()
    rows = list(csv.DictReader(open(tmp_path / "run" / "progress.csv")))
    assert all(float(r["first_ratio_dev"]) < 1e-5 for r in rows)
    assert all(float(r["shown_loss"]) > 0 and 0 <= float(r["shown_acc"]) <= 1 for r in rows)
    ppo = replace(PPOConfig(), shown_coef=0.5)
    with pytest.raises(ConfigError, match="--ppo.shown-coef need an env that names the objects"):
        check_heads(ppo, agent_spec(agent), type("NoObjects", (), {"num_objects": 0})(), agent, "corridor")
