"""Observation encoders (uint8 images -> feature vectors) and the step features Phi.

Every encoder takes uint8 images [M, H, W, C] (channels last, as the envs return them) and gives float
features [M, out_dim]. ``Encoder.chunk`` bounds how many frames go through the CNN at once, so a whole
rollout or memory snapshot can be encoded without a large peak of activation memory.
"""

from __future__ import annotations

import functools
import math

import torch
from torch import nn
from torch.nn import functional as F

ENCODERS = ("impala", "small", "nature", "keypoints")
#: The smallest image side each encoder can read (the DQN CNN's 8/4, 4/2 and 3/1 kernels need 36 pixels).
MIN_SIDE = {"impala": 1, "small": 1, "nature": 36, "keypoints": 1}


class ResidualBlock(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.conv0 = nn.Conv2d(channels, channels, 3, padding=1)
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x):
        return x + self.conv1(F.relu(self.conv0(F.relu(x))))


class ImpalaStage(nn.Module):
    """A conv, a 3x3 max-pool of stride 2 and two residual blocks (Espeholt et al. 2018)."""

    def __init__(self, in_ch: int, out_ch: int):
        super().__init__()
        self.conv = nn.Conv2d(in_ch, out_ch, 3, padding=1)
        self.res0, self.res1 = ResidualBlock(out_ch), ResidualBlock(out_ch)

    def forward(self, x):
        x = F.max_pool2d(self.conv(x), 3, stride=2, padding=1)
        return self.res1(self.res0(x))


@functools.cache
def _native_bf16(device_type: str, index: int | None) -> bool:
    if device_type == "cuda":
        return torch.cuda.is_bf16_supported()
    if device_type == "cpu":
        cpu = getattr(torch, "cpu", None)
        checks = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
        return any(getattr(cpu, name, lambda: False)() for name in checks)
    return False


def native_bf16(device: torch.device) -> bool:
    """Whether ``device`` computes bf16 in hardware (a CUDA GPU with bf16, a CPU with AVX-512 BF16 or AMX)."""
    return _native_bf16(device.type, device.index)


