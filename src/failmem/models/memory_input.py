"""Memory inputs: how the policy reads its memory banks, one component chosen by name (as the cores are).

- ``reader`` (:class:`BankReaders`, the paper's method, section 2): one :class:`MemoryReader` per bank.
  A snapshot's stored trajectories become v_tau once per trial (or test episode); every step reads
  m_o = Read(v'_o, v_tau) by attention on the embedded observation v'_o.
- ``concat`` (:class:`ConcatPrefix`, SNAIL + CAT, paper section 3): the bank's stored steps, oldest episode
  first, are a prefix of the history core's sequence; nothing is read per step.
- ``none`` (:class:`NoMemory`): no bank (SNAIL, RL^2, PPO-finetune).

One interface, so that the policy's forward pass is pi = MLP[MLP(v_o) (+) m_o] whatever the input:

- ``prefix(phi, feats, memory)`` -> (x [P, B, E], valid bool [P, B]) or None: steps the core sees before
  the trial's own (``phi`` is the policy's step featuriser, ``feats`` the CNN features [L, B, N, F] of each
  snapshot it reads);
- ``embed(feats, memory)`` -> (v_tau [N, B, E] per bank, slot_mask [B, N] per bank): once per snapshot;
- ``read(obs_feats, trajs, masks, trace)`` -> the list of m_o [..., E], one per bank (empty: none);

and the sizes the policy is built from: ``banks`` (snapshots read), ``read_dim`` (the width of the m_o
together), ``in_context`` (True: the bank is part of the core's context, so a new snapshot starts a new
context), and two that size Phi and the core before the input is built (class attributes):
``marks_memory_steps`` (Phi carries a from-memory flag) and ``prefix_len(capacity, length)`` (P at most).
Every class takes the same arguments, (banks, cnn_dim, num_actions, embed_dim, length, capacity, cfg).
"""

from __future__ import annotations

import torch
from torch import nn

from failmem.errors import ConfigError
from failmem.models.encoders import StepFeatures
from failmem.models.memory_reader import MemoryReader

#: The names of memory_input_class (TrialPolicy's ``memory_input``).
MEMORY_INPUTS = ("reader", "concat", "none")


class MemoryInput(nn.Module):
    """The interface, with what an input does not use left empty: no prefix, nothing embedded or read, no
    layers of its own for the policy's ReLU init (``relu_layers``)."""

    banks, read_dim, in_context, marks_memory_steps = 0, 0, False, False

    def __init__(self, *args):
        super().__init__()

    @staticmethod
    def prefix_len(capacity: int, length: int) -> int:
        return 0

    def prefix(self, phi, feats, memory):
        return None

    def embed(self, feats, memory):
        return [], []

    def read(self, obs_feats, trajs, masks, trace=None):
        return []

    def relu_layers(self) -> list[nn.Module]:
        """Its layers followed by a ReLU (the policy's orthogonal init gives them gain sqrt 2)."""
        return []


class NoMemory(MemoryInput):
    """No bank: no prefix, nothing read."""


class BankReaders(MemoryInput):
    """One memory reader per bank (the paper's method).

    Args:
        banks: banks read (1: Memory; 2: Memory S&F).
        cnn_dim: F, the CNN's feature width.
        num_actions: size of the discrete action space.
        embed_dim: E.
        length: L, the stored steps per trajectory.
        capacity: N (unused: the reader takes any number of slots).
        cfg: :class:`failmem.models.policy.ModelConfig` (heads and Transformer depths).
    """

    def __init__(self, banks: int, cnn_dim: int, num_actions: int, embed_dim: int, length: int, capacity: int, cfg):
        super().__init__()
        e = embed_dim
        self.banks, self.read_dim = banks, banks * e
        self.obs_embed = nn.Sequential(nn.Linear(cnn_dim, e), nn.ReLU(), nn.Linear(e, e))  # v'_o
        self.phi = StepFeatures(cnn_dim, num_actions, e)  # Phi of a stored step
        self.readers = nn.ModuleList(
            MemoryReader(e, length, cfg.heads, cfg.encoder_layers, cfg.decoder_layers, pool=cfg.read_pool)
            for _ in range(banks)
        )

    def relu_layers(self) -> list[nn.Module]:
        return [self.obs_embed, self.phi]

    def embed_bank(self, i: int, feats: torch.Tensor, mem) -> torch.Tensor:
        """v_tau [N, B, E] of a snapshot of bank i (``feats`` [L, B, N, F]), each stored trajectory on its
        own (a trajectory's vector does not depend on its slot or on the others: rollouts embed only the
        new ones)."""
        length, b, n = mem.step_mask.shape
        steps = self.phi(feats, mem.actions, mem.rewards)  # [L, B, N, E]
        v = self.readers[i].embed(steps.reshape(length, b * n, -1), mem.step_mask.reshape(length, b * n))
        return v.reshape(b, n, -1).transpose(0, 1)

    def embed(self, feats, memory):
        trajs = [self.embed_bank(i, f, mem) for i, (f, mem) in enumerate(zip(feats, memory))]
        return trajs, [mem.slot_mask for mem in memory[: self.banks]]

    def read(self, obs_feats, trajs, masks, trace=None):
        """m_o per bank for ``obs_feats`` [..., F]; given a dict ``trace`` (one step), also each reader's
        attention weights [B, heads, N] and slot masks."""
        obs_e = self.obs_embed(obs_feats)
        if trace is not None:
            trace["attention"] = [r.attention_weights(obs_e, t, m) for r, t, m in zip(self.readers, trajs, masks)]
            trace["slot_mask"] = [m.clone() for m in masks]
        return [reader.read(obs_e, traj, mask) for reader, traj, mask in zip(self.readers, trajs, masks)]


class ConcatPrefix(MemoryInput):
    """SNAIL + CAT: one bank's stored steps as a prefix of the core's sequence (P = N * L steps at most).

    Each stored step is Phi(frame, action, reward, first step of its episode, from memory = 1), with the
    policy's own Phi; the trial's steps carry from memory = 0."""

    banks, in_context, marks_memory_steps = 1, True, True

    @staticmethod
    def prefix_len(capacity: int, length: int) -> int:
        return capacity * length

    def prefix(self, phi, feats, memory):
        """(x [N*L, B, E], valid bool [N*L, B]) of the first snapshot, oldest episode first."""
        mem = memory[0]
        length, b, n = mem.step_mask.shape
        before = torch.zeros_like(mem.step_mask)
        before[1:] = mem.step_mask[:-1]
        first = mem.step_mask & ~before  # right-aligned: the first stored step of each episode
        x = phi(feats[0], mem.actions, mem.rewards, first, torch.ones_like(first))
        x = x.permute(2, 0, 1, 3).reshape(n * length, b, -1)
        return x, mem.step_mask.permute(2, 0, 1).reshape(n * length, b)


def memory_input_class(name: str, banks: int, core: str) -> type[MemoryInput]:
    """The memory input's class by name (``reader`` with no bank is :class:`NoMemory`); ConfigError for a
    name out of MEMORY_INPUTS or a combination the input cannot serve. The policy sizes Phi and its core
    from the class, then builds the input after the core (so that a seed draws the weights it drew before
    the inputs were one component)."""
    if name not in MEMORY_INPUTS:
        raise ConfigError(f"memory_input must be one of {', '.join(MEMORY_INPUTS)} (got {name!r})")
    if name == "concat":
        if banks != 1 or core not in ("snail", "attn"):
            raise ConfigError("memory_input=concat needs exactly one bank and a SNAIL core")
        return ConcatPrefix
    return NoMemory if name == "none" or banks == 0 else BankReaders
