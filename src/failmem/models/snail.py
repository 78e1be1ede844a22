"""SNAIL (Mishra et al. 2017): dense blocks of dilated causal convolutions and causal attention blocks.

Two ways to run the same weights:

- ``SNAIL.forward(x)``: the whole sequence at once, x [T, B, C_in] -> [T, B, C_out] (training);
- ``SNAIL.step(x_t, cache)``: one step, x_t [B, C_in] -> [B, C_out], with a :class:`SnailCache` holding
  each convolution's last ``dilation`` inputs and each attention block's keys and values (rollouts).

Both are causal: output t depends on inputs 0..t only. The attention softmax is taken over the *keys*
(the last axis of the [query, key] score matrix), with keys after the query masked out. (Several public
ports normalise over the query axis instead, which lets every output see the future.)

Each block concatenates its output to its input, so the channel count grows block by block.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class DenseBlock(nn.Module):
    """A causal convolution of kernel 2 and dilation d with a gated activation; output concatenated.

    y_t = tanh(W_f [x_{t-d}, x_t]) * sigmoid(W_g [x_{t-d}, x_t]);  out_t = [x_t, y_t]  (x_{t<0} = 0).
    """

    def __init__(self, in_ch: int, filters: int, dilation: int):
        super().__init__()
        self.dilation, self.in_ch, self.out_ch = dilation, in_ch, in_ch + filters
        self.past = nn.Linear(in_ch, 2 * filters, bias=False)  # weight on x_{t-d}
        self.now = nn.Linear(in_ch, 2 * filters)  # weight on x_t

    def _gate(self, z):
        f, g = z.chunk(2, -1)
        return torch.tanh(f) * torch.sigmoid(g)

    def forward(self, x):
        """x [T, B, C] -> [T, B, C + filters]."""
        d = self.dilation
        past = (
            torch.cat([x.new_zeros((min(d, x.shape[0]), *x.shape[1:])), x[:-d]])
            if d < x.shape[0]
            else torch.zeros_like(x)
        )
        return torch.cat([x, self._gate(self.past(past) + self.now(x))], -1)

    def step(self, x, buf, t: int):
        """x [B, C] at global step t; buf [d, B, C] ring of the last d inputs (updated in place)."""
        slot = t % self.dilation
        out = torch.cat([x, self._gate(self.past(buf[slot]) + self.now(x))], -1)
        buf[slot] = x
        return out


class TCBlock(nn.Module):
    """Dense blocks with dilations 1, 2, 4, ... up to the first power of two >= seq_len / 2."""

    def __init__(self, in_ch: int, seq_len: int, filters: int):
        super().__init__()
        n = max(1, math.ceil(math.log2(max(seq_len, 2))))
        self.layers = nn.ModuleList()
        ch = in_ch
        for i in range(n):
            self.layers.append(DenseBlock(ch, filters, 2**i))
            ch += filters
        self.out_ch = ch

    def forward(self, x):
        for layer in self.layers:
            x = layer(x)
        return x


class AttentionBlock(nn.Module):
    """Causal single-head soft attention; its read-out is concatenated to the input.

    scores[i, j] = q_i . k_j / sqrt(key_size) for keys j <= i; softmax over j (the keys).
    """

    def __init__(self, in_ch: int, key_size: int, value_size: int):
        super().__init__()
        self.key_size, self.value_size = key_size, value_size
        self.query = nn.Linear(in_ch, key_size)
        self.key = nn.Linear(in_ch, key_size)
        self.value = nn.Linear(in_ch, value_size)
        self.out_ch = in_ch + value_size

    def forward(self, x, key_mask: torch.Tensor | None = None):
        """x [T, B, C] -> [T, B, C + value_size]. key_mask bool [B, T, T] (True: may attend), optional."""
        t = x.shape[0]
        q, k, v = (m(x).transpose(0, 1) for m in (self.query, self.key, self.value))  # [B, T, *]
        scores = q @ k.transpose(1, 2) / math.sqrt(self.key_size)  # [B, T_query, T_key]
        allowed = torch.ones(t, t, dtype=torch.bool, device=x.device).tril()
        if key_mask is not None:
            allowed = allowed & key_mask
        scores = scores.masked_fill(~allowed, float("-inf"))
        read = torch.softmax(scores, dim=-1) @ v  # softmax over keys
        return torch.cat([x, read.transpose(0, 1)], -1)

    def step(self, x, keys, values, start, t: int):
        """x [B, C] at global step t; keys [Tmax, B, K], values [Tmax, B, V] (row t written here);
        start int [B]: first global step of each slot's context."""
        keys[t], values[t] = self.key(x), self.value(x)
        q = self.query(x)  # [B, K]
        k, v = keys[: t + 1].transpose(0, 1), values[: t + 1].transpose(0, 1)  # [B, t+1, *]
        scores = (k @ q.unsqueeze(-1)).squeeze(-1) / math.sqrt(self.key_size)  # [B, t+1]
        steps = torch.arange(t + 1, device=x.device)
        scores = scores.masked_fill(steps[None, :] < start[:, None], float("-inf"))
        read = (torch.softmax(scores, dim=-1).unsqueeze(1) @ v).squeeze(1)
        return torch.cat([x, read], -1)


