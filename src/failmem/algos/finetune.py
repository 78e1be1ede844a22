"""The PPO-finetune baselines' test-time adaptation (paper section 3, baseline 2).

The policy is trained with PPO on the training tasks like every other agent. In the evaluation, each task
gets its own copy of the trained policy, and after every test episode that copy takes PPO steps on the
episode it just played (its own actions, log-probabilities and values; GAE whose last step is bootstrapped
with the value of the episode's first frame, since the next episode restarts the task there: the episode's
end is not terminal), with an Adam optimiser of its own that persists across the task's episodes. The next
episode is played by the fine-tuned copy. Nothing is shared between tasks.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch

from failmem.algos.agents import NetAgent
from failmem.algos.ppo import gae, ppo_loss
from failmem.models.policy import TrialPolicy


@dataclass
class FinetuneConfig:
    """Test-time fine-tuning of the PPO-finetune agents: PPO on each task's copy after each test episode."""

    epochs: int = 10
    """Full-batch PPO epochs on the episode just played."""
    lr: float = 1e-4
    """Adam learning rate of each task's copy."""
    clip: float = 0.2
    """Clip range of the probability ratio."""
    vf_coef: float = 0.5
    """Weight of the value loss."""
    ent_coef: float = 0.0
    """Weight of the entropy bonus."""
    max_grad_norm: float = 0.5
    """Gradient-norm clipping."""
    norm_adv: bool = False
    """Normalise the advantages of the episode (mean 0, std 1). Off by default: centring the advantages
    of one episode takes away its outcome, so even a successful episode pushes some of its own moves down."""


def episode_tensors(record: list[tuple], device: torch.device | str = "cpu") -> tuple[torch.Tensor, ...]:
    """One slot's recorded episode as one-trial tensors: obs [T, 1, H, W, C], previous actions [T, 1],
    previous rewards [T, 1], episode starts [T, 1] (True at step 0: the episode is the whole context),
    actions [T, 1] and their log-probabilities at acting time [T, 1]."""
    cols = list(zip(*record))
    obs = torch.as_tensor(np.stack(cols[0])[:, None], device=device)
    prev_a = torch.as_tensor(np.array(cols[1], np.int64)[:, None], device=device)
    prev_r = torch.as_tensor(np.array(cols[2], np.float32)[:, None], device=device)
    start = torch.as_tensor(np.array(cols[3], bool)[:, None], device=device)
    start[0] = True
    actions = torch.as_tensor(np.array(cols[4], np.int64)[:, None], device=device)
    old_logp = torch.as_tensor(np.array(cols[5], np.float32)[:, None], device=device)
    return obs, prev_a, prev_r, start, actions, old_logp


class FinetuneAgent:
    """An :class:`failmem.agent.Agent` that fine-tunes a per-task copy of ``net`` after each episode.

    Slots act with the shared trained policy until their first episode ends, then with their own copy.

    Args:
        net: the trained policy (not modified).
        num_envs: B.
        max_len: planned context length.
        cfg: the fine-tuning settings.
        gamma, gae_lambda, reward_scale: the PPO targets, as in training.
        generator, deterministic: as for :class:`NetAgent`.
    """

    def __init__(
        self,
        net: TrialPolicy,
        num_envs: int,
        max_len: int,
        cfg: FinetuneConfig,
        gamma: float,
        gae_lambda: float,
        reward_scale: float,
        generator: torch.Generator | None = None,
        deterministic: bool = False,
    ):
        self.net, self.num_envs, self.max_len, self.cfg = net, num_envs, max_len, cfg
        self.gamma, self.gae_lambda, self.reward_scale = gamma, gae_lambda, reward_scale
        self.generator, self.deterministic = generator, deterministic
        self.shared = NetAgent(net, num_envs, max_len, generator, deterministic)
        self.own: dict[int, NetAgent] = {}
        self.optimizers: dict[int, torch.optim.Optimizer] = {}
        self.record: list[list[tuple]] = [[] for _ in range(num_envs)]
        self.rewards: list[list[float]] = [[] for _ in range(num_envs)]

    def start(self, task_ids, memory):
        self.shared.start(task_ids, memory)
        self.own.clear()
        self.optimizers.clear()
        self.record = [[] for _ in range(self.num_envs)]
        self.rewards = [[] for _ in range(self.num_envs)]

    def act(self, obs, prev_action, prev_reward, episode_start, info):
        actions, extras = self.shared.act(obs, prev_action, prev_reward, episode_start, info)
        for b, agent in self.own.items():
            a, e = agent.act(
                obs[b : b + 1], prev_action[b : b + 1], prev_reward[b : b + 1], episode_start[b : b + 1], {}
            )
            actions[b] = a[0]
            for k in extras:
                extras[k][b] = e[k][0]
        for b in range(self.num_envs):
            self.record[b].append(
                (obs[b].copy(), prev_action[b], prev_reward[b], episode_start[b], actions[b], extras["logprob"][b])
            )
        return actions, extras

    def observe(self, reward, done):
        for b in range(self.num_envs):
            self.rewards[b].append(float(reward[b]))

    def restart(self, mask, memory, keep_context):
        self.shared.restart(mask, memory, keep_context)
        for b in np.flatnonzero(mask):
            self._finetune(int(b))
            self.record[b], self.rewards[b] = [], []

    def _finetune(self, b: int) -> None:
        """PPO epochs on slot b's last episode, on slot b's copy of the policy."""
        if b not in self.own:
            net = copy.deepcopy(self.net)
            self.optimizers[b] = torch.optim.Adam(net.parameters(), lr=self.cfg.lr, eps=1e-5)
            self.own[b] = NetAgent(net, 1, self.max_len, self.generator, self.deterministic)
            self.own[b].trace = self.shared.trace  # the same extras as the shared policy's
        agent, opt, cfg = self.own[b], self.optimizers[b], self.cfg
        net, device = agent.net, agent.device
        obs, prev_a, prev_r, start, actions, old_logp = episode_tensors(self.record[b], device)
        rewards = torch.as_tensor(np.array(self.rewards[b], np.float32)[:, None], device=device)
        net.train()
        with torch.no_grad():
            values = net(obs, prev_a, prev_r, start, [])[1]
        # The value head learned the rest of a trial's return, and a test episode is not the end of the
        # task: the next episode restarts it from its start, whose value V(first frame of this episode)
        # bootstraps the last step. Treating the episode's end as terminal would make every advantage
        # about -V and push down every move of even a successful episode.
        adv, ret = gae(rewards * self.reward_scale, values, self.gamma, self.gae_lambda, last_value=values[0])
        if cfg.norm_adv and adv.numel() > 1:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        for _ in range(cfg.epochs):
            logits, v = net(obs, prev_a, prev_r, start, [])
            loss, _ = ppo_loss(
                logits, v, actions, old_logp, adv, ret, None,
                clip=cfg.clip, vf_coef=cfg.vf_coef, ent_coef=cfg.ent_coef, norm_adv=False,
            )  # fmt: skip
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm)
            opt.step()
        agent.start(None, [])
