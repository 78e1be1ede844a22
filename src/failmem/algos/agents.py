"""The agents that ``failmem train --agent NAME`` builds, and the adapter that runs a network as an Agent."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from failmem.errors import ConfigError
from failmem.memory.bank import MemoryBank, MemoryRead
from failmem.models.policy import MemoryTensors, ModelConfig, TrialPolicy


@dataclass(frozen=True)
class AgentSpec:
    """What distinguishes one agent from another.

    Attributes:
        banks: one (admission rule, when-full rule) per memory bank the agent reads.
        eval_context: the evaluation's context rule for this agent (``episode`` or ``trial``).
        description: one line for ``--help`` and the docs.
    """

    banks: tuple[tuple[str, str], ...]
    eval_context: str
    description: str


AGENTS: dict[str, AgentSpec] = {
    "memory": AgentSpec(
        (("failures", "evict_oldest"),),
        "episode",
        "SNAIL over the trial + a memory bank of past failures (the paper's method)",
    ),
    "snail": AgentSpec(
        (), "trial", "SNAIL over the trial, no memory bank; in evaluation it sees every earlier episode"
    ),
}


def agent_spec(name: str) -> AgentSpec:
    if name not in AGENTS:
        raise ConfigError(f"--agent must be one of {', '.join(AGENTS)} (got {name!r})")
    return AGENTS[name]


def make_banks(spec: AgentSpec, env, capacity: int, length: int) -> list[MemoryBank]:
    return [MemoryBank.for_env(env, capacity, length, admit, when_full) for admit, when_full in spec.banks]


def make_policy(spec: AgentSpec, env, model: ModelConfig, trial_steps: int, memory_length: int) -> TrialPolicy:
    return TrialPolicy(
        env.single_observation_space.shape,
        int(env.single_action_space.n),
        model,
        trial_steps,
        memory_length,
        len(spec.banks),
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

    def _tensors(self, memory: list[MemoryRead]) -> list[MemoryTensors]:
        return [MemoryTensors.from_read(read, self.device) for read in memory]

    @torch.no_grad()
    def start(self, task_ids, memory):
        self.state = self.net.start(self.num_envs, self._tensors(memory), self.max_len)

    @torch.no_grad()
    def restart(self, mask, memory, keep_context):
        mask_t = torch.as_tensor(mask, device=self.device)
        if memory:
            self.net.refresh_memory(self.state, mask_t, self._tensors(memory))
        if not keep_context:
            self.state.cache.reset(mask_t)

    @torch.no_grad()
    def act(self, obs, prev_action, prev_reward, episode_start, info):
        d = self.device
        logits, value = self.net.step(
            torch.as_tensor(obs, device=d),
            torch.as_tensor(prev_action, device=d),
            torch.as_tensor(prev_reward, device=d),
            torch.as_tensor(episode_start, device=d),
            self.state,
        )
        logp_all = torch.log_softmax(logits.float(), -1)
        if self.deterministic:
            action = logp_all.argmax(-1)
        else:
            # Sampled on the CPU with a CPU generator: the same actions on every device, and resumable.
            action = torch.multinomial(logp_all.exp().cpu(), 1, generator=self.generator).squeeze(-1).to(d)
        logp = logp_all.gather(-1, action.unsqueeze(-1)).squeeze(-1)
        return action.cpu().numpy(), {"logprob": logp.cpu().numpy(), "value": value.float().cpu().numpy()}