class Encoder(nn.Module):
    """Base class: uint8 [M, H, W, C] -> float [M, out_dim], with optional bf16 autocast on CPU.

    Args:
        bf16: run the convolutions under bf16 autocast (channels_last memory; faster on CPUs with
            AMX/AVX-512 BF16 and on GPUs, see docs/performance.md); the output is cast back to float32.
            ``True``/``False``, or ``"auto"``: on where the device computes bf16 natively
            (:func:`native_bf16`), off elsewhere (emulated bf16 is slower than fp32).
        chunk: at most this many frames per CNN call (0: no limit).
        invert: feed 1 - x/255 instead of x/255, so that a bright background (the gridworld's white
            floor) is 0 and only the objects drive the first convolution. On the gridworld this is the
            difference between learning and not: with a white floor every frame looks alike to a freshly
            initialised CNN (docs/presets.md).
    """

    out_dim: int

    def __init__(self, bf16: bool = False, chunk: int = 0, invert: bool = False):
        super().__init__()
        self.bf16, self.chunk, self.invert = bf16, chunk, invert

    def cnn(self, x: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def prepare(self, obs: torch.Tensor) -> torch.Tensor:
        """uint8 [M, H, W, C] -> the CNN's float input [M, C, H, W] in [0, 1], in channels_last memory
        (the envs' own layout: the permute is free, and the conversion reads the frames in order)."""
        x = obs.permute(0, 3, 1, 2).to(torch.float32)  # keeps the channels_last strides
        return torch.rsub(x, 1.0, alpha=1 / 255.0) if self.invert else x.mul_(1 / 255.0)

    def _encode(self, obs: torch.Tensor) -> torch.Tensor:
        x = self.prepare(obs)
        if self.bf16 is True or (self.bf16 == "auto" and native_bf16(x.device)):
            with torch.autocast(x.device.type, dtype=torch.bfloat16):
                return self.cnn(x).float()
        return self.cnn(x)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if obs.shape[0] == 0:
            return obs.new_zeros((0, self.out_dim), dtype=torch.float32)
        if self.chunk and obs.shape[0] > self.chunk:
            return torch.cat([self._encode(part) for part in obs.split(self.chunk)])
        return self._encode(obs)


class ImpalaCNN(Encoder):
    """The IMPALA-CNN of the paper: 3 stages of 16/32/32 channels, then FC to ``out_dim`` (256)."""

    def __init__(self, obs_shape: tuple[int, int, int], channels=(16, 32, 32), out_dim: int = 256, **kw):
        super().__init__(**kw)
        h, w, c = obs_shape
        stages, in_ch = [], c
        for ch in channels:
            stages.append(ImpalaStage(in_ch, ch))
            in_ch = ch
            h, w = math.ceil(h / 2), math.ceil(w / 2)
        self.stages = nn.Sequential(*stages)
        self.fc = nn.Linear(in_ch * h * w, out_dim)
        self.out_dim = out_dim

    def cnn(self, x):
        return F.relu(self.fc(F.relu(self.stages(x)).flatten(1)))


class SmallCNN(Encoder):
    """A small CNN for low-resolution images (16x16): conv 3x3, conv 3x3 stride 2, FC.

    With ``coords`` two channels holding each pixel's row and column (in [-1, 1]) are appended to the
    image (CoordConv, Liu et al. 2018), which makes "where is X relative to Y" a linear read-out.
    """

    def __init__(
        self, obs_shape: tuple[int, int, int], channels=(16, 32), out_dim: int = 128, coords: bool = False, **kw
    ):
        super().__init__(**kw)
        h, w, c = obs_shape
        self.coords = coords
        if coords:
            rows = torch.linspace(-1, 1, h).view(1, 1, h, 1).expand(1, 1, h, w)
            cols = torch.linspace(-1, 1, w).view(1, 1, 1, w).expand(1, 1, h, w)
            self.register_buffer("grid", torch.cat([rows, cols], 1), persistent=False)
        self.conv0 = nn.Conv2d(c + 2 * coords, channels[0], 3, padding=1)
        self.conv1 = nn.Conv2d(channels[0], channels[1], 3, stride=2, padding=1)
        self.fc = nn.Linear(channels[1] * math.ceil(h / 2) * math.ceil(w / 2), out_dim)
        self.out_dim = out_dim

    def cnn(self, x):
        if self.coords:
            x = torch.cat([x, self.grid.expand(x.shape[0], -1, -1, -1).to(x.dtype)], 1)
        x = F.relu(self.conv1(F.relu(self.conv0(x))))
        return F.relu(self.fc(x.flatten(1)))


class NatureCNN(Encoder):
    """The DQN CNN (Mnih et al. 2015) for 64x64 images: 8x8/4, 4x4/2, 3x3/1 convolutions, then FC; about
    8x cheaper than the IMPALA-CNN at 64x64 (the CPU presets of the 3D room and the arm)."""

    def __init__(self, obs_shape: tuple[int, int, int], out_dim: int = 256, **kw):
        super().__init__(**kw)
        h, w, c = obs_shape
        self.convs = nn.Sequential(
            nn.Conv2d(c, 32, 8, stride=4),
            nn.ReLU(),
            nn.Conv2d(32, 64, 4, stride=2),
            nn.ReLU(),
            nn.Conv2d(64, 64, 3),
            nn.ReLU(),
        )
        with torch.no_grad():
            n = self.convs(torch.zeros(1, c, h, w)).numel()
        self.fc = nn.Linear(n, out_dim)
        self.out_dim = out_dim

    def cnn(self, x):
        return F.relu(self.fc(self.convs(x).flatten(1)))


class KeypointCNN(Encoder):
    """Where things are: two 3x3 convolutions at full resolution, then a spatial softmax per channel.

    Each of the ``channels`` feature maps becomes a probability map over the image (a softmax over all
    pixels, with a learned temperature), and the encoder outputs its expected (column, row) in [-1, 1] and
    its peak activation: a keypoint per channel (Levine et al. 2016, Finn et al. 2016). A channel that
    fires on black pixels gives the agent's position, one that fires on red gives the red block's; "which
    way is the block" is then a difference of two inputs of the next layer. The plain CNNs must instead
    learn that relation position by position through a fully connected layer, which the gridworld's
    sparse reward teaches slowly: on one-block gridworlds the memoryless agent's training success passes
    0.9 after 0.21M env steps with this encoder and is 0.23 after 0.4M with ``small``
    (docs/results/archive/gridworld-cpu-memory.md).

    Shapes: uint8 [M, H, W, C] -> float [M, out_dim].
    """

    def __init__(self, obs_shape: tuple[int, int, int], channels: int = 16, out_dim: int = 128, **kw):
        super().__init__(**kw)
        h, w, c = obs_shape
        self.conv0 = nn.Conv2d(c, channels, 3, padding=1)
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        cols = torch.linspace(-1, 1, w).view(1, w).expand(h, w).reshape(-1)
        rows = torch.linspace(-1, 1, h).view(h, 1).expand(h, w).reshape(-1)
        self.register_buffer("pixel_xy", torch.stack([cols, rows], 1), persistent=False)  # [H*W, 2]
        self.log_temperature = nn.Parameter(torch.tensor(math.log(10.0)))
        self.fc = nn.Linear(3 * channels, out_dim)
        self.out_dim = out_dim

    def keypoints(self, x: torch.Tensor) -> torch.Tensor:
        """CNN input [M, C, H, W] -> [M, channels, 3]: each channel's expected (column, row) and its peak."""
        maps = self.conv1(F.relu(self.conv0(x)))  # [M, ch, H, W], channels_last, bf16 under autocast
        maps = maps.to(torch.float32, memory_format=torch.contiguous_format).flatten(2)  # [M, ch, H*W], one copy
        return spatial_softmax(maps, self.log_temperature, self.pixel_xy)

    def cnn(self, x):
        return F.relu(self.fc(self.keypoints(x).flatten(1)))


def spatial_softmax_reference(maps: torch.Tensor, log_temperature: torch.Tensor, pixel_xy: torch.Tensor):
    """The keypoints of :class:`KeypointCNN` in plain autograd ops (the definition; tests compare with it).

    maps [M, ch, P], log_temperature [], pixel_xy [P, 2] -> [M, ch, 3]: the expected (column, row) under
    softmax(maps * exp(log_temperature)) over the P pixels, and max(maps)."""
    attn = torch.softmax(maps * log_temperature.exp(), -1)
    return torch.cat([attn @ pixel_xy, maps.amax(-1, keepdim=True)], -1)


class _SpatialSoftmax(torch.autograd.Function):
    """:func:`spatial_softmax_reference` with a hand-written backward: a few in-place passes over the
    [M, ch, P] maps instead of autograd's chain of temporaries, and no [M*ch, 2] x [2, P] matmul. With a = softmax(s),
    s = maps * tau, xy = sum_p a_p xy_p and incoming gradients (g_x, g_y, g_peak):

        ds_p = a_p * (g_x (x_p - x) + g_y (y_p - y))      dmaps = tau * ds + g_peak * onehot(argmax)
        d log_tau = sum_p ds_p * s_p
    """

    @staticmethod
    def forward(ctx, maps, log_temperature, pixel_xy):
        tau = log_temperature.exp()
        attn = torch.softmax(maps * tau, -1)
        xy = attn @ pixel_xy  # [M, ch, 2]
        peak, where = maps.max(-1)
        ctx.save_for_backward(maps, attn, xy, where, tau, pixel_xy)
        return torch.cat([xy, peak.unsqueeze(-1)], -1)

    @staticmethod
    def backward(ctx, grad):
        maps, attn, xy, where, tau, pixel_xy = ctx.saved_tensors
        g_xy, g_peak = grad[..., :2], grad[..., 2]
        # [g_x, g_y, -(g_x x + g_y y)] @ [[x_p], [y_p], [1]]: one matmul (broadcast products are slower)
        lhs = torch.cat([g_xy, -(g_xy * xy).sum(-1, keepdim=True)], -1).reshape(-1, 3)
        rhs = torch.cat([pixel_xy.T, pixel_xy.new_ones(1, pixel_xy.shape[0])])
        ds = (lhs @ rhs).view_as(maps).mul_(attn)  # [M, ch, P]
        g_log_temperature = (tau * torch.dot(ds.reshape(-1), maps.reshape(-1))).reshape(tau.shape)
        ds.mul_(tau).scatter_add_(-1, where.unsqueeze(-1), g_peak.unsqueeze(-1))
        return ds, g_log_temperature, None


def spatial_softmax(maps: torch.Tensor, log_temperature: torch.Tensor, pixel_xy: torch.Tensor) -> torch.Tensor:
    """Keypoints of feature maps: [M, ch, P] -> [M, ch, 3] (see :func:`spatial_softmax_reference`)."""
    return _SpatialSoftmax.apply(maps, log_temperature, pixel_xy.to(maps.dtype))


def make_encoder(
    name: str,
    obs_shape: tuple[int, int, int],
    out_dim: int,
    bf16: bool | str,
    chunk: int,
    coords: bool = False,
    invert: bool = False,
) -> Encoder:
    from failmem.errors import ConfigError

    if name in MIN_SIDE and min(obs_shape[:2]) < MIN_SIDE[name]:
        fits = ", ".join(e for e, side in MIN_SIDE.items() if side <= min(obs_shape[:2]))
        raise ConfigError(
            f"--model.encoder {name} needs images of at least {MIN_SIDE[name]}x{MIN_SIDE[name]} pixels (the env "
            f"gives {obs_shape[0]}x{obs_shape[1]}): use --model.encoder {fits.replace(', ', ' or ')}, or a larger view"
        )
    if name == "impala":
        return ImpalaCNN(obs_shape, out_dim=out_dim, bf16=bf16, chunk=chunk, invert=invert)
    if name == "small":
        return SmallCNN(obs_shape, out_dim=out_dim, coords=coords, bf16=bf16, chunk=chunk, invert=invert)
    if name == "keypoints":
        return KeypointCNN(obs_shape, out_dim=out_dim, bf16=bf16, chunk=chunk, invert=invert)
    if name == "nature":
        return NatureCNN(obs_shape, out_dim=out_dim, bf16=bf16, chunk=chunk, invert=invert)
    raise ConfigError(f"--model.encoder must be one of {', '.join(ENCODERS)} (got {name!r})")


class StepFeatures(nn.Module):
    """Phi(observation features, action, reward) -> E: one linear layer and a ReLU.

    The action is one-hot with one extra index for "no action" (the start of a context, NO_ACTION = -1);
    the reward enters as its value and as its sign, so +5 and -1 are told apart at any scale.

    Shapes: feats [..., F], action int [...], reward float [...] -> [..., E].
    """

    def __init__(self, feat_dim: int, num_actions: int, embed_dim: int, extra: int = 0):
        super().__init__()
        self.num_actions = num_actions
        self.proj = nn.Linear(feat_dim + num_actions + 1 + 3 + extra, embed_dim)

    def forward(self, feats, action, reward, *extra):
        onehot = F.one_hot(torch.where(action < 0, self.num_actions, action), self.num_actions + 1).to(feats.dtype)
        r = reward.to(feats.dtype).unsqueeze(-1)
        parts = [feats, onehot, r, (r > 0).to(feats.dtype), (r < 0).to(feats.dtype)]
        parts += [e.to(feats.dtype).unsqueeze(-1) for e in extra]
        return F.relu(self.proj(torch.cat(parts, -1)))
