"""The agents that ``failmem train --agent NAME`` builds, and the adapter that runs a network as an Agent."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from failmem.algos.labels import check_heads
from failmem.errors import ConfigError, check_choice
from failmem.memory.bank import MemoryBank, MemoryRead
from failmem.models.policy import MemoryTensors, ModelConfig, TrialPolicy


@dataclass(frozen=True)
class AgentSpec:
    """What distinguishes one agent from another (all share the encoders, the trial engine and the PPO).

    Attributes:
        banks: one (admission rule, when-full rule) per memory bank the agent reads.
        eval_context: the evaluation's context rule for this agent (``episode`` or ``trial``).
        description: one line for ``--help`` and the docs.
        core: the history model over the context (snail, attn, gru, none).
        context: what the core sees in training: the whole ``trial`` or the current ``episode``.
        memory_input: ``reader`` (memory readers, the paper's method) or ``concat`` (SNAIL + CAT).
        finetune: in the evaluation, a copy of the policy is fine-tuned with PPO on each task after each
            episode (the PPO-finetune baselines; see :mod:`failmem.algos.finetune`).
    """

    banks: tuple[tuple[str, str], ...]
    eval_context: str
    description: str
    core: str = "snail"
    context: str = "trial"
    memory_input: str = "reader"
    finetune: bool = False

    @property
    def has_reader(self) -> bool:
        """Whether the agent reads its banks through memory readers (trajectory vectors v_tau per slot)."""
        return bool(self.banks) and self.memory_input == "reader"


FAILURES = ("failures", "evict_oldest")

AGENTS: dict[str, AgentSpec] = {
    "memory": AgentSpec(
        (FAILURES,), "episode", "SNAIL over the trial + a memory bank of past failures (the paper's method)"
    ),
    "snail": AgentSpec(
        (), "trial", "SNAIL over the trial, no memory bank; in evaluation it sees every earlier episode"
    ),
    "snail-cat": AgentSpec(
        (FAILURES,),
        "episode",
        "SNAIL over the failure bank's stored steps followed by the trial, one sequence (paper 3.1.4)",
        memory_input="concat",
    ),
    "ppo-finetune": AgentSpec(
        (),
        "episode",
        "a memoryless policy on the current observation; fine-tuned with PPO per task after each test episode",
        core="none",
        context="episode",
        finetune=True,
    ),
    "ppo-finetune-attn": AgentSpec(
        (),
        "episode",
        "causal attention over the current episode; fine-tuned with PPO per task after each test episode",
        core="attn",
        context="episode",
        finetune=True,
    ),
    "memory-sf": AgentSpec(
        (FAILURES, ("successes", "clear")),
        "episode",
        "the memory agent + a second bank of successes (cleared when full) with its own reader (paper 3.4)",
    ),
    "memory-sf-mix": AgentSpec(
        (("all", "clear_successes"),),
        "episode",
        "the memory agent's architecture with successes and failures in one bank, its successes cleared when "
        "full (paper 3.4)",
    ),
    "rl2": AgentSpec(
        (),
        "trial",
        "a GRU over the trial (RL^2, Duan et al. 2016); in evaluation it sees every earlier episode",
        core="gru",
    ),
}


def agent_spec(name: str) -> AgentSpec:
    if name not in AGENTS:
        raise ConfigError(f"--agent must be one of {', '.join(AGENTS)} (got {name!r})")
    return AGENTS[name]


def make_banks(spec: AgentSpec, env, capacity: int, length: int, frames_mb: float = 0) -> list[MemoryBank]:
    """The agent's banks on ``env``: N = ``capacity`` episodes of L = ``length`` steps per task, keeping
    ``frames_mb`` of frames where the env draws them (``--memory.frames-mb``)."""
    return [MemoryBank.for_env(env, capacity, length, admit, when_full, frames_mb) for admit, when_full in spec.banks]


def banks_for(cfg, spec: AgentSpec, env) -> list[MemoryBank]:
    """The banks of a run (``cfg`` a :class:`failmem.config.TrainConfig`): :func:`make_banks` with its
    ``--memory.capacity``, ``--memory.length`` and ``--memory.frames-mb``."""
    return make_banks(spec, env, cfg.memory.capacity, cfg.memory.length, cfg.memory.frames_mb)


def policy_for(cfg, spec: AgentSpec, env, context: str) -> TrialPolicy:
    """The network of a run (``cfg`` a :class:`failmem.config.TrainConfig`; ``context`` its history core's
    training context, :func:`failmem.config.train_context`), with the recovery recipe's auxiliary heads that
    --ppo.goal-coef / --ppo.hit-coef / --ppo.path-coef train (ConfigError where the env or the agent cannot
    label one)."""
    check_heads(cfg.ppo, spec, env, cfg.agent, cfg.env)
    x = env.num_objects
    return make_policy(
        spec, env, cfg.model, cfg.ppo.trial_steps, cfg.memory.length, cfg.memory.capacity, context,
        goal_classes=x if cfg.ppo.goal_coef > 0 else 0,
        hit_classes=x + 1 if cfg.ppo.hit_coef > 0 else 0,
        path_head=cfg.ppo.path_coef > 0,
        reach_classes=x if cfg.ppo.reach_coef > 0 else 0,
        reach_steps=cfg.ppo.reach_coef > 0 and cfg.ppo.reach_choice == "near",
        shown_classes=x if cfg.ppo.shown_coef > 0 else 0,
    )  # fmt: skip


#: ``--device`` of train, eval, video and probe.
DEVICES = ("auto", "cpu", "cuda")


def resolve_device(name: str) -> torch.device:
    """``--device``: auto (cuda where torch sees one), cpu or cuda (ConfigError for another name, or for
    cuda where there is none)."""
    check_choice("--device", name, DEVICES)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda was asked for, but torch sees no CUDA device (use --device cpu or auto)")
    return torch.device(name)


def make_policy(
    spec: AgentSpec,
    env,
    model: ModelConfig,
    trial_steps: int,
    memory_length: int,
    memory_capacity: int = 8,
    context: str = "agent",
    goal_classes: int = 0,
    hit_classes: int = 0,
    path_head: bool = False,
    reach_classes: int = 0,
    reach_steps: bool = False,
    shown_classes: int = 0,
) -> TrialPolicy:
    """The agent's network. ``context``: the history core's training context, ``agent`` (the agent's
    training rule), ``trial`` or ``episode`` (``--train-context test`` is resolved by
    :func:`failmem.config.train_context`). ``goal_classes`` / ``hit_classes`` / ``path_head``: the auxiliary
    heads of :class:`TrialPolicy` (0 / False: none)."""
    context = spec.context if context == "agent" else context
    return TrialPolicy(
        env.single_observation_space.shape,
        int(env.single_action_space.n),
        model,
        trial_steps,
        memory_length,
        len(spec.banks),
        episode_steps=env.max_episode_steps,
        core=spec.core,
        context=context,
        memory_input=spec.memory_input,
        memory_capacity=memory_capacity,
        goal_classes=goal_classes,
        hit_classes=hit_classes,
        path_head=path_head,
        reach_classes=reach_classes,
        reach_steps=reach_steps,
        shown_classes=shown_classes,
    )


class NetAgent:
    """Runs a :class:`TrialPolicy` as an :class:`failmem.agent.Agent` (numpy in, numpy out, no gradients).

    Args:
        net: the policy.
        num_envs: B.
        max_len: planned context length (the cache grows past it if needed).
        generator: torch RNG for sampling actions.
        deterministic: take the most probable action (the paper's test-time rule) instead of sampling.
    """

    def __init__(
        self,
        net: TrialPolicy,
        num_envs: int,
        max_len: int,
        generator: torch.Generator | None = None,
        deterministic: bool = False,
    ):
        self.net, self.num_envs, self.max_len = net, num_envs, max_len
        self.generator, self.deterministic = generator, deterministic
        self.device = next(net.parameters()).device
        self.state = None
        self._held: list[MemoryRead] = []  # the snapshot each slot's state embeds, per bank
        self._live: np.ndarray | None = None  # the slots still acting, where some retired (None: all)
        self.trace = False
        """Also return, per step, the action probabilities (``probs`` [B, A]) and each memory reader's
        attention over its bank's slots (``attention{i}`` [B, heads, N], ``slot_mask{i}`` [B, N])."""

    @staticmethod
    def _episode_keys(read: MemoryRead) -> np.ndarray:
        """void [B, N]: each slot's stored episode as bytes (states, actions, rewards and step mask), equal
        exactly when two slots store the same episode; an empty slot's key is never used."""
        parts = []
        for f in ("states", "actions", "rewards", "step_mask"):
            a = np.ascontiguousarray(np.moveaxis(getattr(read, f), 0, 2))  # [B, N, L, ...]
            parts.append(a.reshape(a.shape[0], a.shape[1], -1).view(np.uint8))
        raw = np.ascontiguousarray(np.concatenate(parts, -1))
        return raw.view(np.dtype((np.void, raw.shape[-1])))[..., 0]

    def _tensors(self, memory: list[MemoryRead]) -> list[MemoryTensors]:
        return [MemoryTensors.from_read(read, self.device) for read in memory]

    @torch.no_grad()
    def start(self, task_ids, memory):
        self.state = self.net.start(self.num_envs, self._tensors(memory), self.max_len)
        self._live = None
        self._held = [replace(read, obs=None).copy() for read in memory]  # compared by state, not by frame

    def retire(self, mask) -> None:
        """The slots where mask (bool [B]) have ended their trial (trials of K episodes): they leave the
        batch, so that the network computes for the slots still acting alone (each keeps its context
        exactly) once a quarter of them has ended; ``act`` returns action 0, log-probability 0 and value 0
        for the slots gone. Until the next ``start``; not with banks (trials of K episodes do not write
        them)."""
        if self._held:
            raise ValueError("an agent reading memory banks cannot retire slots")
        live = np.arange(self.num_envs) if self._live is None else self._live
        stay = ~np.asarray(mask, bool)[live]
        if (~stay).sum() < max(1, len(live) // 4) and stay.any():
            return  # not yet: each compaction copies the caches, so the batch shrinks by a quarter at a time
        self.state.keep(torch.as_tensor(np.flatnonzero(stay), device=self.device))
        self._live = live[stay]

    @torch.no_grad()
    def restart(self, mask, memory, keep_context):
        if self._live is not None:
            raise ValueError("restart after retire: the trial engine retires slots only in trials of K episodes")
        mask_t = torch.as_tensor(mask, device=self.device)
        if self.net.memory.in_context:  # the snapshot is the start of the context: a new one starts a new one
            if not keep_context:
                self.net.refresh_memory(self.state, mask_t, self._tensors(memory))
            return
        idx = np.flatnonzero(mask)
        for i, (held, read) in enumerate(zip(self._held, memory)):
            self._update_bank(i, idx, held, read)
        if not keep_context:
            self.state.cache.reset(mask_t)

    def _update_bank(self, i: int, idx: np.ndarray, held: MemoryRead, read: MemoryRead) -> None:
        """Bring bank i's v_tau of the slots idx to the snapshot ``read`` (of those slots). A stored
        episode keeps its vector when it only moved (FIFO order): only episodes new to a slot's bank go
        through the CNN and the trajectory Transformer, one batch for all slots. The vectors equal
        embedding the whole snapshot (tested); empty slots hold zeros (the read never looks at them)."""
        old_keys, new_keys = self._episode_keys(held.index(idx)), self._episode_keys(read)
        old_mask, new_mask = held.slot_mask[idx], read.slot_mask
        changed = np.flatnonzero((old_mask != new_mask).any(1) | ((old_keys != new_keys) & new_mask).any(1))
        if len(changed) == 0:
            return
        traj = self.state.traj[i]  # [N, B, E]
        n = traj.shape[0]
        fresh = traj.new_zeros((n, len(changed), traj.shape[-1]))
        reuse_dst, reuse_src, new_b, new_j, new_c = [], [], [], [], []
        for c, b in enumerate(changed):
            where = {old_keys[b, k].tobytes(): k for k in np.flatnonzero(old_mask[b])}
            for j in np.flatnonzero(new_mask[b]):
                k = where.get(new_keys[b, j].tobytes())
                if k is None:
                    new_b.append(b)
                    new_j.append(j)
                    new_c.append(c)
                else:
                    reuse_dst.append((j, c))
                    reuse_src.append((k, idx[b]))
        if reuse_dst:
            dst, src = np.array(reuse_dst).T, np.array(reuse_src).T
            fresh[dst[0], dst[1]] = traj[src[0], src[1]]
        if new_b:
            bb, jj = np.array(new_b), np.array(new_j)
            # the new episodes as one snapshot of a single slot with M stored episodes: [L, 1, M, ...]
            arrays = (read.obs, read.actions, read.rewards, read.step_mask)
            new = [torch.as_tensor(a[:, bb, jj][:, None], device=self.device) for a in arrays]
            episodes = MemoryTensors(*new, torch.ones(1, len(bb), dtype=torch.bool, device=self.device))
            v = self.net.embed_bank(i, episodes)[:, 0]  # [M, E]
            fresh[torch.as_tensor(jj), torch.as_tensor(new_c)] = v.to(fresh.dtype)
        slots = torch.as_tensor(idx[changed], device=self.device)
        traj[:, slots] = fresh
        self.state.slot_mask[i][slots] = torch.as_tensor(new_mask[changed], device=self.device)
        held.assign(idx[changed], read.index(changed))

    def observe(self, reward, done):
        pass

    @torch.no_grad()
    def act(self, obs, prev_action, prev_reward, episode_start, info):
        live = self._live
        if live is not None:
            if len(live) == 0:
                return np.zeros(self.num_envs, np.int64), {}
            action, extras = self._act(obs[live], prev_action[live], prev_reward[live], episode_start[live])

            def scatter(v: np.ndarray) -> np.ndarray:  # the live slots' values, zeros for the others
                full = np.zeros((self.num_envs, *v.shape[1:]), v.dtype)
                full[live] = v
                return full

            return scatter(action), {key: scatter(v) for key, v in extras.items()}
        return self._act(obs, prev_action, prev_reward, episode_start)

    def _act(self, obs, prev_action, prev_reward, episode_start):
        d = self.device
        trace = {} if self.trace else None
        logits, value = self.net.step(
            torch.as_tensor(obs, device=d),
            torch.as_tensor(prev_action, device=d),
            torch.as_tensor(prev_reward, device=d),
            torch.as_tensor(episode_start, device=d),
            self.state,
            trace=trace,
        )
        # One device-to-host copy per step; the action is chosen on the CPU with a CPU generator (the same
        # actions on every device, and resumable).
        out = torch.cat([torch.log_softmax(logits.float(), -1), value.float().unsqueeze(-1)], -1).cpu()
        logp_all, value = out[:, :-1], out[:, -1]
        if self.deterministic:
            action = logp_all.argmax(-1)
        else:
            action = torch.multinomial(logp_all.exp(), 1, generator=self.generator).squeeze(-1)
        logp = logp_all.gather(-1, action.unsqueeze(-1)).squeeze(-1)
        extras = {"logprob": logp.numpy(), "value": value.numpy()}
        if trace is not None:
            extras["probs"] = logp_all.exp().numpy()
            for i, (weights, mask) in enumerate(zip(trace.get("attention", []), trace.get("slot_mask", []))):
                extras[f"attention{i}"] = weights.float().cpu().numpy()
                extras[f"slot_mask{i}"] = mask.cpu().numpy()
            if "goal" in trace:
                extras["goal_probs"] = trace["goal"].cpu().numpy()
        return action.numpy(), extras
