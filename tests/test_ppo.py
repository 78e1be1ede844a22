import dataclasses

import numpy as np
import pytest
import torch

from failmem.algos.agents import NetAgent, agent_spec, make_banks, make_policy
from failmem.algos.ppo import PPO, PPOConfig, RolloutTensors, gae
from failmem.envs.gridworld import GridworldBatch, GridworldConfig
from failmem.models.policy import MemoryTensors, ModelConfig
from failmem.trials import run_trials, write_trials

TINY = ModelConfig(cnn_dim=32, embed_dim=16, tc_filters=4, attn_key=8, attn_value=8, heads=2, hidden=32)


def closed_form_gae(r, v, gamma, lam):
    """A_t = sum_k (gamma lam)^k delta_{t+k}, delta_t = r_t + gamma V_{t+1} - V_t, V_T = 0."""
    t_max = len(r)
    v_next = np.append(v[1:], 0.0)
    delta = r + gamma * v_next - v
    return np.array([sum((gamma * lam) ** (k - t) * delta[k] for k in range(t, t_max)) for t in range(t_max)])


def test_gae_matches_the_closed_form_across_episode_ends():
    rng = np.random.default_rng(0)
    t_max, b = 30, 4
    rewards = np.zeros((t_max, b))
    rewards[rng.random((t_max, b)) < 0.15] = -1.0  # traps end episodes inside the trial ...
    rewards[[5, 17, 29], 0] = 5.0  # ... and so do goals; none of them is terminal for the value
    values = rng.normal(size=(t_max, b))
    adv, ret = gae(torch.tensor(rewards), torch.tensor(values), gamma=0.99, lam=0.9)
    for j in range(b):
        expect = closed_form_gae(rewards[:, j], values[:, j], 0.99, 0.9)
        np.testing.assert_allclose(adv[:, j].numpy(), expect, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(ret.numpy(), adv.numpy() + values)


def test_gae_with_lambda_one_is_the_discounted_trial_return_minus_value():
    r = torch.tensor([[0.0], [-1.0], [0.0], [5.0]])
    v = torch.tensor([[0.3], [0.1], [-0.2], [0.4]])
    adv, ret = gae(r, v, gamma=0.5, lam=1.0)
    disc = [0 + 0.5 * -1 + 0.25 * 0 + 0.125 * 5, -1 + 0.5 * 0 + 0.25 * 5, 0 + 0.5 * 5, 5.0]
    np.testing.assert_allclose(ret[:, 0].numpy(), disc, rtol=1e-6)


def test_gae_bootstraps_the_last_step_from_last_value():
    """With last_value the end is not terminal: the lambda = 1 return adds gamma^(T-t) * V_end."""
    r = torch.tensor([[0.0], [0.0], [5.0]])
    v = torch.tensor([[0.3], [0.1], [-0.2]])
    _, ret = gae(r, v, gamma=0.5, lam=1.0, last_value=torch.tensor([2.0]))
    np.testing.assert_allclose(ret[:, 0].numpy(), [0.25 * 5 + 0.125 * 2, 0.5 * 5 + 0.25 * 2, 5 + 0.5 * 2], rtol=1e-6)
    adv0, _ = gae(r, v, gamma=0.5, lam=0.8)
    adv1, _ = gae(r, v, gamma=0.5, lam=0.8, last_value=torch.zeros(1))
    assert torch.equal(adv0, adv1)


def _rollout(num_banks_agent="memory", seed=0):
    torch.manual_seed(seed)
    cfg = GridworldConfig(cell_px=1, num_train_tasks=50, num_test_tasks=10, max_episode_steps=10)
    env = GridworldBatch(cfg, 4)
    spec = agent_spec(num_banks_agent)
    banks = make_banks(spec, env, 8, 4)
    net = make_policy(spec, env, TINY, 24, 4)
    gen = torch.Generator().manual_seed(seed)
    tasks = np.array([0, 1, 2, 3])
    # Two trials per task: the second sees a non-empty bank.
    for _ in range(2):
        memory = [bank.read(tasks, env.render_states) for bank in banks]
        batch = run_trials(env, NetAgent(net, 4, 24, gen), tasks, 24, memory)
        for bank in banks:
            write_trials(bank, batch)
    return net, batch, gen


def test_first_epoch_ratio_is_one():
    """The update replays exactly the context and bank snapshot the rollout saw."""
    net, batch, gen = _rollout()
    assert batch.memory[0].slot_mask.any()  # the bank was in play
    cfg = PPOConfig(epochs=1, minibatch_trials=2)
    data = RolloutTensors.from_batch(batch, cfg, "cpu")
    _, stats = PPO(net, cfg).loss(data, torch.arange(4))
    assert stats["ratio_dev"] < 1e-5
    stats = PPO(net, cfg).update(data, gen)
    assert stats["first_ratio_dev"] < 1e-5


@pytest.mark.parametrize("context", ["trial", "episode"])
def test_first_epoch_ratio_is_one_with_banks_written_each_episode(context):
    """--memory.write episode: each episode reads the bank as its earlier failures left it; the update
    replays every episode's own snapshot."""
    torch.manual_seed(0)
    cfg = GridworldConfig(cell_px=1, num_train_tasks=50, num_test_tasks=10, max_episode_steps=6)
    env = GridworldBatch(cfg, 4)
    spec = agent_spec("memory")
    banks = make_banks(spec, env, 3, 4)
    net = make_policy(spec, env, TINY, 24, 4, 3, context=context)
    with torch.no_grad():
        net.pi.weight.mul_(30)  # logits as far from uniform as a trained policy's, so the memory read shows
    gen = torch.Generator().manual_seed(0)
    tasks = np.array([0, 1, 2, 3])
    state = np.zeros((2, *env.state_space.shape), env.state_space.dtype)
    for a in (0, 0, 1):  # task 3's bank starts with one failure stored twice (two keys of the attention)
        banks[0].add(3, state, [a, 1], [0.0, -1.0], False)
    batch = run_trials(
        env, NetAgent(net, 4, 24, gen), tasks, 24, [bank.read(tasks, env.render_states) for bank in banks], banks
    )
    by_episode = batch.memory_by_episode
    assert len(by_episode) >= 3
    assert not batch.memory[0].slot_mask[:3].any() and by_episode[2][0].slot_mask[:3].any()  # filled in the trial
    ppo_cfg = PPOConfig(epochs=1, minibatch_trials=2)
    data = RolloutTensors.from_batch(batch, ppo_cfg, "cpu")
    assert data.memory[0].visible.shape[:2] == (len(by_episode), 4)
    _, stats = PPO(net, ppo_cfg).loss(data, torch.tensor([3, 0]))  # minibatch order need not be 0..B-1
    assert stats["ratio_dev"] < 1e-5
    # Replaying only the start-of-trial snapshot for the whole trial would not reproduce the rollout.
    fixed = dataclasses.replace(
        data,
        obs=torch.as_tensor(batch.obs),
        frames=None,
        memory=[MemoryTensors.from_read(read, "cpu") for read in batch.memory],
    )
    _, stats_fixed = PPO(net, ppo_cfg).loss(fixed, torch.arange(4))
    assert stats_fixed["ratio_dev"] > 1e-3


def test_update_changes_the_policy_and_stays_finite():
    net, batch, gen = _rollout("snail")
    before = [p.detach().clone() for p in net.parameters()]
    stats = PPO(net, PPOConfig(epochs=2, minibatch_trials=2)).update(
        RolloutTensors.from_batch(batch, PPOConfig(), "cpu"), gen
    )
    assert all(np.isfinite(v) for v in stats.values())
    assert any(not torch.equal(a, b) for a, b in zip(before, net.parameters()))
