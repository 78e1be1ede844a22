"""The faster training loop computes the same function as the plain one.

Each speed-up has a test here: the keypoint encoder's hand-written backward against autograd, encoding
each distinct frame once against encoding every occurrence, SNAIL's merged taps against checkpoints with
two linear layers, the PPO statistics kept on the device, and bf16 within its stated tolerance.
"""

import dataclasses
import math
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from failmem.algos.agents import NetAgent, agent_spec, make_banks, make_policy
from failmem.algos.ppo import PPO, PPOConfig, RolloutTensors, minibatch_indices, rollout_normalised
from failmem.bench import fill_banks, upcoming_tasks
from failmem.config import preset
from failmem.envs.gridworld import GridworldBatch, GridworldConfig
from failmem.errors import ConfigError
from failmem.models.encoders import KeypointCNN, spatial_softmax, spatial_softmax_reference
from failmem.models.policy import ModelConfig, unique_frames
from failmem.models.snail import SNAIL, DenseBlock
from failmem.train import Trainer
from failmem.trials import run_trials, write_trials

KEYPOINTS = ModelConfig(
    encoder="keypoints", cnn_dim=32, embed_dim=16, tc_filters=4, attn_key=8, attn_value=8, heads=2, hidden=32,
    invert=True,
)  # fmt: skip


def test_spatial_softmax_backward_matches_autograd():
    torch.manual_seed(0)
    maps = torch.randn(3, 5, 36, dtype=torch.float64, requires_grad=True)
    log_t = torch.tensor(math.log(3.0), dtype=torch.float64, requires_grad=True)
    xy = torch.rand(36, 2, dtype=torch.float64) * 2 - 1
    assert torch.autograd.gradcheck(lambda m, t: spatial_softmax(m, t, xy), (maps, log_t))
    ours, ref = spatial_softmax(maps, log_t, xy), spatial_softmax_reference(maps, log_t, xy)
    assert torch.allclose(ours, ref, atol=1e-12)
    weights = torch.randn_like(ref)
    g_ours = torch.autograd.grad((ours * weights).sum(), (maps, log_t))
    g_ref = torch.autograd.grad((ref * weights).sum(), (maps, log_t))
    for a, b in zip(g_ours, g_ref):
        assert torch.allclose(a, b, atol=1e-10)


def test_keypoint_input_is_channels_last_and_inverted():
    enc = KeypointCNN((8, 8, 3), invert=True)
    obs = torch.randint(0, 256, (4, 8, 8, 3), dtype=torch.uint8)
    x = enc.prepare(obs)
    assert x.shape == (4, 3, 8, 8) and x.is_contiguous(memory_format=torch.channels_last)
    assert torch.allclose(x, 1 - obs.permute(0, 3, 1, 2).float() / 255, atol=1e-6)


def test_unique_frames_rebuilds_every_frame():
    rng = np.random.default_rng(0)
    pool = rng.integers(0, 256, (5, 4, 4, 3), dtype=np.uint8)
    frames = pool[rng.integers(0, 5, 40)]
    table, ids = unique_frames(frames)
    assert len(table) == len(np.unique(frames.reshape(40, -1), axis=0)) <= 5
    assert np.array_equal(table[ids], frames)


def _memory_rollout(agent="memory", model=KEYPOINTS):
    torch.manual_seed(0)
    env = GridworldBatch(
        GridworldConfig(cell_px=1, size=6, num_train_tasks=40, num_test_tasks=8, max_episode_steps=8), 4
    )
    spec = agent_spec(agent)
    banks = make_banks(spec, env, 3, 4)
    net = make_policy(spec, env, model, 24, 4, 3)
    gen = torch.Generator().manual_seed(0)
    tasks = np.array([0, 1, 2, 0])  # two trials on one task: their frames repeat
    for _ in range(2):
        batch = run_trials(env, NetAgent(net, 4, 24, gen), tasks, 24, [b.read(tasks, env.render_states) for b in banks])
        for bank in banks:
            write_trials(bank, batch)
    return net, batch


@pytest.mark.parametrize("agent", ["memory", "memory-sf", "snail-cat", "snail"])
def test_each_distinct_frame_once_gives_the_same_loss_and_gradients(agent):
    net, batch = _memory_rollout(agent, replace(KEYPOINTS, bf16="off"))  # fp32: equal up to summation order
    cfg = PPOConfig(epochs=1, minibatch_trials=3)
    shared = RolloutTensors.from_batch(batch, cfg, "cpu")
    plain = RolloutTensors.from_batch(batch, cfg, "cpu", share_frames=False)
    assert shared.frames is not None and plain.frames is None
    assert len(shared.frames) < batch.obs.shape[0] * batch.obs.shape[1]  # there was something to share
    idx = torch.tensor([3, 0, 1])
    _same_loss_and_gradients(net, *(lambda data=data: PPO(net, cfg).loss(data, idx)[0] for data in (shared, plain)))


