"""PPO over trials.

The objective is the sum of rewards in a trial, so GAE runs over the whole trial: an episode that ends
inside it is *not* terminal for the value (the agent goes on collecting reward on the same task), and the
trial's end is (nothing follows it). Minibatches are whole trials, so that SNAIL and the memory reader see
exactly the context and the bank snapshot that the rollout saw, and the first epoch's probability ratio is
1 up to float rounding (tested).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from failmem.algos.labels import DISTIL_FROM, GOAL_LABELS, PATH_TARGETS, REACH_CHOICES, REACH_TARGETS
from failmem.algos.losses import add_recovery_losses, uses_heads
from failmem.errors import ConfigError, check_choice, check_non_negative, check_positive
from failmem.memory.bank import MemoryRead, pool_by_episode
from failmem.models.policy import MemoryTensors, TrialPolicy, unique_frames
from failmem.trials import Outcome, TrialBatch


@dataclass
class PPOConfig:
    """PPO over trials (paper Appendix A: gamma 0.999, entropy 0.004, Adam 2.5e-4, batch 12)."""

    num_trials: int = 32
    """B: trials run in parallel per rollout (one env each)."""
    trial_steps: int = 80
    """T: steps per trial (with --ppo.trial-episodes, the most a trial may take)."""
    trial_episodes: int = 0
    """K > 0: a trial ends after its K-th episode instead of after T steps, so that an agent whose test context
    spans K test episodes trains on trials shaped like its test (5 episodes: ``--ppo.trial-episodes 5
    --ppo.trial-steps 400`` on the gridworld); the steps after a trial's end are padding, out of the loss and
    of the env-step count. 0: trials of T steps (the paper)."""
    gamma: float = 0.999
    """Discount of rewards within a trial."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    epochs: int = 4
    """Passes over each rollout."""
    minibatch_trials: int = 8
    """Trials per minibatch (whole trials)."""
    minibatch_by_length: bool = False
    """Where trials end after K episodes (``--ppo.trial-episodes``): cut each epoch's minibatches from the
    trials sorted by length (ties in random order), each about an equal share of the rollout's steps, instead
    of ``minibatch_trials`` random trials each (:func:`minibatch_indices`). A minibatch is computed over its
    longest trial's steps, and a random one mostly holds one long trial. The number of minibatches (gradient
    steps) stays the same; advantages are then normalised over the whole rollout, since per minibatch would
    take out the difference between short trials and long ones."""
    lr: float = 2.5e-4
    """Adam learning rate."""
    anneal_lr: bool = False
    """Decay the learning rate linearly to 0 over --total-steps."""
    adam_eps: float = 1e-5
    """Adam epsilon."""
    clip: float = 0.2
    """Clip range of the probability ratio (and of the value change, with --ppo.clip-vloss)."""
    clip_vloss: bool = True
    """Clip the value loss around the rollout's values."""
    vf_coef: float = 0.5
    """Weight of the value loss."""
    ent_coef: float = 0.004
    """Weight of the entropy bonus."""
    max_grad_norm: float = 0.5
    """Gradient-norm clipping."""
    norm_adv: bool = True
    """Normalise advantages per minibatch."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this for the value and advantage targets (the policy sees raw rewards)."""
    avoidable_penalty: float = 0.0
    """P > 0 subtracts P from the training reward of every failure the trial's record shows was avoidable
    (:meth:`failmem.trials.TrialBatch.avoidable_failures`: a timeout, a trap the trial already showed, a
    failure after the trial found the goal), at the step that ends it. From the env's success and ``hit``
    alone; zero on an optimal agent's trials, so the optimum stays the env's (0: off, the paper)."""
    novelty_coef: float = 0.0
    """N > 0 adds N to the training reward of every step that leads to a frame its trial has not shown before
    (:meth:`failmem.trials.TrialBatch.arrival_counts` is 0: every episode of the trial counted, the count
    reset at the trial's start), in the episodes that end on a success or a trap (a timeout earns none, so
    wandering does not pay) and until the trial's first success (after it, going back is the optimum): a
    cross-episode first-visit bonus, so that a walk where the trial's earlier episodes went earns nothing and
    one where none went N per step (a count bonus N / sqrt(1 + n) pays a second visit 0.71 N: too little
    contrast). It counts frames that repeat exactly (the gridworld's cells, a user's discrete env); on a
    camera's frames, which never repeat, it is a constant N per step. Training only; 0: off, the paper."""
    goal_coef: float = 0.0
    """Weight of an auxiliary cross-entropy that predicts, at every step, which object is the task's goal
    from the policy's trunk (training only; its label: --ppo.goal-label; 0: off, the paper)."""
    goal_label: str = "env"
    """The goal head's label: ``env``, the task's goal as the env reports it (privileged: hidden state);
    ``hindsight``, the object the trial's first successful episode ended on (its ``hit``: what every env
    with a hit reports, no hidden label), trials that found none giving no label. Predicting it at a step is
    predicting where the goal lies given the trial so far: a belief that what was shown must shape."""
    shown_coef: float = 0.0
    """Weight of an auxiliary cross-entropy that predicts, at every step and for every object, what the agent
    was shown about it (nothing, a failure on it, or a success on it) from the policy's trunk: its bank's
    stored episodes and, where its history spans the trial, the trial's own earlier episodes
    (``TrialBatch.shown_outcomes`` with the record's own goal, so from the env's success and ``hit`` alone: no
    teacher, no hidden label; training only; 0: off, the paper). It asks the trunk, where the policy reads
    it, to carry what the memory says: the goal head's observable half."""
    hit_coef: float = 0.0
    """Weight of an auxiliary cross-entropy that predicts, from each stored episode's trajectory vector
    v_tau, which object that episode ended on (or none), so that the memory reader learns to read which
    block failed (the env's ``hit``, which the error modes use too; 0: off, the paper)."""
    path_coef: float = 0.0
    """Weight of an auxiliary cross-entropy that predicts, at every step, a move that starts a shortest walk
    to the task's goal (around its traps) from the policy's trunk: the log of the probability the head puts
    on the set of such moves (privileged: the env's teacher, ``untried_moves``, shown the goal; training only;
    0: off, the paper). It teaches the trunk "which way" to the block it believes is the goal."""
    path_target: str = "goal"
    """The path head's label: ``goal``, the shortest walks to the task's goal; ``untried``, the shortest
    walks to the nearest block that may still be the goal given what the agent was shown (the blocks its
    bank, or in a trial context its trial, shows it failed on are out; a shown success names the goal): the
    scripted oracle's move, a label that the agent's inputs determine (the env's ``untried_moves``)."""

    distil_coef: float = 0.0
    """Weight of a distillation of the path head into the policy: KL(path head || policy) at every step
    that has a path label, the path head's distribution held fixed (no gradient into the head), so that the
    policy's greedy move follows the walk the trunk already knows. It needs the path head
    (``--ppo.path-coef`` above 0); the head, not the label, is the target, so the policy learns only what
    the agent's own inputs determine. 0: off, the paper."""

    distil_from: str = "head"
    """What the distillation imitates (``DISTIL_FROM``): ``head``, the path head's distribution (the recipe's,
    2026-12-18); ``label``, the path label itself, the policy's -log of the probability it puts on the label's
    moves at every step that has one (DAgger: the teacher's moves on the agent's own states). ``label`` needs
    ``--ppo.path-target untried``, a label that the agent's inputs determine (``goal`` would teach the policy
    a move it cannot tell from what it was shown)."""

    reach_coef: float = 0.0
    """Weight of the reach head's cross-entropy: at every step of an episode that ended on an object, the
    move the agent took there, given that object as the target (hindsight relabelling of the agent's own
    walks: each taught as a walk to where it ended; from the env's ``hit``, no teacher). It asks the trunk
    for "the way to object j" for every j (0: off, the paper)."""
    reach_distil_coef: float = 0.0
    """Weight of a distillation of the reach head into the policy, KL(reach head toward j || policy), at the
    steps ``--ppo.reach-target`` names, j an object the trial's record has not shown to fail (the head held
    fixed). It needs the reach head (0: off, the paper)."""
    reach_choice: str = "follow"
    """How the reach distillation walks where the record allows several objects (``--ppo.reach-target
    untried``; ``algos.labels.REACH_CHOICES``): ``follow``, toward the one whose walk the policy already
    follows most (a negative on SNAIL, 2026-12-24: it kept walking to one object per task, EndSame 0.47 at
    2M); ``mix``, the mean of the walks toward all of them, none toward a trap the trial showed; ``near``,
    toward the one a steps head (beside the reach head, on its input, taught log(1 + the steps each walk
    took) by the same relabelled episodes) puts nearest: the scripted oracle's rule, from the agent's walks."""
    reach_temperature: float = 1.0
    """The reach distillation's target is the reach head's distribution toward j at this temperature (below 1:
    sharper; a head learnt from the agent's own walks spreads over every move they took). A head that knows
    nothing stays uniform at any temperature; its top move as a hard target (tried 2026-12-24, gated at 0.5)
    collapsed the policy's entropy to 0.002 within 0.5M steps and the agent then walked to no object; so
    did temperature 0.5 (0.003 at 0.34M: a sharper target makes sharper walks, which the head then learns).
    In (0, 1]; 1: the head's own distribution."""
    reach_discount: float = 1.0
    """The reach head's discounted relabelling: each labelled step weighted by this ** (the steps its walk
    still took to reach its object), so that the head learns the quicker of the agent's own walks to each
    object, not their average (WGCSL's discounted relabelling weight; in (0, 1]; 1: every step alike)."""
    reach_target: str = "left"
    """Where the reach head is distilled (``algos.labels.REACH_TARGETS``): ``left``, every step whose trial's
    record leaves one object not shown to fail (both traps shown, or the goal found); ``eliminated``, only
    where the traps shown leave one object and the trial has not found the goal (after a success the
    label-free agents go back anyway); ``untried``, every step whose record leaves any object not shown to
    fail, toward them as ``--ppo.reach-choice`` says (the scripted oracle's rule, "walk to an object not yet
    shown to fail", with the agent's own walks for the teacher's shortest ones; best with
    ``--model.reach-input frame``: a head on the trunk copies the policy). The same for an agent whose
    record is its bank of failures (the memory agent's per-episode context): a bank shows no goal."""

    def validate(self) -> None:
        """Raise ConfigError naming the first option out of range."""
        check_positive(
            {
                "--ppo.num-trials": self.num_trials,
                "--ppo.trial-steps": self.trial_steps,
                "--ppo.epochs": self.epochs,
                "--ppo.minibatch-trials": self.minibatch_trials,
                "--ppo.lr": self.lr,
            }
        )
        check_non_negative(
            {
                "--ppo.trial-episodes": self.trial_episodes,
                "--ppo.avoidable-penalty": self.avoidable_penalty,
                "--ppo.novelty-coef": self.novelty_coef,
                "--ppo.goal-coef": self.goal_coef,
                "--ppo.shown-coef": self.shown_coef,
                "--ppo.hit-coef": self.hit_coef,
                "--ppo.path-coef": self.path_coef,
                "--ppo.distil-coef": self.distil_coef,
                "--ppo.reach-coef": self.reach_coef,
                "--ppo.reach-distil-coef": self.reach_distil_coef,
            }
        )
        if self.reach_distil_coef > 0 and self.reach_coef <= 0:
            raise ConfigError(
                f"--ppo.reach-distil-coef {self.reach_distil_coef} distils the reach head into the policy and needs "
                "the reach head: set --ppo.reach-coef above 0 (or --ppo.reach-distil-coef 0)"
            )
        if self.minibatch_trials > self.num_trials:
            raise ConfigError(
                f"--ppo.minibatch-trials ({self.minibatch_trials}) must be at most --ppo.num-trials "
                f"({self.num_trials}), the trials of one rollout"
            )
        if self.minibatch_by_length and self.trial_episodes <= 0:
            raise ConfigError(
                "--ppo.minibatch-by-length groups trials of K episodes by their length and needs "
                "--ppo.trial-episodes K above 0 (trials of --ppo.trial-steps steps all have the same length)"
            )
        if self.distil_coef > 0 and self.path_coef <= 0:
            raise ConfigError(
                f"--ppo.distil-coef {self.distil_coef} distils the path head into the policy and needs the path "
                "head: set --ppo.path-coef above 0 (or --ppo.distil-coef 0)"
            )
        check_choice("--ppo.path-target", self.path_target, PATH_TARGETS)
        check_choice("--ppo.distil-from", self.distil_from, DISTIL_FROM)
        if self.distil_coef > 0 and self.distil_from == "label" and self.path_target != "untried":
            raise ConfigError(
                f"--ppo.distil-from label imitates the path label itself and needs --ppo.path-target untried (got "
                f"{self.path_target!r}: the walk to the hidden goal is not a move the agent's inputs determine; or set "
                "--ppo.distil-from head)"
            )
        check_choice("--ppo.goal-label", self.goal_label, GOAL_LABELS)
        check_choice("--ppo.reach-target", self.reach_target, REACH_TARGETS)
        check_choice("--ppo.reach-choice", self.reach_choice, REACH_CHOICES)
        if not 0 < self.reach_temperature <= 1:
            raise ConfigError(
                f"--ppo.reach-temperature must lie in (0, 1] (got {self.reach_temperature}; 1: the head's distribution)"
            )
        if not 0 < self.reach_discount <= 1:
            raise ConfigError(f"--ppo.reach-discount must lie in (0, 1] (got {self.reach_discount}; 1: no weighting)")
        if not 0 <= self.gamma <= 1 or not 0 <= self.gae_lambda <= 1:
            raise ConfigError(
                f"--ppo.gamma and --ppo.gae-lambda must lie in [0, 1] (got {self.gamma}, {self.gae_lambda})"
            )