class SNAIL(nn.Module):
    """A stack of TC and attention blocks.

    Args:
        in_dim: input channels.
        seq_len: the sequence length the TC blocks' dilations are sized for (the trial length T).
        blocks: a sequence of ("tc", filters) and ("attn", key_size, value_size).
    """

    def __init__(self, in_dim: int, seq_len: int, blocks=(("tc", 16), ("attn", 32, 32), ("tc", 16), ("attn", 32, 32))):
        super().__init__()
        self.blocks = nn.ModuleList()
        ch = in_dim
        for spec in blocks:
            if spec[0] == "tc":
                block = TCBlock(ch, seq_len, spec[1])
            elif spec[0] == "attn":
                block = AttentionBlock(ch, spec[1], spec[2])
            else:
                raise ValueError(f"unknown SNAIL block {spec[0]!r}: use 'tc' or 'attn'")
            self.blocks.append(block)
            ch = block.out_ch
        self.in_dim, self.out_dim = in_dim, ch

    def forward(self, x):
        """x [T, B, in_dim] -> [T, B, out_dim]."""
        for block in self.blocks:
            x = block(x)
        return x

    def new_cache(self, batch: int, max_len: int, device=None, dtype=torch.float32) -> SnailCache:
        return SnailCache(self, batch, max_len, device, dtype)

    def step(self, x, cache: SnailCache):
        """x [B, in_dim] -> [B, out_dim]; advances the cache by one step."""
        t = cache.t
        if t >= cache.max_len:
            cache.grow()
        conv, att = 0, 0
        for block in self.blocks:
            if isinstance(block, TCBlock):
                for layer in block.layers:
                    x = layer.step(x, cache.conv[conv], t)
                    conv += 1
            else:
                x = block.step(x, cache.keys[att], cache.values[att], cache.start, t)
                att += 1
        cache.t += 1
        return x


class SnailCache:
    """Incremental state of a :class:`SNAIL` for B slots, on a global step clock.

    ``conv[i]`` [d_i, B, C_i] is a ring of the last d_i inputs of dense layer i (zeros before a slot's
    context starts, which is exactly the zero padding of the full pass); ``keys[j]``/``values[j]``
    [max_len, B, *] hold attention block j's keys and values by global step; ``start`` [B] is the global
    step at which each slot's context began. ``reset(mask)`` starts a new context in some slots.
    """

    def __init__(self, snail: SNAIL, batch: int, max_len: int, device=None, dtype=torch.float32):
        self.t, self.max_len, self.batch = 0, max_len, batch
        self.conv, self.keys, self.values = [], [], []
        for block in snail.blocks:
            if isinstance(block, TCBlock):
                for layer in block.layers:
                    self.conv.append(torch.zeros(layer.dilation, batch, layer.in_ch, device=device, dtype=dtype))
            else:
                self.keys.append(torch.zeros(max_len, batch, block.key_size, device=device, dtype=dtype))
                self.values.append(torch.zeros(max_len, batch, block.value_size, device=device, dtype=dtype))
        self.start = torch.zeros(batch, dtype=torch.long, device=device)

    def reset(self, mask: torch.Tensor) -> None:
        """Start a new, empty context at the next step in the slots where mask (bool [B])."""
        for buf in self.conv:
            buf[:, mask] = 0
        self.start[mask] = self.t

    def grow(self) -> None:
        """Double the key/value capacity (contexts longer than planned, e.g. SNAIL over K test episodes)."""
        self.keys = [torch.cat([k, torch.zeros_like(k)]) for k in self.keys]
        self.values = [torch.cat([v, torch.zeros_like(v)]) for v in self.values]
        self.max_len *= 2