def _same_loss_and_gradients(net, first, second):
    """The two losses (callables) are equal, and so are their gradients, up to summation order."""
    grads = []
    for fn in (first, second):
        net.zero_grad()
        loss = fn()
        loss.backward()
        grads.append((loss.detach(), [p.grad.clone() if p.grad is not None else None for p in net.parameters()]))
    (l1, g1), (l2, g2) = grads
    assert torch.allclose(l1, l2, atol=1e-6)
    for a, b in zip(g1, g2):
        assert (a is None) == (b is None)
        if a is not None:
            assert (a - b).abs().max() <= 1e-4 * max(b.abs().max(), 1e-3), (a - b).abs().max()


def test_snail_checkpoints_with_two_tap_layers_load():
    """Checkpoints of failmem 0.1 held each dense layer's taps as two linear layers (past, now)."""
    torch.manual_seed(0)
    snail = SNAIL(8, seq_len=10, blocks=(("tc", 4), ("attn", 4, 4)))
    x = torch.randn(10, 2, 8)
    old = {}
    for key, value in snail.state_dict().items():
        if key.endswith(".weight") and ".layers." in key:
            past, now = value.chunk(2)
            old[key.replace(".weight", ".past.weight")] = past
            old[key.replace(".weight", ".now.weight")] = now
        elif key.endswith(".bias") and ".layers." in key:
            old[key.replace(".bias", ".now.bias")] = value
        else:
            old[key] = value
    again = SNAIL(8, seq_len=10, blocks=(("tc", 4), ("attn", 4, 4)))
    again.load_state_dict(old)
    assert torch.equal(again(x), snail(x))


def test_dense_block_past_tap_has_no_bias():
    """The delayed tap is projected before the delay: x_{t<0} = 0 must project to 0, with any weights."""
    block = DenseBlock(6, 3, dilation=2)
    with torch.no_grad():
        block.bias.fill_(1.0)
    x = torch.zeros(5, 1, 6)
    x[3] = torch.randn(6)
    out = block(x)[:, 0, 6:]
    expect = torch.tanh(torch.ones(3)) * torch.sigmoid(torch.ones(3))
    assert torch.allclose(out[:3], expect.expand(3, 3))  # steps 0..2 see zero input at t and at t - 2


def test_ppo_statistics_are_plain_floats_and_a_bad_update_is_undone():
    net, batch = _memory_rollout()
    ppo = PPO(net, PPOConfig(epochs=2, minibatch_trials=2))
    data = RolloutTensors.from_batch(batch, ppo.cfg, "cpu")
    stats = ppo.update(data, torch.Generator().manual_seed(0))
    assert all(isinstance(v, float) for v in stats.values())
    before = {k: v.clone() for k, v in net.state_dict().items()}
    step_before = [s["step"].clone() for s in ppo.optimizer.state.values()]
    poisoned = dataclasses.replace(data, advantages=data.advantages.clone().fill_(float("nan")))
    with pytest.raises(FloatingPointError):
        ppo.update(poisoned, torch.Generator().manual_seed(0))
    for key, value in net.state_dict().items():
        assert torch.equal(value, before[key]), key
    assert all(torch.equal(s["step"], b) for s, b in zip(ppo.optimizer.state.values(), step_before))


BF16_TOLERANCE = 1e-2
"""|ratio - 1| and |cached - full| allowed with bf16 convolutions: bf16 keeps 8 bits of mantissa (a relative
error of 4e-3 per rounding); 1% of a probability ratio is a twentieth of PPO's clip range (0.2). In fp32
the same checks hold to 1e-5."""


@pytest.mark.parametrize("bf16, tol", [("on", BF16_TOLERANCE), ("off", 1e-5)])
def test_cached_steps_and_first_ratio_hold_with_the_cpu_preset_encoder(bf16, tol):
    model = replace(KEYPOINTS, bf16=bf16)
    net, batch = _memory_rollout(model=model)
    data = RolloutTensors.from_batch(batch, PPOConfig(), "cpu")
    with torch.no_grad():
        logits, values = net(data.obs, data.prev_actions, data.prev_rewards, data.episode_start, data.memory,
                             frames=data.frames)  # fmt: skip
    logp = torch.log_softmax(logits, -1).gather(-1, data.actions.unsqueeze(-1)).squeeze(-1)
    assert (logp - data.logprobs).exp().sub(1).abs().max() < tol  # the rollout's steps vs the full pass
    assert (values - data.values).abs().max() < tol * max(1.0, float(data.values.abs().max()))
    _, stats = PPO(net, PPOConfig()).loss(data, torch.arange(4))
    assert stats["ratio_dev"] < tol


