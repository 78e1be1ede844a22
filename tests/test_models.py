from dataclasses import replace

import pytest
import torch

from failmem.models.encoders import ImpalaCNN, KeypointCNN, SmallCNN
from failmem.models.memory_reader import MemoryReader
from failmem.models.policy import MemoryTensors, ModelConfig, TrialPolicy
from failmem.models.snail import SNAIL, AttentionBlock

TINY = ModelConfig(cnn_dim=32, embed_dim=16, tc_filters=4, attn_key=8, attn_value=8, heads=2, hidden=32)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def test_snail_is_causal():
    """Changing input t changes no output before t, and does change outputs from t on."""
    snail = SNAIL(8, seq_len=30)
    x = torch.randn(30, 4, 8)
    y = snail(x)
    for t in (0, 7, 29):
        x2 = x.clone()
        x2[t:] = torch.randn_like(x2[t:])
        y2 = snail(x2)
        assert torch.equal(y[:t], y2[:t])
        assert not torch.allclose(y[t:], y2[t:])


def test_attention_normalises_over_keys_and_does_not_see_the_future():
    block = AttentionBlock(6, 4, 5)
    x = torch.randn(10, 2, 6)
    out = block(x)
    # Read-out at step 0 can only be v_0 (one key): softmax over keys, not over queries.
    v0 = block.value(x[0])
    assert torch.allclose(out[0, :, 6:], v0, atol=1e-6)
    # A softmax over the query axis would mix later steps into step 0; ours does not depend on them.
    x2 = x.clone()
    x2[1:] += 10
    assert torch.equal(block(x2)[0], out[0])


def test_snail_cached_steps_equal_the_full_pass():
    snail = SNAIL(8, seq_len=20)
    x = torch.randn(40, 3, 8)  # longer than the planned cache: it grows
    full = snail(x)
    cache = snail.new_cache(3, max_len=16)
    steps = torch.stack([snail.step(x[t], cache) for t in range(40)])
    assert (steps - full).abs().max() < 1e-5


def test_snail_cache_reset_starts_a_fresh_context_in_one_slot():
    snail = SNAIL(8, seq_len=20)
    x = torch.randn(25, 2, 8)
    cache = snail.new_cache(2, max_len=32)
    outs = []
    for t in range(25):
        if t == 11:
            cache.reset(torch.tensor([True, False]))
        outs.append(snail.step(x[t], cache))
    outs = torch.stack(outs)
    assert (outs[:, 1] - snail(x[:, 1:2])[:, 0]).abs().max() < 1e-5  # slot 1 untouched
    assert (outs[11:, 0] - snail(x[11:, 0:1])[:, 0]).abs().max() < 1e-5  # slot 0 restarted at 11


def _memory(b=3, n=4, length=5, filled=(2, 4, 0)):
    obs = torch.randint(0, 255, (length, b, n, 16, 16, 3), dtype=torch.uint8)
    slot = torch.zeros(b, n, dtype=torch.bool)
    for i, k in enumerate(filled):
        slot[i, :k] = True
    step = slot[None].expand(length, b, n).clone()
    step[:2, 0, 0] = False  # a short episode, padded at the front
    return MemoryTensors(obs, torch.randint(0, 4, (length, b, n)), torch.randn(length, b, n), step, slot)


def test_memory_reader_empty_bank_gives_zero_and_padding_changes_nothing():
    reader = MemoryReader(16, length=5, heads=2)
    obs_e = torch.randn(7, 3, 16)
    traj = torch.randn(4, 3, 16)
    slots = torch.tensor([[True, True, False, False], [True, False, False, False], [False] * 4])
    m = reader.read(obs_e, traj, slots)
    assert torch.equal(m[:, 2], torch.zeros(7, 16))  # empty bank: m_o = 0
    assert m[:, :2].abs().sum() > 0
    garbage = traj.clone()
    garbage[2:, 0] = 1e3 * torch.randn(2, 16)  # padded slots of task 0
    garbage[1:, 1] = 7.0
    assert torch.allclose(reader.read(obs_e, garbage, slots), m, atol=1e-6)