def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    gamma: float,
    lam: float,
    last_value: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimates over whole trials.

    Args:
        rewards: [T, B].
        values: [T, B], V(s_t) from the rollout.
        last_value: [B], V of the state after step T-1; None: the end is terminal (V = 0 there).

    Returns:
        advantages [T, B] and returns (advantages + values) [T, B], with the trial's end terminal
        (unless last_value is given) and no other terminal inside the trial.
    """
    t_max = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    end_value = torch.zeros_like(values[0]) if last_value is None else last_value
    for t in reversed(range(t_max)):
        next_value = values[t + 1] if t + 1 < t_max else end_value
        delta = rewards[t] + gamma * next_value - values[t]
        last = delta + gamma * lam * last
        adv[t] = last
    return adv, adv + values


@dataclass
class RolloutTensors:
    """A :class:`TrialBatch` on the learner's device, with the PPO targets. Everything is [T, B, ...].

    With ``frames`` (uint8 [U, H, W, C], the rollout's distinct frames: the trials' observations and the
    banks' stored steps), ``obs`` is int64 [T, B] and each snapshot's ``obs`` int64 [L, B, N], indices
    into it (-1 where no step is stored), so that each minibatch encodes each distinct frame once. Without,
    they are the uint8 images themselves.
    """

    obs: torch.Tensor
    prev_actions: torch.Tensor
    prev_rewards: torch.Tensor
    episode_start: torch.Tensor
    actions: torch.Tensor
    logprobs: torch.Tensor
    values: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor
    memory: list[MemoryTensors]
    frames: torch.Tensor | None = None
    goal: torch.Tensor | None = None
    """int64 [B], each trial's goal object (the auxiliary goal head's label: ``--ppo.goal-label``; -1: none),
    where there is one."""
    path_moves: torch.Tensor | None = None
    """bool [T, B, A], the moves from each step's cell that start a shortest walk to the goal (the path
    head's label; ``--ppo.path-coef``)."""
    reach_on: torch.Tensor | None = None
    """int64 [T, B], the object each step's episode ended on (-1: none; the reach head's label)."""
    reach_allowed: torch.Tensor | None = None
    """bool [T, B, X], the objects each step's reach distillation may walk to (``--ppo.reach-target``:
    :func:`failmem.algos.labels.reach_labels`)."""
    reach_left: torch.Tensor | None = None
    """int64 [T, B], the steps after each step until its episode ended (-1: it did not end inside the
    rollout; the steps head's label, ``--ppo.reach-choice near``; None: no steps head)."""
    shown: torch.Tensor | None = None
    """int64 [T, B, X], what each step's agent was shown about each object (0 nothing, 1 a failure, 2 a
    success; the shown head's label, ``--ppo.shown-coef``; None: no shown head)."""
    reach_weight: torch.Tensor | None = None
    """float32 [T, B], each step's weight in the reach head's loss (``--ppo.reach-discount`` below 1; None:
    every labelled step alike)."""
    novelty: torch.Tensor | None = None
    """float32 [T, B], the novelty bonus added to the training reward (``--ppo.novelty-coef``; None: off)."""
    valid: torch.Tensor | None = None
    """bool [T, B], the steps inside the trials where trials end after K episodes (``--ppo.trial-episodes``;
    the loss is over these only, and the trial's end is terminal); None: every step."""

    @classmethod
    def from_batch(
        cls,
        batch: TrialBatch,
        cfg: PPOConfig,
        device,
        share_frames: bool = True,
        path_moves: np.ndarray | None = None,
        reach: tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None] | None = None,
        shown: np.ndarray | None = None,
    ) -> RolloutTensors:
        t = lambda a: torch.as_tensor(a, device=device)  # noqa: E731
        values = t(batch.extras["value"])
        valid = None if batch.valid is None else t(batch.valid)
        if valid is not None:  # nothing follows a trial's end: V = 0 on the padding after it (its rewards are 0)
            values = values * valid
            if path_moves is not None:
                path_moves = path_moves & batch.valid[..., None]
        rewards = batch.rewards
        if cfg.avoidable_penalty > 0:  # training only: the record and its logs keep the env's rewards
            rewards = rewards - np.float32(cfg.avoidable_penalty) * batch.avoidable_failures()
        novelty = novelty_bonus(batch, cfg.novelty_coef) if cfg.novelty_coef > 0 else None
        if novelty is not None:
            rewards = rewards + novelty
        adv, ret = gae(t(rewards) * cfg.reward_scale, values, cfg.gamma, cfg.gae_lambda)
        if batch.memory_by_episode:
            reads, visible = [], []
            for i in range(len(batch.memory)):
                pool, vis = pool_by_episode([r[i] for r in batch.memory_by_episode])
                reads.append(pool)
                visible.append(vis)
        else:
            reads, visible = list(batch.memory), [None] * len(batch.memory)
        obs, frames = batch.obs, None
        if share_frames:
            obs, reads, frames = _share_frames(batch.obs, reads)
        return cls(
            obs=t(obs),
            prev_actions=t(batch.prev_actions),
            prev_rewards=t(batch.prev_rewards),
            episode_start=t(batch.episode_start),
            actions=t(batch.actions),
            logprobs=t(batch.extras["logprob"]),
            values=values,
            advantages=adv,
            returns=ret,
            memory=[MemoryTensors.from_read(r, device, vis) for r, vis in zip(reads, visible)],
            frames=None if frames is None else t(frames),
            goal=_goal_label(batch, cfg.goal_label, t),
            path_moves=None if path_moves is None else t(path_moves),
            reach_on=None if reach is None else t(reach[0]),
            reach_allowed=None if reach is None else t(reach[1]),
            reach_weight=None if reach is None or reach[2] is None else t(reach[2]),
            reach_left=None if reach is None or reach[3] is None else t(reach[3]),
            shown=None if shown is None else t(shown.astype(np.int64)),
            novelty=None if novelty is None else t(novelty),
            valid=valid,
        )


