"""Every history core: causal, segment-aware, and its cached steps equal the full pass; SNAIL + CAT's prefix."""

import pytest
import torch

from failmem.models.cores import CORES, make_core
from failmem.models.policy import ModelConfig, TrialPolicy
from failmem.models.snail import SNAIL

TINY = ModelConfig(cnn_dim=32, embed_dim=16, tc_filters=4, attn_key=8, attn_value=8, heads=2, hidden=32)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def _segments(t, b):
    starts = torch.rand(t, b) > 0.8
    starts[0] = True
    return torch.cumsum(starts.long(), 0), starts


def _cached_steps(net, x, starts):
    """The core run one step at a time over x [T, B, C], a new context where starts bool [T, B]."""
    cache = net.new_cache(x.shape[1], max_len=x.shape[0])
    steps = []
    for i in range(x.shape[0]):
        cache.reset(starts[i])
        steps.append(net.step(x[i], cache))
    return torch.stack(steps)


@pytest.mark.parametrize("core", CORES)
def test_core_is_causal_and_cached_steps_equal_the_full_pass_with_resets(core):
    net = make_core(core, 8, 24, TINY)
    t, b = 24, 3
    x = torch.randn(t, b, 8)
    segments, starts = _segments(t, b)
    full = net(x, segments)
    assert (_cached_steps(net, x, starts) - full).abs().max() < 1e-5
    # Causal, and blind to earlier segments: changing a step changes nothing before it, nor in other segments.
    x2 = x.clone()
    x2[10] += 5.0
    full2 = net(x2, segments)
    assert torch.equal(full2[:10], full[:10])
    other = segments != segments[10]  # [T, B]: steps of other segments than step 10's
    assert (full2 - full)[other].abs().max() < 1e-6


@pytest.mark.parametrize("core", ["snail", "gru"])
def test_core_sees_across_segments_without_them(core):
    net = make_core(core, 8, 24, TINY)
    x = torch.randn(24, 2, 8)
    x2 = x.clone()
    x2[3] += 5.0
    assert not torch.allclose(net(x2)[20], net(x)[20])  # a trial context carries step 3 to step 20