def test_trajectory_embedding_ignores_padded_steps():
    reader = MemoryReader(16, length=5, heads=2)
    steps = torch.randn(5, 2, 16)
    mask = torch.tensor([[False, True], [False, True], [True, True], [True, True], [True, True]])
    v = reader.embed(steps, mask)
    steps2 = steps.clone()
    steps2[:2, 0] = 100.0
    assert torch.allclose(reader.embed(steps2, mask), v, atol=1e-5)
    assert torch.isfinite(reader.embed(steps, torch.zeros(5, 2, dtype=torch.bool))).all()  # empty slots


def test_max_pooled_read_ignores_padding_and_slot_order_and_sees_every_slot():
    reader = MemoryReader(16, length=5, heads=2, pool="max")
    obs_e = torch.randn(7, 3, 16)
    traj = torch.randn(4, 3, 16)
    slots = torch.tensor([[True, True, False, False], [True, False, False, False], [False] * 4])
    m = reader.read(obs_e, traj, slots)
    assert torch.equal(m[:, 2], torch.zeros(7, 16))
    garbage = traj.clone()
    garbage[2:, 0] = 1e3 * torch.randn(2, 16)
    assert torch.allclose(reader.read(obs_e, garbage, slots), m, atol=1e-6)
    swapped = traj.clone()
    swapped[[0, 1], 0] = traj[[1, 0], 0]
    assert torch.allclose(reader.read(obs_e, swapped, slots)[:, 0], m[:, 0], atol=1e-6)
    # the read sees the second filled slot: dropping it changes task 0's read-out
    one = slots.clone()
    one[0, 1] = False
    assert not torch.allclose(reader.read(obs_e, traj, one)[:, 0], m[:, 0], atol=1e-4)


def test_read_pool_and_trunk_layers_are_checked_by_name():
    from failmem.errors import ConfigError

    with pytest.raises(ConfigError, match="--model.read-pool"):
        replace(TINY, read_pool="sum").validate()
    with pytest.raises(ConfigError, match="--model.trunk-layers"):
        replace(TINY, trunk_layers=0).validate()
    from failmem.config import preset, validate

    with pytest.raises(ConfigError, match="--model.read-film needs an agent with a memory reader"):
        validate(replace(preset("smoke"), agent="snail", model=replace(preset("smoke").model, read_film=True)))
    with pytest.raises(ConfigError, match="--model.read-film needs a memory reader"):
        TrialPolicy((16, 16, 3), 4, replace(TINY, read_film=True), trial_steps=4, memory_length=2, num_banks=0)


def test_film_starts_as_the_papers_function_and_then_modulates_the_history():
    """With gamma = beta = 0 the FiLM net computes what the paper's net with the same weights computes;
    with weights, a change of the bank changes the history's features only through the read-out."""
    torch.manual_seed(0)
    plain = TrialPolicy((16, 16, 3), 4, TINY, trial_steps=6, memory_length=5, num_banks=1)
    film = TrialPolicy((16, 16, 3), 4, replace(TINY, read_film=True), trial_steps=6, memory_length=5, num_banks=1)
    missing, unexpected = film.load_state_dict(plain.state_dict(), strict=False)
    assert set(missing) == {"film.weight", "film.bias"} and not unexpected
    torch.nn.init.zeros_(film.film.weight)
    torch.nn.init.zeros_(film.film.bias)
    t, b = 6, 3
    obs = torch.randint(0, 255, (t, b, 16, 16, 3), dtype=torch.uint8)
    args = (obs, torch.randint(-1, 4, (t, b)), torch.randn(t, b), torch.rand(t, b) > 0.7, [_memory()])
    for a, c in zip(plain(*args), film(*args)):
        torch.testing.assert_close(a, c)
    torch.nn.init.normal_(film.film.weight, std=0.3)
    assert not torch.allclose(plain(*args)[0], film(*args)[0], atol=1e-4)