def test_bench_banks_are_filled_for_the_tasks_the_rollouts_sample():
    cfg = replace(preset("smoke"), run_dir=Path(tempfile.mkdtemp()) / "run")
    trainer = Trainer(cfg, quiet=True)
    tasks = upcoming_tasks(trainer, 2)
    fill_banks(trainer, 2)
    bank = trainer.banks[0]
    assert all(bank.count(t) == cfg.memory.capacity for t in tasks)
    assert len(bank) == len(tasks)
    sampled = np.concatenate([trainer.collect().task_ids for _ in range(2)])
    assert set(sampled) == set(tasks)
    read = bank.read(tasks[:1], trainer.env.render_states)
    frames = read.obs[read.step_mask]
    assert len(np.unique(frames.reshape(len(frames), -1), axis=0)) > 1  # a walk, not one frame repeated


def test_thread_tuner_leaves_a_contended_core_and_comes_back():
    from failmem.algos.threads import ThreadTuner

    saved = torch.get_num_threads()
    try:
        tuner = ThreadTuner(max_threads=2, probe_every=10, first_probe=2)
        assert tuner.current == 2 and torch.get_num_threads() == 2
        assert tuner.observe(2000.0) == 2
        assert tuner.observe(2000.0) == 1  # the first probe, early in the run
        assert tuner.observe(1400.0) == 2  # two threads are faster here
        for _ in range(5):
            assert tuner.observe(2000.0) == 2  # steady: no probe
        assert tuner.observe(50.0) == 1  # another process took a core: try one thread
        assert tuner.observe(1400.0) == 1  # one thread measured faster than the contended two: keep it
        for _ in range(8):
            assert tuner.observe(1400.0) == 1
        assert tuner.observe(1400.0) == 2  # the periodic probe tries two threads again ...
        assert tuner.observe(2100.0) == 2  # ... the core is free again: back to two
        assert torch.get_num_threads() == 2
        for _ in range(8):
            assert tuner.observe(2100.0) == 2
        assert tuner.observe(2100.0) == 1  # the next periodic probe, 10 rollouts after the last
        assert tuner.observe(1400.0) == 2  # two threads were faster: back, nothing lost but one rollout
    finally:
        torch.set_num_threads(saved)


def test_a_fixed_thread_count_has_no_tuner(tmp_path):
    trainer = Trainer(replace(preset("smoke"), run_dir=tmp_path / "run", threads=1), quiet=True)
    assert trainer.tuner is None


@pytest.mark.parametrize("agent", ["snail", "rl2"])
def test_a_minibatch_of_k_episode_trials_runs_over_its_longest_trial_only(agent):
    """Trials of K episodes (--ppo.trial-episodes) are padded to the rollout's longest; a minibatch's loss
    over its own longest trial's steps equals the loss over all of them, gradients included, and the
    update takes that shortcut."""
    torch.manual_seed(0)
    env = GridworldBatch(
        GridworldConfig(cell_px=1, size=6, num_train_tasks=40, num_test_tasks=8, max_episode_steps=8), 6
    )
    net = make_policy(agent_spec(agent), env, replace(KEYPOINTS, bf16="off"), 40, 6, 3)
    gen = torch.Generator().manual_seed(0)
    batch = run_trials(env, NetAgent(net, 6, 40, gen), np.arange(6), 40, [], max_episodes=2)
    cfg = PPOConfig(epochs=1, minibatch_trials=3, goal_coef=0.5, path_coef=0.0, distil_coef=0.0)
    data = RolloutTensors.from_batch(batch, cfg, "cpu")
    lengths = data.valid.sum(0)
    idx = torch.argsort(lengths)[:3]  # the three shortest trials
    steps = int(lengths[idx].max())
    assert steps < data.valid.shape[0]  # something to cut
    _same_loss_and_gradients(net, *(lambda n=n: PPO(net, cfg).loss(data, idx, n)[0] for n in (steps, None)))
    seen = []
    ppo = PPO(net, cfg)
    loss_fn = ppo.loss
    ppo.loss = lambda d, i, n=None, *rest: seen.append((sorted(i.tolist()), n)) or loss_fn(d, i, n, *rest)
    ppo.update(data, torch.Generator().manual_seed(1))
    assert all(n == int(lengths[i].max()) for i, n in seen) and len(seen) == 2