def novelty_bonus(batch: TrialBatch, coef: float) -> np.ndarray:
    """float32 [T, B]: ``--ppo.novelty-coef``'s training reward, coef at each step that leads to a frame its
    trial has not shown before, in an episode that ended on a success or a trap; zero elsewhere and from the
    step of the trial's first success on."""
    ended = np.zeros(batch.outcome.shape, bool)
    for b, first, last, outcome in batch.episodes():
        ended[first : last + 1, b] = outcome in (Outcome.SUCCESS, Outcome.TRAP)
    frame_ids = unique_frames(batch.obs.reshape(-1, *batch.obs.shape[2:]))[1].reshape(batch.obs.shape[:2])
    bonus = np.where((batch.arrival_counts(frame_ids) == 0) & ended, np.float32(coef), np.float32(0))
    won = batch.outcome == Outcome.SUCCESS
    bonus[np.cumsum(won, 0) > 0] = 0.0
    return bonus


def _goal_label(batch: TrialBatch, label: str, t):
    """The goal head's label int64 [B] (-1: none) by ``--ppo.goal-label``, or None where there is none."""
    if label == "hindsight":
        return t(batch.found_goal())
    return None if batch.goal is None else t(batch.goal)


def _share_frames(obs: np.ndarray, reads: list[MemoryRead]):
    """(obs ids int64 [T, B], the reads with ``obs`` as ids int64 [L, B, N] (-1: no step), the distinct
    frames uint8 [U, H, W, C]) of a rollout's observations uint8 [T, B, H, W, C] and bank snapshots."""
    frame_shape = obs.shape[2:]
    parts = [obs.reshape(-1, *frame_shape)] + [r.obs[r.step_mask] for r in reads if r.obs is not None]
    table, ids = unique_frames(np.concatenate(parts))
    sizes = np.cumsum([len(p) for p in parts])[:-1]
    pieces = np.split(ids, sizes)
    out, k = [], 1
    for r in reads:
        if r.obs is None:
            out.append(r)
            continue
        mem_ids = np.full(r.step_mask.shape, -1, np.int64)
        mem_ids[r.step_mask] = pieces[k]
        k += 1
        out.append(dataclasses.replace(r, obs=mem_ids))
    return pieces[0].reshape(obs.shape[:2]), out, table