@pytest.mark.parametrize(
    "num_banks,encoder,pool,trunk",
    [
        (0, "small", "none", 1),
        (1, "small", "none", 1),
        (2, "small", "none", 1),
        (1, "keypoints", "none", 1),
        (1, "small", "max", 1),
        (1, "small", "none", 3),
        (2, "small", "film", 1),
    ],
)
def test_policy_step_equals_forward(num_banks, encoder, pool, trunk):
    film = pool == "film"
    cfg = replace(TINY, encoder=encoder, read_pool="none" if film else pool, trunk_layers=trunk, read_film=film)
    net = TrialPolicy((16, 16, 3), 4, cfg, trial_steps=12, memory_length=5, num_banks=num_banks)
    assert sum(isinstance(m, torch.nn.Linear) for m in net.trunk) == trunk
    if film:  # it starts as the paper's function; give it weights so that the test sees the modulation
        assert not net.film.weight.any()
        torch.nn.init.normal_(net.film.weight, std=0.3)
    t, b = 12, 3
    obs = torch.randint(0, 255, (t, b, 16, 16, 3), dtype=torch.uint8)
    prev_a = torch.randint(-1, 4, (t, b))
    prev_r = torch.randn(t, b)
    start = torch.rand(t, b) > 0.7
    memory = [_memory() for _ in range(num_banks)]
    logits, values = net(obs, prev_a, prev_r, start, memory)
    state = net.start(b, memory, max_len=t)
    for i in range(t):
        lg, v = net.step(obs[i], prev_a[i], prev_r[i], start[i], state)
        assert (lg - logits[i]).abs().max() < 1e-5 and (v - values[i]).abs().max() < 1e-5


def test_policy_refresh_memory_replaces_only_masked_slots():
    net = TrialPolicy((16, 16, 3), 4, TINY, trial_steps=8, memory_length=5, num_banks=1)
    mem_a, mem_b = _memory(), _memory(filled=(1, 1, 3))
    state = net.start(3, [mem_a], 8)
    mask = torch.tensor([False, False, True])
    net.refresh_memory(state, mask, [mem_b.index(mask)])
    ref = net.start(3, [mem_b], 8)
    assert torch.allclose(state.traj[0][:, 2], ref.traj[0][:, 2], atol=1e-6)
    assert torch.equal(state.slot_mask[0][2], mem_b.slot_mask[2])
    fresh = net.start(3, [mem_a], 8)
    assert torch.equal(state.traj[0][:, :2], fresh.traj[0][:, :2])


def test_encoders_shapes_and_bf16_close_to_fp32():
    x = torch.randint(0, 255, (5, 64, 64, 3), dtype=torch.uint8)
    enc = ImpalaCNN((64, 64, 3), out_dim=256, chunk=2)
    assert enc(x).shape == (5, 256)
    fp32 = enc(x)
    enc.bf16 = True
    bf16 = enc(x)
    assert bf16.dtype == torch.float32 and (bf16 - fp32).abs().max() < 0.05 * fp32.abs().max() + 1e-3
    small = SmallCNN((16, 16, 3), out_dim=64)
    assert small(torch.zeros(0, 16, 16, 3, dtype=torch.uint8)).shape == (0, 64)


def test_coord_channels_tell_apart_images_that_differ_only_by_position():
    """Two images with the same black pixel at different cells give different features through the
    coordinate channels even when the CNN's image weights are zero."""
    enc = SmallCNN((16, 16, 3), out_dim=8, coords=True)
    with torch.no_grad():
        enc.conv0.weight[:, :3] = 0  # blind to the image itself
    x = torch.zeros(1, 16, 16, 3, dtype=torch.uint8)
    assert enc.conv0.in_channels == 5
    assert torch.equal(enc(x), enc(x + 255))  # only the coordinates are seen: same features
    assert enc.grid[0, 0, 0, 0] == -1 and enc.grid[0, 1, 0, -1] == 1