@pytest.mark.parametrize("t", [37, 40])  # a last window cut short, and whole windows
def test_windowed_attention_equals_the_full_pass_and_falls_back_past_its_window(t):
    """SNAIL(window=w): with every segment at most w steps (an episode's step limit), the full pass computes
    its attention in windows, linear in T, and gives what the T x T pass gives, steps cached one by one
    included; a sequence with a longer segment takes the T x T pass (exact either way)."""
    w, b = 8, 3
    full_net = SNAIL(8, seq_len=w)
    windowed = SNAIL(8, seq_len=w, window=w)
    windowed.load_state_dict(full_net.state_dict())
    x = torch.randn(t, b, 8)
    starts = torch.zeros(t, b, dtype=torch.bool)
    for j in range(b):  # episodes of 1..w steps
        i = 0
        while i < t:
            starts[i, j] = True
            i += int(torch.randint(1, w + 1, ()))
    segments = torch.cumsum(starts.long(), 0)
    ref, got = full_net(x, segments), windowed(x, segments)
    assert (got - ref).abs().max() < 1e-5
    assert (_cached_steps(windowed, x, starts) - got).abs().max() < 1e-5
    x2 = x.clone()
    x2[t // 2] += 5.0  # causal and blind to other segments on the windowed path too
    other = segments != segments[t // 2]
    assert (windowed(x2, segments) - got)[other].abs().max() < 1e-6
    long = segments.clone()
    long[:, 0] = 1  # slot 0: one segment of t steps, longer than the window
    assert (windowed(x, long) - full_net(x, long)).abs().max() < 1e-6


def test_primed_prefix_equals_the_full_pass_over_prefix_and_context():
    snail = SNAIL(8, seq_len=40)
    p, t, b = 12, 20, 3
    prefix, x = torch.randn(p, b, 8), torch.randn(t, b, 8)
    valid = torch.rand(p, b) > 0.3
    valid[:, 2] = False  # an empty bank
    full = snail(torch.cat([prefix, x]), prefix_valid=valid)[p:]
    cache = snail.new_cache(b, max_len=8)
    snail.prime(cache, torch.ones(b, dtype=torch.bool), prefix, valid)
    steps = torch.stack([snail.step(x[i], cache) for i in range(t)])
    assert (steps - full).abs().max() < 1e-5
    # Padding changes nothing: the content of invalid prefix steps is ignored.
    prefix2 = prefix.clone()
    prefix2[~valid] = 100.0
    assert torch.equal(snail(torch.cat([prefix2, x]), prefix_valid=valid)[p:], full)


def test_priming_some_slots_mid_trial_restarts_only_them():
    snail = SNAIL(8, seq_len=40)
    p, b = 6, 2
    x = torch.randn(30, b, 8)
    pre_a, pre_b = torch.randn(p, b, 8), torch.randn(p, 1, 8)
    valid_a, valid_b = torch.ones(p, b, dtype=torch.bool), torch.rand(p, 1) > 0.5
    cache = snail.new_cache(b, max_len=8)
    snail.prime(cache, torch.ones(b, dtype=torch.bool), pre_a, valid_a)
    outs = []
    for i in range(30):
        if i == 13:
            snail.prime(cache, torch.tensor([False, True]), pre_b, valid_b)
        outs.append(snail.step(x[i], cache))
    outs = torch.stack(outs)
    ref0 = snail(torch.cat([pre_a[:, :1], x[:, :1]]), prefix_valid=valid_a[:, :1])[p:, 0]
    ref1 = snail(torch.cat([pre_b, x[13:, 1:]]), prefix_valid=valid_b)[p:, 0]
    assert (outs[:, 0] - ref0).abs().max() < 1e-5
    assert (outs[13:, 1] - ref1).abs().max() < 1e-5


def _memory(b, n, length):
    from failmem.models.policy import MemoryTensors

    slot = torch.zeros(b, n, dtype=torch.bool)
    slot[0, :2] = True
    slot[1, :n] = True
    step = slot[None].expand(length, b, n).clone()
    step[:2, 0, 0] = False
    obs = torch.randint(0, 255, (length, b, n, 16, 16, 3), dtype=torch.uint8)
    return MemoryTensors(obs, torch.randint(0, 4, (length, b, n)), torch.randn(length, b, n), step, slot)


@pytest.mark.parametrize(
    "kw",
    [
        dict(core="gru"),
        dict(core="none", context="episode", num_banks=0),
        dict(core="attn", context="episode", num_banks=0),
        dict(core="snail", memory_input="concat"),
        dict(core="snail", num_banks=2),
    ],
    ids=["rl2", "ppo-finetune", "ppo-finetune-attn", "snail-cat", "memory-sf"],
)
def test_every_policy_variant_steps_equal_forward(kw):
    kw = {"num_banks": 1, **kw}
    net = TrialPolicy((16, 16, 3), 4, TINY, trial_steps=12, memory_length=5, memory_capacity=3, **kw)
    t, b = 12, 3
    obs = torch.randint(0, 255, (t, b, 16, 16, 3), dtype=torch.uint8)
    prev_a, prev_r = torch.randint(-1, 4, (t, b)), torch.randn(t, b)
    start = torch.rand(t, b) > 0.7
    start[0] = True
    memory = [_memory(b, 3, 5) for _ in range(kw["num_banks"])]
    logits, values = net(obs, prev_a, prev_r, start, memory)
    state = net.start(b, memory, max_len=t)
    for i in range(t):
        lg, v = net.step(obs[i], prev_a[i], prev_r[i], start[i], state)
        assert (lg - logits[i]).abs().max() < 1e-5 and (v - values[i]).abs().max() < 1e-5


def test_memoryless_policy_ignores_everything_but_the_observation():
    net = TrialPolicy(
        (16, 16, 3), 4, TINY, trial_steps=12, memory_length=5, num_banks=0, core="none", context="episode"
    )
    obs = torch.randint(0, 255, (6, 2, 16, 16, 3), dtype=torch.uint8)
    start = torch.zeros(6, 2, dtype=torch.bool)
    a = net(obs, torch.randint(-1, 4, (6, 2)), torch.randn(6, 2), start, [])[0]
    b = net(obs, torch.randint(-1, 4, (6, 2)), torch.randn(6, 2), start, [])[0]
    assert torch.equal(a, b)


def test_snail_cat_reads_the_bank():
    net = TrialPolicy((16, 16, 3), 4, TINY, trial_steps=12, memory_length=5, memory_capacity=3, memory_input="concat")
    obs = torch.randint(0, 255, (4, 3, 16, 16, 3), dtype=torch.uint8)
    args = (obs, torch.randint(-1, 4, (4, 3)), torch.randn(4, 3), torch.zeros(4, 3, dtype=torch.bool))
    mem = _memory(3, 3, 5)
    empty = _memory(3, 3, 5)
    empty.step_mask[:] = False
    empty.slot_mask[:] = False
    with_mem, without = net(*args, [mem])[0], net(*args, [empty])[0]
    assert not torch.allclose(with_mem[:, 1], without[:, 1])  # task 1 has a full bank
    assert torch.allclose(with_mem[:, 2], without[:, 2])  # task 2's bank is empty in both