def ppo_loss(
    logits: torch.Tensor,
    values: torch.Tensor,
    actions: torch.Tensor,
    old_logprobs: torch.Tensor,
    advantages: torch.Tensor,
    returns: torch.Tensor,
    old_values: torch.Tensor | None,
    *,
    clip: float,
    vf_coef: float,
    ent_coef: float,
    norm_adv: bool,
    mask: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict]:
    """The clipped PPO objective, a pure function of the policy's outputs and the rollout's targets (the
    training update and PPO-finetune's test-time epochs both call it).

    Args:
        logits: [..., A]; values: [...] (any leading shape, the same for every other tensor).
        actions: int, the actions taken; old_logprobs: their log-probabilities when they were taken.
        advantages, returns: the GAE targets.
        old_values: the rollout's values, to clip the value change to +-clip; None: no value clipping.
        clip: the probability ratio's clip range; vf_coef, ent_coef: weights of the value loss and of the
            entropy bonus; norm_adv: normalise the advantages over these steps first.
        mask: bool, the leading shape: the loss is that of the steps where it is True alone (the padding
            after trials of K episodes; None: every step).

    Returns the loss and its parts as 0-dim tensors (``policy_loss``, ``value_loss``, ``entropy``,
    ``approx_kl``, ``clipfrac``, ``ratio_dev`` = max |ratio - 1|), detached.
    """
    if mask is not None:
        logits, values, actions, old_logprobs, advantages, returns = (
            x[mask] for x in (logits, values, actions, old_logprobs, advantages, returns)
        )
        old_values = None if old_values is None else old_values[mask]
    logp_all = F.log_softmax(logits, -1)
    logp = logp_all.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    entropy = -(logp_all.exp() * logp_all).sum(-1).mean()
    log_ratio = logp - old_logprobs
    ratio = log_ratio.exp()
    adv = advantages
    if norm_adv:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    pg_loss = torch.max(-adv * ratio, -adv * ratio.clamp(1 - clip, 1 + clip)).mean()
    if old_values is not None:
        clipped = old_values + (values - old_values).clamp(-clip, clip)
        v_loss = 0.5 * torch.max((values - returns) ** 2, (clipped - returns) ** 2).mean()
    else:
        v_loss = 0.5 * ((values - returns) ** 2).mean()
    loss = pg_loss - ent_coef * entropy + vf_coef * v_loss
    with torch.no_grad():  # 0-dim tensors: read once per update, no host sync per minibatch
        stats = {
            "policy_loss": pg_loss.detach(),
            "value_loss": v_loss.detach(),
            "entropy": entropy.detach(),
            "approx_kl": ((ratio - 1) - log_ratio).mean(),
            "clipfrac": ((ratio - 1).abs() > clip).float().mean(),
            "ratio_dev": (ratio - 1).abs().max(),
        }
    return loss, stats