def test_keypoints_are_the_position_of_what_a_channel_detects():
    """A channel that fires only on black pixels puts its keypoint on the black pixel: moving the pixel
    moves the keypoint to that pixel's (column, row) in [-1, 1]."""
    enc = KeypointCNN((16, 16, 3), channels=2, out_dim=8, invert=True)
    with torch.no_grad():
        for conv in (enc.conv0, enc.conv1):
            conv.weight.zero_()
            conv.bias.zero_()
        enc.conv0.weight[0, :, 1, 1] = 1.0  # centre tap: inverted black = 1 in every channel -> 3
        enc.conv0.bias[0] = -2.0  # only black pixels pass the ReLU
        enc.conv1.weight[0, 0, 1, 1] = 1.0
        enc.log_temperature.fill_(5.0)  # sharp softmax
    for row, col in [(0, 0), (3, 12), (15, 7)]:
        x = torch.full((1, 16, 16, 3), 255, dtype=torch.uint8)
        x[0, row, col] = 0
        kp = enc.keypoints(enc.prepare(x))  # [1, 2, 3]
        assert torch.allclose(kp[0, 0, :2], torch.tensor([col / 7.5 - 1, row / 7.5 - 1]), atol=1e-4)
        assert kp[0, 0, 2] == 1.0  # the peak: 3 - 2
    out = enc(torch.randint(0, 255, (4, 16, 16, 3), dtype=torch.uint8))
    assert out.shape == (4, 8) and torch.isfinite(out).all()


@pytest.mark.parametrize("grad", [True, False])
def test_memory_cnn_grad_decides_whether_stored_frames_train_the_cnn(grad):
    net = TrialPolicy((16, 16, 3), 4, replace(TINY, memory_cnn_grad=grad), trial_steps=8, memory_length=5)
    trajs, _ = net.embed_memory([_memory()])
    (trajs[0] * torch.randn_like(trajs[0])).sum().backward()  # not .sum(): a LayerNorm's output sums to 0
    cnn_grads = [p.grad for p in net.encoder.parameters()]
    assert all(g is not None and g.abs().sum() > 0 for g in cnn_grads) == grad
    assert all(g is None for g in cnn_grads) == (not grad)
    assert net.memory.readers[0].query.grad is not None  # the reader itself still learns


def test_checkpoints_from_before_the_memory_input_component_load():
    """The reader's parts sat on the policy (``obs_embed``, ``memory_phi``, ``readers``) and the core was
    called ``snail``: such a state dict loads into today's policy and computes the same numbers."""
    net = TrialPolicy((16, 16, 3), 4, TINY, trial_steps=8, memory_length=5, num_banks=1)
    renames = {"memory.obs_embed.": "obs_embed.", "memory.phi.": "memory_phi.", "memory.readers.": "readers."}
    renames["core."] = "snail."
    old = {}
    for key, value in net.state_dict().items():
        new_prefix = next((p for p in renames if key.startswith(p)), None)
        old[key if new_prefix is None else renames[new_prefix] + key[len(new_prefix) :]] = value
    assert "readers.0.query" in old and "memory.readers.0.query" not in old
    loaded = TrialPolicy((16, 16, 3), 4, TINY, trial_steps=8, memory_length=5, num_banks=1)
    loaded.load_state_dict(old)
    obs = torch.randint(0, 255, (8, 3, 16, 16, 3), dtype=torch.uint8)
    args = (obs, torch.randint(-1, 4, (8, 3)), torch.randn(8, 3), torch.rand(8, 3) > 0.7, [_memory()])
    for a, b in zip(net(*args), loaded(*args)):
        assert torch.equal(a, b)


@pytest.mark.parametrize("pool", ["none", "max"])
def test_read_with_per_step_slots_equals_each_step_read_alone(pool):
    """Snapshots by episode: slot_mask [T, B, N] (each step its own subset) against one step at a time."""
    reader = MemoryReader(16, length=5, heads=2, pool=pool)
    obs_e, traj = torch.randn(6, 3, 16), torch.randn(4, 3, 16)
    slots = torch.rand(6, 3, 4) > 0.4
    m = reader.read(obs_e, traj, slots)
    for t in range(6):
        assert torch.allclose(m[t], reader.read(obs_e[t], traj, slots[t]), atol=1e-6)
