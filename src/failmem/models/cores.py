"""History cores: what carries the context (the trial, or the current episode) into the policy.

Every core maps step features x [T, B, E] to [T, B, out_dim] causally, and runs the same weights one step
at a time with a cache (``new_cache``, ``step``; ``cache.reset(mask)`` starts a new context in some slots).
``segments`` int [T, B] in ``forward`` labels each step's context: a step sees only earlier steps of its
own segment, which is what ``cache.reset`` at a segment's first step does in the cached version.

- ``snail``: :class:`failmem.models.snail.SNAIL` (TC and attention blocks), the paper's history model;
- ``attn``: SNAIL with one causal attention block and no convolutions (PPO-finetune + attention);
- ``gru``: a GRU (RL^2, Duan et al. 2016);
- ``none``: no history, the features pass through (a memoryless policy).
"""

from __future__ import annotations

import torch
from torch import nn

from failmem.errors import ConfigError
from failmem.models.snail import SNAIL

CORES = ("snail", "attn", "gru", "none")


class GRUCache:
    """The GRU's hidden state h [1, B, H]."""

    def __init__(self, hidden: torch.Tensor):
        self.h = hidden

    def reset(self, mask: torch.Tensor) -> None:
        self.h[:, mask] = 0

    def keep(self, idx: torch.Tensor) -> None:
        """Keep the slots idx (int [B']) alone, in that order."""
        self.h = self.h[:, idx]


class GRUCore(nn.Module):
    def __init__(self, in_dim: int, hidden: int):
        super().__init__()
        self.gru = nn.GRU(in_dim, hidden)
        self.out_dim = hidden

    def forward(self, x, segments=None):
        if segments is None:
            return self.gru(x)[0]
        h = x.new_zeros(1, x.shape[1], self.out_dim)
        outs = []
        for t in range(x.shape[0]):
            if t:
                h = h * (segments[t] == segments[t - 1]).to(x.dtype)[None, :, None]
            out, h = self.gru(x[t : t + 1], h)
            outs.append(out[0])
        return torch.stack(outs)

    def new_cache(self, batch: int, max_len: int, device=None) -> GRUCache:
        return GRUCache(torch.zeros(1, batch, self.out_dim, device=device))

    def step(self, x, cache: GRUCache):
        out, cache.h = self.gru(x.unsqueeze(0), cache.h)
        return out[0]


class NullCache:
    def reset(self, mask: torch.Tensor) -> None:
        pass

    def keep(self, idx: torch.Tensor) -> None:
        pass


class NoCore(nn.Module):
    """No history: the output at t is the input at t."""

    def __init__(self, in_dim: int):
        super().__init__()
        self.out_dim = in_dim

    def forward(self, x, segments=None):
        return x

    def new_cache(self, batch: int, max_len: int, device=None) -> NullCache:
        return NullCache()

    def step(self, x, cache: NullCache):
        return x


def make_core(name: str, in_dim: int, seq_len: int, cfg, window: int | None = None) -> nn.Module:
    """A core by name; ``cfg`` is a :class:`failmem.models.policy.ModelConfig`; ``window``: the longest
    segment its full pass is given, if known (:class:`failmem.models.snail.SNAIL`)."""
    if name == "snail":
        blocks = [
            b for _ in range(cfg.snail_pairs) for b in (("tc", cfg.tc_filters), ("attn", cfg.attn_key, cfg.attn_value))
        ]
        return SNAIL(in_dim, seq_len, blocks, window)
    if name == "attn":
        return SNAIL(in_dim, seq_len, [("attn", cfg.attn_key, cfg.attn_value)], window)
    if name == "gru":
        return GRUCore(in_dim, cfg.hidden)
    if name == "none":
        return NoCore(in_dim)
    raise ConfigError(f"core must be one of {', '.join(CORES)} (got {name!r})")