def make_adam(params, lr: float, eps: float) -> torch.optim.Adam:
    """Adam with its fused kernel (one pass over all parameters: 1.2 ms a step here against 4.3 ms for the
    per-tensor loop on the CPU preset's network); the per-tensor loop where this torch has no fused Adam."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, eps=eps, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr, eps=eps)


class PPO:
    """The PPO update of a :class:`TrialPolicy` from rollouts of whole trials."""

    def __init__(self, net: TrialPolicy, cfg: PPOConfig):
        self.net, self.cfg = net, cfg
        self.optimizer = make_adam(net.parameters(), cfg.lr, cfg.adam_eps)

    def set_lr(self, lr: float) -> None:
        for group in self.optimizer.param_groups:
            group["lr"] = lr

    def loss(
        self, data: RolloutTensors, idx: torch.Tensor, steps: int | None = None, norm_adv: bool | None = None
    ) -> tuple[torch.Tensor, dict]:
        """PPO loss on the trials idx (columns of the [T, B] arrays), over their first ``steps`` steps (None:
        all T). Where trials end after K episodes, ``steps`` = the longest of these trials is the same loss
        as all T: the rest is padding for all of them, and nothing in the network looks ahead in time.
        ``norm_adv``: normalise the advantages over these steps (None: ``--ppo.norm-adv``)."""
        cfg = self.cfg
        ts = slice(None, steps)
        memory = [m.index(idx) for m in data.memory]
        mask = None if data.valid is None else data.valid[ts, idx]
        aux = uses_heads(cfg)
        out = self.net(
            data.obs[ts, idx],
            data.prev_actions[ts, idx],
            data.prev_rewards[ts, idx],
            data.episode_start[ts, idx],
            memory,
            frames=data.frames,
            aux=aux,
        )
        logits, values = out[:2]
        loss, stats = ppo_loss(
            logits,
            values,
            data.actions[ts, idx],
            data.logprobs[ts, idx],
            data.advantages[ts, idx],
            data.returns[ts, idx],
            data.values[ts, idx] if cfg.clip_vloss else None,
            clip=cfg.clip,
            vf_coef=cfg.vf_coef,
            ent_coef=cfg.ent_coef,
            norm_adv=cfg.norm_adv if norm_adv is None else norm_adv,
            mask=mask,
        )
        if aux:
            goal = None if data.goal is None else data.goal[idx]
            moves = None if data.path_moves is None else data.path_moves[ts, idx]
            reach = None
            if data.reach_on is not None:
                weight = None if data.reach_weight is None else data.reach_weight[ts, idx]
                left = None if data.reach_left is None else data.reach_left[ts, idx]
                reach = (data.actions[ts, idx], data.reach_on[ts, idx], data.reach_allowed[ts, idx], weight, left)
            shown = None if data.shown is None else data.shown[ts, idx]
            loss, extra = add_recovery_losses(cfg, loss, logits, out[2], goal, memory, moves, mask, reach, shown)
            stats.update(extra)
        return loss, stats

    def update(self, data: RolloutTensors, gen: torch.Generator) -> dict:
        """``epochs`` passes of minibatches of whole trials. Returns mean stats, plus ``first_ratio_dev``:
        max |ratio - 1| on the first minibatch (0 up to rounding when the rollout is replayed exactly).

        The statistics stay on the device until the end (one host sync per update, none per minibatch).
        A non-finite loss anywhere restores the weights and the optimizer to their state before the update
        and raises FloatingPointError. Where trials end after K episodes, each minibatch runs over its
        longest trial's steps only, not the rollout's (the padding after a trial's end is most of a
        rollout: a few trials of 5 timeouts set its length)."""
        cfg = self.cfg
        b = data.actions.shape[1]
        mb = min(cfg.minibatch_trials, b)
        before = _snapshot(self.net, self.optimizer)
        rows, finite = [], torch.ones((), dtype=torch.bool, device=data.actions.device)
        lengths = None if data.valid is None else data.valid.sum(0).cpu()  # each trial's steps (a prefix)
        by_length = cfg.minibatch_by_length and lengths is not None
        norm_adv = None
        if by_length and cfg.norm_adv:  # over the rollout: the minibatches are not samples of it
            data, norm_adv = rollout_normalised(data), False
        for _ in range(cfg.epochs):
            for idx in minibatch_indices(b, mb, gen, lengths if by_length else None):
                steps = None if lengths is None else int(lengths[idx].max())
                loss, stats = self.loss(data, idx.to(data.actions.device), steps, norm_adv)
                finite &= torch.isfinite(loss)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                stats["grad_norm"] = nn.utils.clip_grad_norm_(self.net.parameters(), cfg.max_grad_norm)
                self.optimizer.step()
                rows.append(torch.stack([v.float() for v in stats.values()]))
        keys = list(stats)
        table = torch.stack(rows)  # [minibatches, stats]
        returns, values = (
            (data.returns, data.values) if data.valid is None else (data.returns[data.valid], data.values[data.valid])
        )
        var_y = returns.var()
        explained = 1 - (returns - values).var() / var_y
        means, first, ev, ok, var_ok = (
            table.mean(0).tolist(),
            table[0].tolist(),
            explained.item(),
            bool(finite),
            bool(var_y > 0),
        )
        if not ok:
            _restore(self.net, self.optimizer, before)
            raise FloatingPointError("the PPO loss is not finite")
        out = dict(zip(keys, means))
        out["first_ratio_dev"] = first[keys.index("ratio_dev")]
        out["explained_variance"] = ev if var_ok else float("nan")
        return out


def minibatch_indices(b: int, mb: int, gen: torch.Generator, lengths: torch.Tensor | None = None) -> list[torch.Tensor]:
    """One epoch's minibatches of the trials 0..b-1: ``ceil(b / mb)`` index tensors that cover each trial once.

    Without ``lengths``: a random permutation cut into ``mb`` trials each (the last may hold fewer). With
    ``lengths`` (int [b], each trial's steps): the trials sorted by length, ties in random order, cut into as
    many groups, each holding about an equal share of the steps (at least one trial each), in random order:
    a group is computed over its longest trial's steps, so that similar lengths compute little padding, and
    equal shares of steps keep each step's weight in the epoch about that of random minibatches.
    """
    order = torch.randperm(b, generator=gen)
    n = -(-b // mb)
    if lengths is None:
        return [order[start : start + mb] for start in range(0, b, mb)]
    order = order[torch.sort(lengths[order], stable=True).indices]
    cum = torch.cumsum(lengths[order].double(), 0)
    targets = cum[-1] * torch.arange(1, n, dtype=torch.float64) / n
    cuts = (torch.searchsorted(cum, targets) + 1).tolist()  # the first trial of each next group
    for k in range(n - 1):  # each group keeps at least one trial
        lo = (cuts[k - 1] if k else 0) + 1
        cuts[k] = min(max(cuts[k], lo), b - (n - 1 - k))
    groups = torch.tensor_split(order, cuts)
    return [groups[i] for i in torch.randperm(n, generator=gen).tolist()]


def rollout_normalised(data: RolloutTensors) -> RolloutTensors:
    """``data`` with its advantages normalised by the mean and deviation of the rollout's steps (the valid ones
    where trials end after K episodes; the padding, out of every loss, is shifted alike)."""
    adv = data.advantages
    inside = adv if data.valid is None else adv[data.valid]
    return dataclasses.replace(data, advantages=(adv - inside.mean()) / (inside.std() + 1e-8))


def _snapshot(net: nn.Module, optimizer: torch.optim.Optimizer):
    """Copies of the weights and the optimizer's per-parameter state (restored if an update diverges):
    tensor clones, 2.6 ms on the CPU preset's network (a deepcopy of the optimizer's state_dict
    took 7.5 ms of every update)."""
    weights = {k: v.detach().clone() for k, v in net.state_dict().items()}
    state = {p: {k: v.clone() if torch.is_tensor(v) else v for k, v in s.items()} for p, s in optimizer.state.items()}
    return weights, state


def _restore(net: nn.Module, optimizer: torch.optim.Optimizer, snapshot) -> None:
    weights, state = snapshot
    net.load_state_dict(weights)
    optimizer.state.clear()
    optimizer.state.update(state)
