"""The trial policy: pi = MLP[MLP(v_o) (+) m_o] with a value head (paper section 2.3).

v_o = core(Phi(o, a_prev, r_prev, episode_start))_t carries the context (SNAIL over the trial for the
paper's method, :mod:`failmem.models.cores`); m_o, one per memory bank, comes from the memory input
(:mod:`failmem.models.memory_input`: a :class:`MemoryReader` over each bank's stored trajectories for the
paper's method). Every agent of ``failmem train --agent`` is this class with other options (see
:mod:`failmem.algos.agents`): no bank is SNAIL, a GRU core is RL^2, no core is a memoryless policy, and
``memory_input="concat"`` puts the bank's steps in front of SNAIL's sequence instead (SNAIL + CAT).

Two ways to run it, with the same weights and the same numbers (tested):
- ``forward``: whole trials, every input time-major [T, B, ...] (the PPO update);
- ``step`` with a :class:`RolloutState`: one step for B slots (rollouts and evaluation), with SNAIL's
  caches and the trajectory vectors v_tau computed once per trial.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from failmem.errors import ConfigError, check_choice, check_positive_fields
from failmem.memory.bank import MemoryRead
from failmem.models.cores import make_core
from failmem.models.encoders import StepFeatures, make_encoder
from failmem.models.heads import REACH_INPUTS, RENAMED_HEADS, RecoveryHeads
from failmem.models.memory_input import memory_input_class
from failmem.models.memory_reader import READ_POOLS
from failmem.models.snail import DenseBlock


@dataclass
class ModelConfig:
    """Network sizes (paper Appendix A: IMPALA-CNN, E = 64, 2 + 2 Transformer layers, 4 heads)."""

    encoder: str = "small"
    """Observation CNN: ``impala`` (the paper's, for 64x64 images), ``nature`` (the DQN CNN, 64x64),
    ``small`` (low-resolution images) or ``keypoints`` (spatial-softmax keypoints, for top-down views)."""
    cnn_dim: int = 128
    """Width of the CNN's output."""
    coords: bool = False
    """Append row/column coordinate channels to the image (CoordConv; small CNN only)."""
    invert: bool = False
    """Feed the CNN 1 - x/255, so a bright background is 0 (on for the gridworld presets)."""
    embed_dim: int = 64
    """E: step features, trajectory vectors and memory read-outs."""
    tc_filters: int = 16
    """Filters of every dense block of SNAIL's TC blocks."""
    attn_key: int = 32
    """Key (and query) size of SNAIL's attention blocks."""
    attn_value: int = 32
    """Value size of SNAIL's attention blocks."""
    snail_pairs: int = 2
    """SNAIL = this many (TC block, attention block) pairs."""
    tc_span: str = "context"
    """The steps SNAIL's TC blocks' dilations are sized for (1, 2, 4, ... up to half of it): ``context``, the
    history core's context (the trial where it sees the trial; an episode's step limit where it sees one
    episode, so that an agent with a bank has the same network whatever the number of episodes in its
    trial), or ``trial``, the trial's steps whatever the context (how every run before 2026-12-24 was
    built; a config.json without this field loads so)."""
    heads: int = 4
    """Heads of the memory reader's attention layers."""
    encoder_layers: int = 2
    """Transformer encoder layers over each stored trajectory."""
    decoder_layers: int = 2
    """Transformer decoder layers with the learned query."""
    hidden: int = 128
    """Width of the policy and value MLPs."""
    trunk_layers: int = 1
    """Beyond the paper at more than 1 (issue 15): ReLU layers of the trunk that merges the history's
    features with the memory read-out before the policy and value heads (1: one, the paper's MLP). The
    action must combine *which* block is the goal (from the bank) with *where* it is (from the history);
    a deeper trunk makes that product easier to represent."""
    bf16: str = "auto"
    """bf16 autocast for the CNN: ``auto`` (on for the impala, nature and keypoints encoders where the device
    computes bf16 natively, where it measures faster; off for ``small``), ``on``, ``off``."""
    chunk: int = 2048
    """At most this many frames per CNN call."""
    memory_cnn_grad: bool = True
    """Train the CNN through the stored frames too (--model.no-memory-cnn-grad: the memory reader gets
    the CNN's features of its frames without a gradient into the CNN, which also saves their backward)."""
    read_pool: str = "none"
    """Beyond the paper (issue 15): ``max`` adds to the memory reader's attention read-out a max-pool over
    the bank's stored trajectories, W_p max_n ReLU(U_p v_tau_n), so that "some stored failure is on X"
    is one feature whatever the number and order of the slots; ``none`` (the paper's read: attention only)."""

    read_film: bool = False
    """Beyond the paper (issue 15): the memory read-out also scales and shifts the history's features
    before the trunk (FiLM, Perez et al. 2018; the gated attention of Chaplot et al. 2018 for
    instruction-conditioned navigation): h = trunk[MLP(v_o) * (1 + gamma(m_o)) + beta(m_o), m_o]. The
    action must combine which block is the goal (the bank) with where it is (the history), a product
    that a concatenation leaves to the trunk's one layer. gamma and beta start at zero, so the untrained
    network computes the paper's function. Needs an agent with a memory reader."""

    reach_input: str = "trunk"
    """What the reach head (``--ppo.reach-coef``) reads: ``trunk``, the trunk that also feeds the policy (its
    history included, so a head taught by hindsight can learn the policy's own intent and copy it); ``frame``,
    the current frame's CNN features alone, so that it must learn the move toward each object from what the
    step shows (GCSL's goal-conditioned policy pi(a | s, g); the frame must show where the agent and the
    objects are, as the gridworld's does)."""

    def validate(self) -> None:
        """Raise ConfigError naming the first option out of range."""
        from failmem.models.encoders import ENCODERS

        check_positive_fields(
            self,
            "model",
            ("cnn_dim", "embed_dim", "tc_filters", "attn_key", "attn_value", "snail_pairs", "heads")
            + ("encoder_layers", "decoder_layers", "hidden", "trunk_layers"),
        )
        check_choice("--model.encoder", self.encoder, tuple(ENCODERS))
        check_choice("--model.bf16", self.bf16, BF16_MODES)
        check_choice("--model.read-pool", self.read_pool, READ_POOLS)
        check_choice("--model.tc-span", self.tc_span, TC_SPANS)
        check_choice("--model.reach-input", self.reach_input, REACH_INPUTS)
        if self.embed_dim % self.heads:
            raise ConfigError(
                f"--model.embed-dim ({self.embed_dim}) must be a multiple of --model.heads ({self.heads})"
            )


#: Allowed values of ModelConfig.tc_span.
TC_SPANS = ("context", "trial")

#: Allowed values of ModelConfig.bf16.
BF16_MODES = ("auto", "on", "off")


@dataclass
class MemoryTensors:
    """A bank snapshot as tensors (see :class:`failmem.memory.bank.MemoryRead`).

    obs uint8 [L, B, N, H, W, C]; actions int64 [L, B, N]; rewards float [L, B, N];
    step_mask bool [L, B, N]; slot_mask bool [B, N]; hits int64 [B, N] or None (the object each stored
    episode ended on, -1: none; a training label of the auxiliary hit head only).

    Snapshots *by episode* (banks written at every episode's end) are a pool of every stored episode that
    some episode of the trial read, with ``visible`` bool [K, B, N]: the pool slots that the trial's k-th
    episode read (see :func:`failmem.memory.bank.pool_by_episode`).
    """

    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    step_mask: torch.Tensor
    slot_mask: torch.Tensor
    visible: torch.Tensor | None = None
    hits: torch.Tensor | None = None

    @classmethod
    def from_read(cls, read: MemoryRead, device, visible=None) -> MemoryTensors:
        """``visible``: bool [K, B, N] for a pool of snapshots by episode (:func:`pool_by_episode`)."""
        return cls(
            torch.as_tensor(read.obs, device=device),
            torch.as_tensor(read.actions, device=device),
            torch.as_tensor(read.rewards, device=device),
            torch.as_tensor(read.step_mask, device=device),
            torch.as_tensor(read.slot_mask, device=device),
            None if visible is None else torch.as_tensor(visible, device=device),
            None if read.hits is None else torch.as_tensor(read.hits, device=device),
        )

    def index(self, b) -> MemoryTensors:
        """The snapshot of a subset of the B slots."""
        return MemoryTensors(
            self.obs[:, b],
            self.actions[:, b],
            self.rewards[:, b],
            self.step_mask[:, b],
            self.slot_mask[b],
            None if self.visible is None else self.visible[:, b],
            None if self.hits is None else self.hits[b],
        )


def unique_frames(frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct frames of uint8 [M, H, W, C], compared byte for byte: (table uint8 [U, H, W, C],
    ids int64 [M]) with ``table[ids] == frames``."""
    flat = np.ascontiguousarray(frames).reshape(len(frames), -1)
    if len(flat) == 0:
        return frames[:0], np.zeros(0, np.int64)
    keys = flat.view(np.dtype((np.void, flat.shape[1]))).ravel()
    _, first, ids = np.unique(keys, return_index=True, return_inverse=True)
    return frames[first], ids.reshape(-1).astype(np.int64)


@dataclass
class RolloutState:
    """What ``step`` carries between steps: the core's cache and, per bank read by a memory reader,
    v_tau [N, B, E] and slot_mask [B, N]."""

    cache: object
    traj: list[torch.Tensor]
    slot_mask: list[torch.Tensor]

    def keep(self, idx: torch.Tensor) -> None:
        """Keep the slots idx (int [B']) alone, in that order (a trial engine's slots whose trials ended
        leave the batch)."""
        self.cache.keep(idx)
        self.traj = [v[:, idx] for v in self.traj]
        self.slot_mask = [m[idx] for m in self.slot_mask]


#: Module names of earlier checkpoints: failmem 0.1 called the core ``snail``, and before the memory inputs
#: were one component the reader's parts sat on the policy itself.
_RENAMED = {
    "snail.": "core.",
    "obs_embed.": "memory.obs_embed.",
    "memory_phi.": "memory.phi.",
    "readers.": "memory.readers.",
    **RENAMED_HEADS,
}


def _rename_old_modules(module, state_dict, prefix, *args) -> None:
    """Load checkpoints written before the renames in _RENAMED."""
    for old, new in _RENAMED.items():
        for key in [k for k in state_dict if k.startswith(prefix + old)]:
            state_dict[prefix + new + key[len(prefix + old) :]] = state_dict.pop(key)


class TrialPolicy(nn.Module):
    """A history core over the context, plus what the agent reads from its memory banks.

    Args:
        obs_shape: (H, W, C).
        num_actions: size of the discrete action space.
        cfg: network sizes.
        trial_steps: T, which sizes SNAIL's dilations (``cfg.tc_span``).
        memory_length: L of the stored trajectories.
        num_banks: memory banks read (1: Memory; 2: Memory S&F; 0: none).
        episode_steps: an episode's step limit, which sizes them instead where the context is an episode
            (``cfg.tc_span`` ``context``; None: T).
        core: the history model (:mod:`failmem.models.cores`): snail, attn, gru or none.
        context: ``trial`` (the core sees the whole trial) or ``episode`` (it sees the current episode only;
            the previous action and reward are blanked at an episode's first step).
        memory_input: ``reader`` (one memory reader per bank, the paper's method), ``concat`` (the bank's
            stored steps are a prefix of the core's sequence: SNAIL + CAT; one bank) or ``none``
            (:func:`failmem.models.memory_input.memory_input_class`).
        memory_capacity: N, the slots per bank (sizes the prefix of ``concat``).
        goal_classes, hit_classes, path_head, reach_classes, reach_steps, shown_classes: the auxiliary heads
            (:class:`failmem.recovery.RecoveryHeads`; training only, ``forward(..., aux=True)``; the hit head
            only where the net reads a bank through memory readers).
    """

    def __init__(
        self,
        obs_shape,
        num_actions: int,
        cfg: ModelConfig,
        trial_steps: int,
        memory_length: int,
        num_banks: int = 1,
        episode_steps: int | None = None,
        core: str = "snail",
        context: str = "trial",
        memory_input: str = "reader",
        memory_capacity: int = 8,
        goal_classes: int = 0,
        hit_classes: int = 0,
        path_head: bool = False,
        reach_classes: int = 0,
        reach_steps: bool = False,
        shown_classes: int = 0,
    ):
        super().__init__()
        if context not in ("trial", "episode"):
            raise ValueError(f"context must be trial or episode (got {context!r})")
        bf16 = {"on": True, "off": False}.get(cfg.bf16, "auto" if cfg.encoder != "small" else False)
        self.cfg, self.num_actions, self.num_banks = cfg, num_actions, num_banks
        self.core_name, self.context, self.memory_input = core, context, memory_input
        e = cfg.embed_dim
        kind = memory_input_class(memory_input, num_banks, core)
        self.encoder = make_encoder(cfg.encoder, tuple(obs_shape), cfg.cnn_dim, bf16, cfg.chunk, cfg.coords, cfg.invert)
        self.phi = StepFeatures(cfg.cnn_dim, num_actions, e, extra=1 + kind.marks_memory_steps)
        prefix = kind.prefix_len(memory_capacity, memory_length)
        span, window = trial_steps, None
        if context == "episode" and episode_steps:
            if cfg.tc_span == "context":
                span = min(trial_steps, episode_steps)
            # a context of one episode: the full pass's attention in windows of an episode's steps (see SNAIL)
            window = None if prefix else episode_steps
        self.core = make_core(core, e, span + prefix, cfg, window)
        self.history = nn.Sequential(nn.Linear(self.core.out_dim, cfg.hidden), nn.ReLU())
        self.memory = kind(num_banks, cfg.cnn_dim, num_actions, e, memory_length, memory_capacity, cfg)
        trunk = [nn.Linear(cfg.hidden + self.memory.read_dim, cfg.hidden), nn.ReLU()]
        for _ in range(cfg.trunk_layers - 1):
            trunk += [nn.Linear(cfg.hidden, cfg.hidden), nn.ReLU()]
        self.trunk = nn.Sequential(*trunk)
        self.pi = nn.Linear(cfg.hidden, num_actions)
        self.v = nn.Linear(cfg.hidden, 1)
        self.film = None
        if cfg.read_film:
            if not self.memory.read_dim:
                raise ConfigError("--model.read-film needs a memory reader (this net reads no bank)")
            self.film = nn.Linear(self.memory.read_dim, 2 * cfg.hidden)
        # The recovery recipe's auxiliary heads (training only; the policy and value never read them).
        hit_classes = hit_classes if self.memory.read_dim else 0
        heads = (
            goal_classes,
            hit_classes,
            path_head,
            reach_classes,
            cfg.reach_input,
            self.encoder.out_dim,
            reach_steps,
        )
        self.recovery = RecoveryHeads(cfg.hidden, e, num_actions, *heads, shown_classes=shown_classes)
        self._orthogonal_init()  # CleanRL's convention; PyTorch's defaults did not learn here (docs/presets.md)
        nn.init.orthogonal_(self.pi.weight, 0.01)
        nn.init.zeros_(self.pi.bias)
        nn.init.orthogonal_(self.v.weight, 1.0)
        nn.init.zeros_(self.v.bias)
        if self.film is not None:  # identity at the start: the paper's function
            nn.init.zeros_(self.film.weight)
            nn.init.zeros_(self.film.bias)
        self.register_load_state_dict_pre_hook(_rename_old_modules)

    def _orthogonal_init(self) -> None:
        """Orthogonal weights, zero biases: gain sqrt(2) for layers followed by a ReLU (the CNN, Phi, the
        MLPs, the memory reader's v'_o and Phi), 1 for SNAIL's gated convolutions and attention projections.
        The Transformer layers of the memory reader and the GRU keep PyTorch's init."""
        relu_parts = [self.encoder, self.phi, self.history, self.trunk]
        relu_parts += self.memory.relu_layers()
        for part, gain in [(p, 2**0.5) for p in relu_parts] + [(self.core, 1.0)]:
            for m in part.modules():
                if isinstance(m, (nn.Linear, nn.Conv2d)):
                    nn.init.orthogonal_(m.weight, gain)
                    if m.bias is not None:
                        nn.init.zeros_(m.bias)
                elif isinstance(m, DenseBlock):
                    m.init_orthogonal(gain)

    # -- pieces ---------------------------------------------------------------------------------------
    def encode_frames(self, obs: torch.Tensor) -> torch.Tensor:
        """uint8 [..., H, W, C] -> [..., cnn_dim]."""
        lead = obs.shape[:-3]
        return self.encoder(obs.reshape(-1, *obs.shape[-3:])).reshape(*lead, -1)

    def _memory_feats(self, mem: MemoryTensors, stored: torch.Tensor | None = None) -> torch.Tensor:
        """CNN features [L, B, N, cnn_dim] of a snapshot; only stored steps go through the CNN (or, given
        ``stored`` [K, cnn_dim], the features of its K stored steps in ``step_mask`` order, they are used)."""
        length, b, n = mem.step_mask.shape
        if stored is None:
            with torch.set_grad_enabled(torch.is_grad_enabled() and self.cfg.memory_cnn_grad):
                stored = self.encoder(mem.obs[mem.step_mask])
        elif not self.cfg.memory_cnn_grad:
            stored = stored.detach()
        feats = stored.new_zeros(length, b, n, self.cfg.cnn_dim)
        feats[mem.step_mask] = stored
        return feats

    def memory_feats(self, memory: list[MemoryTensors], stored: list[torch.Tensor] | None = None) -> list:
        """The CNN features [L, B, N, cnn_dim] of each snapshot the memory input reads (``stored``: the
        features of their stored steps, see :meth:`encode_by_id`)."""
        read = memory[: self.memory.banks]
        return [self._memory_feats(mem, None if stored is None else stored[i]) for i, mem in enumerate(read)]

    def encode_by_id(
        self, table: torch.Tensor, obs_ids: torch.Tensor, memory: list[MemoryTensors]
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Each distinct frame once: ``table`` uint8 [U, H, W, C] holds the frames, ``obs_ids`` int [T, B]
        and every snapshot's ``obs`` int [L, B, N] index it. Returns the context's features [T, B, cnn_dim]
        and, per snapshot, the features [K, cnn_dim] of its stored steps (``step_mask`` order). The numbers
        equal encoding every frame where it occurs; the gradient of a frame used twice is the sum."""
        parts = [obs_ids.reshape(-1)] + [m.obs[m.step_mask] for m in memory]
        used, where = torch.unique(torch.cat(parts), return_inverse=True)
        feats = self.encoder(table[used])[where]
        out = list(feats.split([len(p) for p in parts]))
        return out[0].reshape(*obs_ids.shape, -1), out[1:]

    def embed_memory(
        self, memory: list[MemoryTensors], stored: list[torch.Tensor] | None = None
    ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """v_tau [N, B, E] and slot_mask [B, N] for each bank read by a memory reader (``stored``: the
        features of each snapshot's stored steps, see :meth:`encode_by_id`)."""
        return self.memory.embed(self.memory_feats(memory, stored), memory)

    def embed_bank(self, i: int, mem: MemoryTensors) -> torch.Tensor:
        """v_tau [N, B, E] of a snapshot of bank i, each stored trajectory on its own (so a trajectory's
        vector does not depend on its slot or on the others: rollouts embed only the new ones)."""
        return self.memory.embed_bank(i, self._memory_feats(mem), mem)

    @staticmethod
    def _visible_per_step(memory: list[MemoryTensors], masks, episode_number) -> list[torch.Tensor]:
        """Slot masks [B, N] of fixed snapshots, or [T, B, N] (what each step's episode read) by episode.
        ``episode_number`` [T, B]: 1 + the index of each step's episode within its trial."""
        out = []
        for mem, mask in zip(memory, masks):
            if mem.visible is None:
                out.append(mask)
                continue
            k = (episode_number - 1).clamp(0, mem.visible.shape[0] - 1)  # [T, B]
            out.append(mem.visible[k, torch.arange(k.shape[1], device=k.device).expand_as(k)])
        return out

    def _step_inputs(self, feats, prev_action, prev_reward, episode_start):
        """Phi of the context's steps, with the previous action and reward blanked where the context rule
        hides them (an episode's first step for ``episode``; always for the memoryless core)."""
        if self.core_name == "none":
            prev_action, prev_reward = torch.full_like(prev_action, -1), torch.zeros_like(prev_reward)
        elif self.context == "episode":
            prev_action = torch.where(episode_start, torch.full_like(prev_action, -1), prev_action)
            prev_reward = torch.where(episode_start, torch.zeros_like(prev_reward), prev_reward)
        extra = (episode_start, torch.zeros_like(episode_start)) if self.memory.marks_memory_steps else (episode_start,)
        return self.phi(feats, prev_action, prev_reward, *extra)

    def _heads(self, feats, v_o, trajs, masks, trace: dict | None = None):
        """pi = MLP[MLP(v_o) (+) m_o] and the value, from the trunk h (also returned)."""
        m_o = self.memory.read(feats, trajs, masks, trace)
        hist = self.history(v_o)
        if self.film is not None:
            gamma, beta = self.film(torch.cat(m_o, -1)).chunk(2, -1)
            hist = hist * (1 + gamma) + beta
        h = self.trunk(torch.cat([hist, *m_o], -1))
        return self.pi(h), self.v(h).squeeze(-1), h

    # -- whole trials ---------------------------------------------------------------------------------
    def forward(
        self, obs, prev_action, prev_reward, episode_start, memory: list[MemoryTensors], frames=None, aux=False
    ):
        """Logits [T, B, A] and values [T, B] for whole trials (and, with ``aux``, a dict of the auxiliary
        heads' logits: ``goal`` [T, B, X], ``hit`` one [N, B, X + 1] per bank read and ``path`` [T, B, A],
        where built).

        Args:
            obs: uint8 [T, B, H, W, C]; prev_action int [T, B] (-1: none); prev_reward [T, B];
            episode_start bool [T, B]; memory: one snapshot per bank, fixed for the trial or by episode
            (each episode reads its own; see :class:`MemoryTensors`).
            frames: None, or uint8 [U, H, W, C] distinct frames; then ``obs`` is int [T, B] and each
                snapshot's ``obs`` int [L, B, N], indices into it, and each distinct frame goes through
                the CNN once (:meth:`encode_by_id`; the PPO update, see :func:`unique_frames`).
        """
        if frames is None:
            feats, stored = self.encode_frames(obs), None
        else:
            feats, stored = self.encode_by_id(frames, obs, memory[: self.memory.banks])
        mem_feats = self.memory_feats(memory, stored)
        x = self._step_inputs(feats, prev_action, prev_reward, episode_start)
        episode_number = torch.cumsum(episode_start.long(), 0)  # [T, B], 1 for the trial's first episode
        prefix = self.memory.prefix(self.phi, mem_feats, memory)
        if prefix is None:
            v_o = self.core(x, episode_number if self.context == "episode" else None)
        else:  # the bank's steps before the trial's, in one sequence
            v_o = self.core(torch.cat([prefix[0], x]), prefix_valid=prefix[1])[prefix[0].shape[0] :]
        trajs, masks = self.memory.embed(mem_feats, memory)
        logits, values, h = self._heads(feats, v_o, trajs, self._visible_per_step(memory, masks, episode_number))
        return (logits, values, self.recovery(h, trajs, feats)) if aux else (logits, values)

    # -- one step -------------------------------------------------------------------------------------
    def _from_banks(self, memory: list[MemoryTensors]):
        """What snapshots give a rollout: (the core's prefix or None, v_tau per bank, slot_mask per bank)."""
        feats = self.memory_feats(memory)
        return self.memory.prefix(self.phi, feats, memory), *self.memory.embed(feats, memory)

    def start(self, batch: int, memory: list[MemoryTensors], max_len: int) -> RolloutState:
        device = next(self.parameters()).device
        cache = self.core.new_cache(batch, max_len, device)
        prefix, trajs, masks = self._from_banks(memory)
        if prefix is not None:
            self.core.prime(cache, torch.ones(batch, dtype=torch.bool, device=device), *prefix)
        # refresh_memory writes into the masks: never into the caller's snapshot (from_read shares memory)
        return RolloutState(cache, trajs, [m.clone() for m in masks])

    def refresh_memory(self, state: RolloutState, mask: torch.Tensor, memory: list[MemoryTensors]) -> None:
        """Replace the bank snapshot of the slots where mask (memory holds those slots only). Where the
        bank is part of the context (``concat``) this also starts a new context there."""
        prefix, trajs, masks = self._from_banks(memory)
        if prefix is not None:
            self.core.prime(state.cache, mask, *prefix)
        for i, (traj, slots) in enumerate(zip(trajs, masks)):
            n_old, n_new = state.traj[i].shape[0], traj.shape[0]
            if n_new != n_old:
                raise ValueError(f"bank {i} changed capacity from {n_old} to {n_new}")
            state.traj[i][:, mask] = traj
            state.slot_mask[i][mask] = slots

    def step(self, obs, prev_action, prev_reward, episode_start, state: RolloutState, trace: dict | None = None):
        """Logits [B, A] and values [B] for one step (obs uint8 [B, H, W, C]); advances the state. Given a
        dict ``trace``, also puts each memory reader's attention weights ([B, heads, N], see
        :meth:`MemoryReader.attention_weights`) and slot masks in it, and where the net has a goal head its
        probabilities over the goal's colour ([B, X], key ``goal``); the numbers returned are the same."""
        if self.context == "episode":
            state.cache.reset(episode_start)
        feats = self.encoder(obs)
        v_o = self.core.step(self._step_inputs(feats, prev_action, prev_reward, episode_start), state.cache)
        logits, values, h = self._heads(feats, v_o, state.traj, state.slot_mask, trace)
        if trace is not None and self.recovery.goal is not None:
            trace["goal"] = torch.softmax(self.recovery.goal(h).float(), -1)
        return logits, values