def test_minibatches_by_length_cover_each_trial_once_in_about_equal_shares_of_steps():
    """--ppo.minibatch-by-length: as many minibatches as random ones, every trial in one of them, each an
    interval of the trials sorted by length holding about 1/n of the steps, so that less padding is computed
    (each minibatch runs over its longest trial); without lengths, the random cut of before."""
    b, mb = 64, 16
    lengths = torch.cat([torch.randint(20, 90, (56,)), torch.randint(250, 401, (8,))])  # a few long trials
    gen = torch.Generator().manual_seed(0)
    for _ in range(20):
        groups = minibatch_indices(b, mb, gen, lengths)
        assert len(groups) == 4 and all(len(g) for g in groups)
        assert sorted(torch.cat(groups).tolist()) == list(range(b))
        spans = sorted((int(lengths[g].min()), int(lengths[g].max())) for g in groups)
        assert all(hi <= lo_next for (_, hi), (lo_next, _) in zip(spans, spans[1:]))  # intervals of the sorted order
        shares = [int(lengths[g].sum()) for g in groups]
        assert max(shares) <= lengths.sum() / 4 + lengths.max()
    computed = lambda groups: sum(int(lengths[g].max()) * len(g) for g in groups)  # noqa: E731
    random = [computed(minibatch_indices(b, mb, gen)) for _ in range(20)]
    assert computed(minibatch_indices(b, mb, gen, lengths)) < 0.7 * min(random)
    a, c = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    order = torch.randperm(b, generator=c)
    assert all(torch.equal(g, order[k * mb : (k + 1) * mb]) for k, g in enumerate(minibatch_indices(b, mb, a)))
    assert len(minibatch_indices(5, 4, gen, torch.tensor([9, 1, 1, 1, 1]))) == 2  # one long trial: still 2 groups


def test_an_update_by_length_normalises_advantages_over_the_rollout():
    """With --ppo.minibatch-by-length each minibatch still runs over its own longest trial, the advantages
    are normalised over the rollout's valid steps (not per minibatch, whose trials are no sample of it), and
    the option needs trials of K episodes."""
    torch.manual_seed(0)
    env = GridworldBatch(
        GridworldConfig(cell_px=1, size=6, num_train_tasks=40, num_test_tasks=8, max_episode_steps=8), 6
    )
    net = make_policy(agent_spec("snail"), env, replace(KEYPOINTS, bf16="off"), 40, 6, 3)
    gen = torch.Generator().manual_seed(0)
    batch = run_trials(env, NetAgent(net, 6, 40, gen), np.arange(6), 40, [], max_episodes=2)
    cfg = PPOConfig(epochs=2, minibatch_trials=3, trial_episodes=2, trial_steps=40, minibatch_by_length=True)
    data = RolloutTensors.from_batch(batch, cfg, "cpu")
    normed = rollout_normalised(data).advantages[data.valid]
    assert abs(float(normed.mean())) < 1e-5 and abs(float(normed.std()) - 1) < 1e-4
    lengths = data.valid.sum(0)
    seen = []
    ppo = PPO(net, cfg)
    loss_fn = ppo.loss

    def spy(d, i, n=None, norm_adv=None):
        seen.append(
            (n == int(lengths[i].max()), norm_adv, torch.equal(d.advantages, rollout_normalised(data).advantages))
        )
        return loss_fn(d, i, n, norm_adv)

    ppo.loss = spy
    before = [p.detach().clone() for p in net.parameters()]
    ppo.update(data, torch.Generator().manual_seed(1))
    assert len(seen) == 4 and all(s == (True, False, True) for s in seen)
    assert any(not torch.equal(p, q) for p, q in zip(before, net.parameters()))
    with pytest.raises(ConfigError, match="--ppo.minibatch-by-length .* --ppo.trial-episodes"):
        PPOConfig(minibatch_by_length=True).validate()


@pytest.mark.parametrize("agent", ["snail", "rl2"])
def test_slots_whose_k_episode_trial_ended_leave_the_batch_and_the_rest_act_the_same(agent):
    """In trials of K episodes the trial engine retires each slot whose trial ended, and the network
    computes for the others alone: every step inside the trials gets the same action, log-probability
    and value as with every slot computed to the end."""
    torch.manual_seed(0)
    env = GridworldBatch(
        GridworldConfig(cell_px=1, size=6, num_train_tasks=40, num_test_tasks=8, max_episode_steps=8), 6
    )
    net = make_policy(agent_spec(agent), env, replace(KEYPOINTS, bf16="off"), 40, 6, 3)
    retired = []

    class Full(NetAgent):
        def retire(self, mask):
            retired.append(int(mask.sum()))

    tasks = np.arange(6)
    batches = []
    for cls in (NetAgent, Full):
        agent_ = cls(net, 6, 40, deterministic=True)
        batches.append(run_trials(env, agent_, tasks, 40, [], max_episodes=2))
    fast, full = batches
    assert 0 < retired[0] and retired == sorted(retired)  # slots did retire, one trial after another
    assert np.array_equal(fast.valid, full.valid) and not fast.valid.all()
    v = fast.valid
    assert np.array_equal(fast.actions[v], full.actions[v])
    for key in ("logprob", "value"):
        np.testing.assert_allclose(fast.extras[key][v], full.extras[key][v], atol=1e-5)
    assert (fast.extras["value"][-1][~v[-1]] == 0).any()  # a slot gone from the batch by the last step
