"""SNAIL (Mishra et al. 2017): dense blocks of dilated causal convolutions and causal attention blocks.

Two ways to run the same weights:

- ``SNAIL.forward(x)``: the whole sequence at once, x [T, B, C_in] -> [T, B, C_out] (training);
- ``SNAIL.step(x_t, cache)``: one step, x_t [B, C_in] -> [B, C_out], with a :class:`SnailCache` holding
  each convolution's last ``dilation`` inputs and each attention block's keys and values (rollouts).

Both are causal: output t depends on inputs 0..t only. The attention softmax is taken over the *keys*
(the last axis of the [query, key] score matrix), with keys after the query masked out. (Several public
ports normalise over the query axis instead, which lets every output see the future.)

Two extensions, both exact between the full pass and the cached steps (tested):

- ``segments`` int [T, B]: step t sees only earlier steps of its own segment (an agent whose context is
  the current episode: the cached version calls ``cache.reset`` where a segment starts).
- a *prefix* (SNAIL + CAT): a sequence of P steps placed before the context, some of them padding
  (``prefix_valid`` False: zero input, never attended to). ``SNAIL.prime`` loads it into the cache of some
  slots at once, which equals running ``forward`` over ``[prefix; context]``.

Each block concatenates its output to its input, so the channel count grows block by block.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F


class DenseBlock(nn.Module):
    """A causal convolution of kernel 2 and dilation d with a gated activation; output concatenated.

    y_t = tanh(W_f [x_{t-d}, x_t]) * sigmoid(W_g [x_{t-d}, x_t]);  out_t = [x_t, y_t]  (x_{t<0} = 0).

    One matmul computes both taps, ``[P x_t, N x_t + b]``, and the past tap is delayed after the
    projection (P x_{t-d} is the delayed P x_t, zero before the start, as that tap has no bias): one
    matmul per layer, and the cache keeps the 2 * filters projected channels, not the input's.
    """

    def __init__(self, in_ch: int, filters: int, dilation: int):
        super().__init__()
        self.dilation, self.in_ch, self.out_ch, self.filters = dilation, in_ch, in_ch + filters, filters
        past, now = nn.Linear(in_ch, 2 * filters, bias=False), nn.Linear(in_ch, 2 * filters)
        self.weight = nn.Parameter(torch.cat([past.weight.detach(), now.weight.detach()]))  # [P; N] [4F, C]
        self.bias = nn.Parameter(now.bias.detach().clone())  # b, of the current tap [2F]
        self._register_load_state_dict_pre_hook(self._merge_taps)

    @staticmethod
    def _merge_taps(state_dict, prefix, *args) -> None:
        """Checkpoints of failmem 0.1 before the taps shared one matmul (``past``, ``now`` linear layers)."""
        if prefix + "past.weight" in state_dict:
            past, now = state_dict.pop(prefix + "past.weight"), state_dict.pop(prefix + "now.weight")
            state_dict[prefix + "weight"] = torch.cat([past, now])
            state_dict[prefix + "bias"] = state_dict.pop(prefix + "now.bias")

    def init_orthogonal(self, gain: float = 1.0) -> None:
        """Each tap's weight orthogonal (as two separate linear layers would be), the bias 0."""
        with torch.no_grad():
            for part in self.weight.split(2 * self.filters):
                nn.init.orthogonal_(part, gain)
            self.bias.zero_()

    def _gate(self, z):
        f, g = z.chunk(2, -1)
        return torch.tanh(f) * torch.sigmoid(g)

    def taps(self, x):
        """x [..., C] -> (P x [..., 2F], N x + b [..., 2F])."""
        return F.linear(x, self.weight, F.pad(self.bias, (2 * self.filters, 0))).split(2 * self.filters, -1)

    def forward(self, x, segments=None, record: list | None = None):
        """x [T, B, C] -> [T, B, C + filters]; segments int [T, B] or None (x_{t-d} = 0 across a segment start).
        ``record``: append the past tap P x [T, B, 2F] (what the cache keeps)."""
        d = self.dilation
        past, now = self.taps(x)
        if record is not None:
            record.append(past)
        past = self.shifted(past, d)
        if segments is not None:
            past = past * (self.shifted(segments, d, fill=-1) == segments).unsqueeze(-1).to(x.dtype)
        return torch.cat([x, self._gate(past + now)], -1)

    @staticmethod
    def shifted(x, d: int, fill=0):
        """x delayed by d steps along time, with ``fill`` before the start."""
        if d >= x.shape[0]:
            return torch.full_like(x, fill)
        return torch.cat([torch.full((d, *x.shape[1:]), fill, dtype=x.dtype, device=x.device), x[:-d]])

    def step(self, x, buf, t: int):
        """x [B, C] at global step t; buf [d, B, 2F] ring of the last d past taps P x (updated in place)."""
        slot = t % self.dilation
        past, now = self.taps(x)
        out = torch.cat([x, self._gate(buf[slot] + now)], -1)
        buf[slot] = past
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

    def forward(self, x, segments=None, record: list | None = None):
        for layer in self.layers:
            x = layer(x, segments, record)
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

    def forward(self, x, key_mask: torch.Tensor | None = None, kv: list | None = None, window=None):
        """x [T, B, C] -> [T, B, C + value_size]. key_mask bool [B, T, T] (True: may attend), optional.
        A query always attends to itself, so no row of the softmax is empty. ``window`` (segments int [B, T],
        w): instead of key_mask, step t sees the earlier steps of its segment, every segment being at most w
        steps long, computed in windows of w queries over 2w keys (the same read-out at O(T w), not O(T^2))."""
        t = x.shape[0]
        q, k, v = (m(x).transpose(0, 1) for m in (self.query, self.key, self.value))  # [B, T, *]
        if kv is not None:
            kv.append((k.transpose(0, 1), v.transpose(0, 1)))
        if window is not None:
            return torch.cat([x, self._windowed(q, k, v, *window).transpose(0, 1)], -1)
        scores = q @ k.transpose(1, 2) / math.sqrt(self.key_size)  # [B, T_query, T_key]
        causal = torch.ones(t, t, dtype=torch.bool, device=x.device).tril()
        allowed = causal if key_mask is None else causal & key_mask
        allowed = allowed | torch.eye(t, dtype=torch.bool, device=x.device)
        scores = scores.masked_fill(~allowed, float("-inf"))
        read = torch.softmax(scores, dim=-1) @ v  # softmax over keys
        return torch.cat([x, read.transpose(0, 1)], -1)

    def _windowed(self, q, k, v, seg, w: int):
        """The segment-causal read-out of q, k, v [B, T, *] where every segment of seg int [B, T] spans at
        most w steps: queries in chunks of w, each over the keys of its chunk and the one before (a key of
        query i's segment lies in i - w < j <= i). Returns [B, T, value_size]."""
        t = q.shape[1]
        n = -(-t // w)
        pad = n * w - t

        def chunks(z, fill):  # [B, T, *] -> [B, n, 2w, *]: chunk c holds steps (c - 1) w .. (c + 1) w - 1
            z = F.pad(z, (0, 0, w, pad), value=fill) if z.dim() == 3 else F.pad(z, (w, pad), value=fill)
            return torch.cat([z[:, :-w].unflatten(1, (n, w)), z[:, w:].unflatten(1, (n, w))], 2)

        qc = F.pad(q, (0, 0, 0, pad)).unflatten(1, (n, w))  # [B, n, w, K]
        kc, vc = chunks(k, 0.0), chunks(v, 0.0)  # [B, n, 2w, *]
        sq = F.pad(seg, (0, pad), value=-1).unflatten(1, (n, w))  # [B, n, w]
        sk = chunks(seg, -2)  # [B, n, 2w]: -2 before the start and after the end, a segment of no query's
        query, key = torch.arange(w, device=q.device)[:, None] + w, torch.arange(2 * w, device=q.device)[None, :]
        allowed = (key <= query) & (sk[:, :, None, :] == sq[..., None])  # [B, n, w, 2w]: causal, same segment
        allowed = allowed | (key == query)  # itself
        scores = qc @ kc.transpose(-1, -2) / math.sqrt(self.key_size)  # [B, n, w, 2w]
        read = torch.softmax(scores.masked_fill(~allowed, float("-inf")), -1) @ vc  # [B, n, w, V]
        return read.flatten(1, 2)[:, :t]

    def step(self, x, keys, values, start, t: int, prefix=None):
        """x [B, C] at global step t; keys [Tmax, B, K], values [Tmax, B, V] (row t written here);
        start int [B]: first global step of each slot's context; prefix: (keys [P, B, K], values [P, B, V],
        valid bool [P, B]) of a primed prefix, attended to before the context, or None."""
        keys[t], values[t] = self.key(x), self.value(x)
        q = self.query(x)  # [B, K]
        # Keys before every slot's context start are masked out anyway: attend from the oldest start only, so
        # that a per-episode context costs its episode's length a step, not the whole trial's.
        lo = int(start.min()) if t else 0
        k, v = keys[lo : t + 1].transpose(0, 1), values[lo : t + 1].transpose(0, 1)  # [B, t+1-lo, *]
        steps = torch.arange(lo, t + 1, device=x.device)
        allowed = steps[None, :] >= start[:, None]  # [B, t+1-lo]
        if prefix is not None:
            pk, pv, pvalid = prefix
            k, v = torch.cat([pk.transpose(0, 1), k], 1), torch.cat([pv.transpose(0, 1), v], 1)
            allowed = torch.cat([pvalid.transpose(0, 1), allowed], 1)
        scores = (k @ q.unsqueeze(-1)).squeeze(-1) / math.sqrt(self.key_size)  # [B, keys]
        scores = scores.masked_fill(~allowed, float("-inf"))
        read = (torch.softmax(scores, dim=-1).unsqueeze(1) @ v).squeeze(1)
        return torch.cat([x, read], -1)


class SNAIL(nn.Module):
    """A stack of TC and attention blocks.

    Args:
        in_dim: input channels.
        seq_len: the sequence length the TC blocks' dilations are sized for (the trial length T).
        blocks: a sequence of ("tc", filters) and ("attn", key_size, value_size).
        window: None, or the longest segment ``forward`` is given (an episode's step limit, for a context of
            one episode): its attention is then computed in windows, at a cost linear in T (the same
            read-out; a sequence with a longer segment takes the full pass).
    """

    def __init__(
        self,
        in_dim: int,
        seq_len: int,
        blocks=(("tc", 16), ("attn", 32, 32), ("tc", 16), ("attn", 32, 32)),
        window: int | None = None,
    ):
        super().__init__()
        self.window = window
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

    def forward(self, x, segments=None, prefix_valid=None, _record: dict | None = None):
        """x [T, B, in_dim] -> [T, B, out_dim].

        Args:
            segments: int [T, B] or None: a step sees only earlier steps of its segment.
            prefix_valid: bool [P, B] or None: the first P steps of x are a prefix whose False entries are
                padding (their input is zeroed and no step attends to them).
        """
        key_mask, window, w = None, None, self.window
        if segments is not None:
            seg = segments.transpose(0, 1)  # [B, T]
            # windows where no segment is longer than w (contiguous ids), else the T x T mask
            if prefix_valid is None and w and x.shape[0] > w and not (seg[:, w:] == seg[:, :-w]).any():
                window = (seg, w)
            else:
                key_mask = seg[:, :, None] == seg[:, None, :]
        if prefix_valid is not None:
            p = prefix_valid.shape[0]
            valid = torch.ones(x.shape[:2], dtype=torch.bool, device=x.device)
            valid[:p] = prefix_valid
            x = x * valid.unsqueeze(-1).to(x.dtype)
            keys_ok = valid.transpose(0, 1)[:, None, :]  # [B, 1, T]
            key_mask = keys_ok if key_mask is None else key_mask & keys_ok
        for block in self.blocks:
            if isinstance(block, TCBlock):
                x = block(x, segments, None if _record is None else _record["conv"])
            else:
                x = block(x, key_mask, None if _record is None else _record["kv"], window)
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
                prefix = None if cache.prefix is None else (*cache.prefix[att], cache.prefix_valid)
                x = block.step(x, cache.keys[att], cache.values[att], cache.start, t, prefix)
                att += 1
        cache.t += 1
        return x

    def prime(self, cache: SnailCache, mask: torch.Tensor, prefix: torch.Tensor, valid: torch.Tensor) -> None:
        """Start a new context in the slots where mask, preceded by a prefix.

        Equal to running ``forward`` over ``[prefix; context]`` with ``prefix_valid = valid`` for those slots.

        Args:
            mask: bool [B].
            prefix: [P, M, in_dim], for the M slots where mask; valid: bool [P, M].
        """
        record = {"conv": [], "kv": []}
        self.forward(prefix, prefix_valid=valid, _record=record)
        cache.reset(mask)
        p, m = valid.shape
        if cache.prefix is None:
            b = cache.batch
            cache.prefix = [(k.new_zeros(p, b, k.shape[-1]), v.new_zeros(p, b, v.shape[-1])) for k, v in record["kv"]]
            cache.prefix_valid = torch.zeros(p, b, dtype=torch.bool, device=valid.device)
        for (pk, pv), (k, v) in zip(cache.prefix, record["kv"]):
            pk[:, mask], pv[:, mask] = k, v
        cache.prefix_valid[:, mask] = valid
        # Dense layer with dilation d at global step t + j (j < d) reads the prefix's past tap at P - d + j.
        for buf, taps in zip(cache.conv, record["conv"]):
            d = buf.shape[0]
            for j in range(d):
                src = taps[p - d + j] if p - d + j >= 0 else torch.zeros_like(taps[0])
                buf[(cache.t + j) % d, mask] = src


class SnailCache:
    """Incremental state of a :class:`SNAIL` for B slots, on a global step clock.

    ``conv[i]`` [d_i, B, 2F] is a ring of the last d_i past taps of dense layer i (zeros before a slot's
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
                    self.conv.append(torch.zeros(layer.dilation, batch, 2 * layer.filters, device=device, dtype=dtype))
            else:
                self.keys.append(torch.zeros(max_len, batch, block.key_size, device=device, dtype=dtype))
                self.values.append(torch.zeros(max_len, batch, block.value_size, device=device, dtype=dtype))
        self.start = torch.zeros(batch, dtype=torch.long, device=device)
        self.prefix: list[tuple[torch.Tensor, torch.Tensor]] | None = None  # per attention block, see prime
        self.prefix_valid: torch.Tensor | None = None  # bool [P, B]

    def reset(self, mask: torch.Tensor) -> None:
        """Start a new, empty context at the next step in the slots where mask (bool [B])."""
        for buf in self.conv:
            buf[:, mask] = 0
        self.start[mask] = self.t
        if self.prefix_valid is not None:
            self.prefix_valid[:, mask] = False

    def keep(self, idx: torch.Tensor) -> None:
        """Keep the slots idx (int [B']) alone, in that order: each keeps its context exactly."""
        self.conv = [buf[:, idx] for buf in self.conv]
        self.keys = [k[:, idx] for k in self.keys]
        self.values = [v[:, idx] for v in self.values]
        self.start = self.start[idx]
        if self.prefix is not None:
            self.prefix = [(k[:, idx], v[:, idx]) for k, v in self.prefix]
            self.prefix_valid = self.prefix_valid[:, idx]
        self.batch = len(idx)

    def grow(self) -> None:
        """Double the key/value capacity (contexts longer than planned, e.g. SNAIL over K test episodes)."""
        self.keys = [torch.cat([k, torch.zeros_like(k)]) for k in self.keys]
        self.values = [torch.cat([v, torch.zeros_like(v)]) for v in self.values]
        self.max_len *= 2
