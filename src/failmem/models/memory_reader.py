"""The memory reader (paper sections 2.1 and 2.2).

1. Each stored trajectory tau_n (its L step features) goes through a Transformer encoder, and a decoder
   with one learned query g pools it into one vector: v_tau = Decoder(g, Encoder(Phi(tau))) in R^E.
   This depends only on the bank, so it is computed once per trial (or test episode), not per step.
2. The current observation's embedding v'_o attends over the N trajectory vectors (multi-head, padding
   masked), and a GRU-style gate merges the read-out m_d with v'_o:

       r = sigma(W_r m_d + U_r v'_o)      z = sigma(W_z m_d + U_z v'_o)
       y = tanh(W_g m_d + U_g (r * v'_o))  m_o = (1 - z) * y + z * v'_o

   m_o = 0 where the bank is empty.

Beyond the paper (``pool="max"``, off by default): m_d + W_p max_n ReLU(U_p v_tau_n) replaces m_d, a
max over the stored (unmasked) trajectories that says whether *some* slot holds a feature, however many
slots there are and whichever the query attends to.
"""

from __future__ import annotations

import torch
from torch import nn

#: The reads beyond the attention (MemoryReader's ``pool``; ``--model.read-pool``).
READ_POOLS = ("none", "max")


def _blocked_slots(slot_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(has_memory [...], blocked [..., N]) of slot_mask bool [..., N]: the slots the read's attention must
    not see. An empty bank sees its padding instead (no row of -inf), and its read-out is zeroed after."""
    has_memory = slot_mask.any(-1)
    return has_memory, ~(slot_mask | ~has_memory[..., None])


class MemoryReader(nn.Module):
    """Trajectory embedding and the gated attention read.

    Args:
        embed_dim: E.
        length: L, the stored steps per trajectory (positions are counted from the episode's end).
        heads: attention heads of every attention layer.
        encoder_layers, decoder_layers: depth of the trajectory Transformer.
        pool: ``none`` (the paper's read) or ``max`` (a max-pool over the slots added to the read-out).
    """

    def __init__(
        self, embed_dim: int, length: int, heads: int = 4, encoder_layers: int = 2, decoder_layers: int = 2,
        pool: str = "none",
    ):  # fmt: skip
        super().__init__()
        e = embed_dim
        self.embed_dim, self.length = e, length
        self.position = nn.Parameter(torch.zeros(length, 1, e))  # right-aligned: row L-1 is the last step
        nn.init.normal_(self.position, std=0.02)
        self.encoder = nn.TransformerEncoder(
            nn.TransformerEncoderLayer(e, heads, dim_feedforward=2 * e, dropout=0.0),
            encoder_layers,
            enable_nested_tensor=False,
        )
        self.decoder = nn.TransformerDecoder(
            nn.TransformerDecoderLayer(e, heads, dim_feedforward=2 * e, dropout=0.0), decoder_layers
        )
        self.query = nn.Parameter(torch.randn(1, 1, e) * 0.02)  # g
        self.attend = nn.MultiheadAttention(e, heads, dropout=0.0)
        self.w_r, self.u_r = nn.Linear(e, e), nn.Linear(e, e, bias=False)
        self.w_z, self.u_z = nn.Linear(e, e), nn.Linear(e, e, bias=False)
        self.w_g, self.u_g = nn.Linear(e, e), nn.Linear(e, e, bias=False)
        if pool not in READ_POOLS:
            raise ValueError(f"pool must be one of {READ_POOLS} (got {pool!r})")
        self.pool = nn.Sequential(nn.Linear(e, e), nn.ReLU()) if pool == "max" else None  # U_p
        self.pool_out = nn.Linear(e, e, bias=False) if pool == "max" else None  # W_p

    def embed(self, steps: torch.Tensor, step_mask: torch.Tensor) -> torch.Tensor:
        """Trajectory vectors v_tau.

        Args:
            steps: [L, M, E] step features of M trajectories.
            step_mask: bool [L, M], True on stored steps.

        Returns:
            [M, E]. Rows with no stored step are finite but meaningless (mask them in ``read``).
        """
        if steps.shape[1] == 0:
            return steps.new_zeros((0, self.embed_dim))
        # A trajectory with no step at all would make every attention row -inf: let it see its padding.
        step_mask = step_mask | ~step_mask.any(0, keepdim=True)
        pad = ~step_mask.T  # [M, L], True = ignore
        x = steps + self.position[-steps.shape[0] :]
        enc = self.encoder(x, src_key_padding_mask=pad)
        g = self.query.expand(1, steps.shape[1], self.embed_dim)
        return self.decoder(g, enc, memory_key_padding_mask=pad)[0]

    def attention_weights(self, obs_embed: torch.Tensor, traj: torch.Tensor, slot_mask: torch.Tensor) -> torch.Tensor:
        """The weights of ``read``'s attention over the stored trajectories, per head (for traces; the read
        itself does not compute them).

        Args:
            obs_embed: v'_o, [B, E] (one step).
            traj: v_tau, [N, B, E].
            slot_mask: bool [B, N].

        Returns:
            [B, heads, N]: each head's softmax over the stored slots; exactly 0 on empty slots, and 0
            everywhere for a slot whose bank is empty (its read-out is 0).
        """
        b, n, h = obs_embed.shape[0], traj.shape[0], self.attend.num_heads
        if n == 0:
            return obs_embed.new_zeros((b, h, 0))
        e = self.embed_dim
        w, bias = self.attend.in_proj_weight, self.attend.in_proj_bias
        q = torch.nn.functional.linear(obs_embed, w[:e], bias[:e]).reshape(b, h, 1, e // h)
        k = torch.nn.functional.linear(traj, w[e : 2 * e], bias[e : 2 * e])  # [N, B, E]
        k = k.permute(1, 0, 2).reshape(b, n, h, e // h).transpose(1, 2)  # [B, heads, N, E/h]
        scores = (q @ k.transpose(-1, -2))[:, :, 0] / (e // h) ** 0.5  # [B, heads, N]
        has_memory, blocked = _blocked_slots(slot_mask)
        weights = scores.masked_fill(blocked[:, None], float("-inf")).softmax(-1)
        return weights * has_memory[:, None, None].to(weights.dtype)

    def read(self, obs_embed: torch.Tensor, traj: torch.Tensor, slot_mask: torch.Tensor) -> torch.Tensor:
        """m_o for every step.

        Args:
            obs_embed: v'_o, [T, B, E] (or [B, E] for one step).
            traj: v_tau, [N, B, E].
            slot_mask: bool [B, N], True on stored trajectories; or [T, B, N], the slots each step may
                read (snapshots by episode: each episode reads its own subset of the trial's pool).

        Returns:
            m_o with the shape of obs_embed; exactly 0 for slots whose bank is empty.
        """
        single = obs_embed.dim() == 2
        if single:
            obs_embed = obs_embed.unsqueeze(0)
        if slot_mask.dim() == 2:
            slot_mask = slot_mask.unsqueeze(0)  # the same slots for every step
        has_memory, blocked = _blocked_slots(slot_mask)  # [T or 1, B], [T or 1, B, N]
        if traj.shape[0] == 0:  # (an all-empty bank needs no branch, so no host sync: its m_o is zeroed below)
            out = torch.zeros_like(obs_embed)
            return out[0] if single else out
        if blocked.shape[0] == 1:
            m_d, _ = self.attend(obs_embed, traj, traj, key_padding_mask=blocked[0], need_weights=False)
        else:  # per-step masks: [B * heads, T, N], batch-major as MultiheadAttention expects
            per_step = blocked.transpose(0, 1).repeat_interleave(self.attend.num_heads, 0)
            m_d, _ = self.attend(obs_embed, traj, traj, attn_mask=per_step, need_weights=False)
        if self.pool is not None:  # U_p v_tau >= 0, so a masked slot's 0 never wins the max over filled ones
            p = self.pool(traj).transpose(0, 1)  # [B, N, E]
            pooled = (p * slot_mask[..., None].to(p.dtype)).amax(-2)  # [T or 1, B, E]
            m_d = m_d + self.pool_out(pooled)
        v = obs_embed
        r = torch.sigmoid(self.w_r(m_d) + self.u_r(v))
        z = torch.sigmoid(self.w_z(m_d) + self.u_z(v))
        y = torch.tanh(self.w_g(m_d) + self.u_g(r * v))
        m_o = ((1 - z) * y + z * v) * has_memory[..., None].to(v.dtype)
        return m_o[0] if single else m_o
