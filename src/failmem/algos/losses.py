"""The recovery recipe's losses beside PPO's (:func:`failmem.algos.ppo.ppo_loss`): the auxiliary heads'
cross-entropies (:class:`failmem.models.heads.RecoveryHeads`) and the distillation of the path head into the
policy, each weighted by its coefficient in :class:`failmem.algos.ppo.PPOConfig`."""

from __future__ import annotations

import torch
from torch.nn import functional as F


def aux_losses(
    heads: dict,
    goal: torch.Tensor | None,
    memory: list,
    path_moves: torch.Tensor | None = None,
    mask=None,
    shown: torch.Tensor | None = None,
) -> dict:
    """The auxiliary cross-entropies and accuracies of the heads' logits (:meth:`RecoveryHeads.forward`).

    Args:
        heads: ``goal`` logits [T, B, X], ``hit``, one [N, B, X + 1] per bank read, and/or ``path`` [T, B, A].
        goal: int64 [B], each trial's goal object (-1: none, no loss on that trial's steps).
        memory: the snapshots (:class:`failmem.models.policy.MemoryTensors`) the heads read; ``hits`` [B, N]
            labels each slot (-1: none, class X).
        path_moves: bool [T, B, A], the teacher's moves (False everywhere on a step without a label).
        mask: bool [T, B], the steps inside the trials (None: all); the goal and shown heads' losses are over
            these.
        shown: int64 [T, B, X], what each step's agent was shown about each object (the shown head's label).

    Returns ``goal_loss`` / ``goal_acc`` (mean over every step), ``hit_loss`` / ``hit_acc`` (mean over
    the stored episodes; 0 when no bank holds one) and ``path_loss`` / ``path_acc`` (-log of the head's
    probability of the set of the teacher's moves, and how often its top move is one of them, mean over the
    steps that have a label) and ``shown_loss`` / ``shown_acc`` (mean over every step and object), for the
    heads that exist."""
    out = {}
    if "goal" in heads:
        if goal is None:
            raise ValueError("the goal head needs each trial's goal (the env reports no goal)")
        logits = heads["goal"].float()
        target = goal.expand(logits.shape[0], -1)
        keep = target >= 0  # a hindsight label is -1 in a trial that found no goal
        if mask is not None:
            keep = keep & mask
        logits, target = logits[keep], target[keep]
        n = max(int(target.numel()), 1)
        out["goal_loss"] = F.cross_entropy(logits, target, reduction="sum") / n
        out["goal_acc"] = (logits.argmax(-1) == target).float().sum() / n
    if "shown" in heads:
        if shown is None:
            raise ValueError("the shown head needs what each step was shown (the env reports no hit)")
        logits, target = heads["shown"].float(), shown  # [T, B, X, 3], [T, B, X]
        if mask is not None:
            logits, target = logits[mask], target[mask]  # [n, X, 3], [n, X]
        n = max(int(target.numel()), 1)
        ce = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), target.reshape(-1), reduction="sum")
        out["shown_loss"] = ce / n
        out["shown_acc"] = (logits.argmax(-1) == target).float().sum() / n
    if "hit" in heads:
        losses, right, count = [], [], []
        for logits, mem in zip(heads["hit"], memory):
            logits = logits.float().transpose(0, 1)  # [B, N, X + 1]
            none = logits.shape[-1] - 1
            target = torch.where(mem.hits < 0, torch.full_like(mem.hits, none), mem.hits)
            slots = mem.slot_mask.float()  # not ``mask`` (the steps), which this loop must not shadow
            ce = F.cross_entropy(logits.reshape(-1, none + 1), target.reshape(-1), reduction="none")
            losses.append((ce * slots.reshape(-1)).sum())
            right.append(((logits.argmax(-1) == target).float() * slots).sum())
            count.append(slots.sum())
        n = torch.stack(count).sum().clamp(min=1.0)
        out["hit_loss"] = torch.stack(losses).sum() / n
        out["hit_acc"] = torch.stack(right).sum() / n
    if "path" in heads:
        if path_moves is None:
            raise ValueError("the path head needs each step's teacher moves (the env reports none)")
        logits = heads["path"].float()
        valid = path_moves.any(-1)  # [T, B]
        on_path = torch.logsumexp(logits.masked_fill(~path_moves, float("-inf")), -1)
        nll = torch.where(valid, torch.logsumexp(logits, -1) - on_path, torch.zeros_like(on_path))
        n = valid.sum().clamp(min=1)
        out["path_loss"] = nll.sum() / n
        out["path_acc"] = path_moves.gather(-1, logits.argmax(-1, keepdim=True)).sum() / n  # False off the valid steps
    return out


def distil_loss(logits: torch.Tensor, path_logits: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """KL(path head || policy), mean over the valid steps, with the path head held fixed.

    Args:
        logits: the policy's logits [T, B, A].
        path_logits: the path head's logits [T, B, A] (detached here: the head is the teacher).
        valid: bool [T, B], the steps that have a path label (0 where none has one)."""
    teacher = torch.log_softmax(path_logits.detach().float(), -1)
    student = torch.log_softmax(logits.float(), -1)
    kl = (teacher.exp() * (teacher - student)).sum(-1)
    return torch.where(valid, kl, torch.zeros_like(kl)).sum() / valid.sum().clamp(min=1)


def label_distil_loss(logits: torch.Tensor, path_moves: torch.Tensor) -> torch.Tensor:
    """DAgger's loss on the policy itself: -log of the probability the policy puts on the labelled moves, mean
    over the steps that have a label (the label's moves are equally good, so the policy may take any of them).

    Args:
        logits: the policy's logits [T, B, A].
        path_moves: bool [T, B, A], each step's labelled moves (False everywhere on a step without a label)."""
    logits = logits.float()
    valid = path_moves.any(-1)  # [T, B]
    on_path = torch.logsumexp(logits.masked_fill(~path_moves, float("-inf")), -1)
    nll = torch.where(valid, torch.logsumexp(logits, -1) - on_path, torch.zeros_like(on_path))
    return nll.sum() / valid.sum().clamp(min=1)


def _toward(reach: torch.Tensor, objects: torch.Tensor) -> torch.Tensor:
    """The reach head's logits [T, B, A] toward ``objects`` int64 [T, B] from its logits [T, B, X, A] (an
    object of -1 reads object 0: the callers mask those steps out)."""
    index = objects.clamp(0, reach.shape[-2] - 1)[..., None, None].expand(*objects.shape, 1, reach.shape[-1])
    return reach.gather(-2, index)[..., 0, :]


def reach_losses(reach: torch.Tensor, actions: torch.Tensor, ended_on: torch.Tensor, mask=None, weight=None) -> dict:
    """The reach head's cross-entropy: at every step of an episode that ended on an object, the move the
    agent took, given that object as the target (hindsight: each walk relabelled by where it ended).

    Args:
        reach: the head's logits [T, B, X, A].
        actions: int64 [T, B], the moves taken.
        ended_on: int64 [T, B], the object the step's episode ended on (-1: none, no loss).
        mask: bool [T, B], the steps inside the trials (None: all).
        weight: float [T, B], each step's weight (``--ppo.reach-discount``: ``algos.labels.reach_weights``);
            None: every labelled step alike.

    Returns ``reach_loss`` (the labelled steps' mean, weighted by ``weight`` where given) and ``reach_acc``
    (how often the head's top move is the one taken, unweighted), 0 where no step is labelled."""
    keep = ended_on >= 0 if mask is None else (ended_on >= 0) & mask
    picked = _toward(reach.float(), ended_on)[keep]  # [n, A]
    n = max(int(picked.shape[0]), 1)
    if weight is None:
        loss = F.cross_entropy(picked, actions[keep], reduction="sum") / n
    else:
        w = weight[keep].float()
        loss = (F.cross_entropy(picked, actions[keep], reduction="none") * w).sum() / w.sum().clamp(min=1e-8)
    return {"reach_loss": loss, "reach_acc": (picked.argmax(-1) == actions[keep]).float().sum() / n}


def reach_steps_loss(steps: torch.Tensor, ended_on: torch.Tensor, left: torch.Tensor, mask=None) -> torch.Tensor:
    """The steps head's squared error: at every step of an episode that ended on an object j, its prediction
    toward j against log(1 + the steps the walk still took), mean over those steps (0 where none).

    Args:
        steps: the head's outputs [T, B, X].
        ended_on: int64 [T, B], the object the step's episode ended on (-1: none, no loss).
        left: int64 [T, B], the steps after this one until its episode ended (``TrialBatch.steps_to_end``).
        mask: bool [T, B], the steps inside the trials (None: all)."""
    keep = (ended_on >= 0) & (left >= 0)
    if mask is not None:
        keep &= mask
    index = ended_on.clamp(min=0)[..., None]
    pred = steps.float().gather(-1, index)[..., 0][keep]
    return F.mse_loss(pred, torch.log1p(left[keep].float()), reduction="sum") / keep.sum().clamp(min=1)


def reach_distil_loss(
    logits: torch.Tensor,
    reach: torch.Tensor,
    allowed: torch.Tensor,
    temperature: float = 1.0,
    choice: str = "follow",
    steps: torch.Tensor | None = None,
) -> torch.Tensor:
    """KL(the reach head's walk || policy), mean over the steps where some object is allowed, the head held
    fixed. The walk, where several objects are allowed (``choice``, ``--ppo.reach-choice``): ``follow``, the
    head toward the allowed object j whose walk the policy already follows most (the largest sum_a pi(a)
    p_j(a)); ``mix``, the mean of the head's distributions toward all of them (a walk to some object not
    shown to fail, none to a trap that was); ``near``, the head toward the allowed object the steps head
    puts nearest (``steps`` [T, B, X], :func:`reach_steps_loss`; the scripted oracle's rule). Where one
    object is allowed all three are the head toward it.

    Args:
        logits: the policy's logits [T, B, A].
        reach: the reach head's logits [T, B, X, A].
        allowed: bool [T, B, X], the objects the step may walk to (:func:`failmem.algos.labels.reach_labels`:
            those the trial's record has not shown to fail).
        temperature: ``--ppo.reach-temperature``, in (0, 1]: the head's logits divided by it.
        choice: ``follow``, ``mix`` or ``near``.
        steps: the steps head's outputs [T, B, X] (``near`` only)."""
    some = allowed.any(-1)
    if choice == "mix":
        probs = torch.softmax(reach.detach().float() / temperature, -1) * allowed[..., None]  # [T, B, X, A]
        walk = probs.sum(-2) / allowed.sum(-1, keepdim=True).clamp(min=1)
        return distil_loss(logits, walk.clamp(min=1e-12).log(), some)
    with torch.no_grad():
        if choice == "near":
            target = steps.float().masked_fill(~allowed, float("inf")).argmin(-1)
        else:
            follow = (torch.softmax(logits.float(), -1)[..., None, :] * torch.softmax(reach.float(), -1)).sum(-1)
            target = follow.masked_fill(~allowed, -1.0).argmax(-1)
        target = torch.where(some, target, -1)  # [T, B]
    return distil_loss(logits, _toward(reach, target) / temperature, target >= 0)


def uses_heads(ppo) -> bool:
    """Whether a PPOConfig trains any auxiliary head (the forward pass then returns their logits)."""
    return ppo.goal_coef > 0 or ppo.hit_coef > 0 or ppo.path_coef > 0 or ppo.reach_coef > 0 or ppo.shown_coef > 0


def add_recovery_losses(
    ppo, loss: torch.Tensor, logits, heads: dict, goal, memory: list, path_moves, mask=None, reach=None, shown=None
) -> tuple[torch.Tensor, dict]:
    """``loss`` plus the recipe's part of it: the heads' losses and the distillations, each weighted by its
    coefficient in ``ppo`` (a PPOConfig: ``goal_coef``, ``hit_coef``, ``path_coef``, ``distil_coef``,
    ``reach_coef``, ``reach_distil_coef``); and each part's statistics, detached. ``reach``: (actions
    [T, B], the object each step's episode ended on [T, B], the objects each step's distillation may walk
    to [T, B, X], each step's weight [T, B] or None, the steps each step's episode still took [T, B] or None
    (the steps head's label, where it is built)) for the reach head; ``shown`` [T, B, X] for the shown head."""
    heads_not_reach = {k: v for k, v in heads.items() if not k.startswith("reach")}
    extra = aux_losses(heads_not_reach, goal, memory, path_moves, mask, shown)
    if ppo.distil_coef > 0:
        if ppo.distil_from == "label":
            extra["distil_loss"] = label_distil_loss(logits, path_moves)
        else:
            extra["distil_loss"] = distil_loss(logits, heads["path"], path_moves.any(-1))
    if ppo.reach_coef > 0:
        actions, ended_on, allowed, weight, left = reach
        extra |= reach_losses(heads["reach"], actions, ended_on, mask, weight)
        if "reach_steps" in heads:
            extra["reach_steps_loss"] = reach_steps_loss(heads["reach_steps"], ended_on, left, mask)
        if ppo.reach_distil_coef > 0:
            extra["reach_distil_loss"] = reach_distil_loss(
                logits, heads["reach"], allowed, ppo.reach_temperature, ppo.reach_choice, heads.get("reach_steps")
            )
    for name, coef in (
        ("goal", ppo.goal_coef),
        ("shown", ppo.shown_coef),
        ("hit", ppo.hit_coef),
        ("path", ppo.path_coef),
        ("distil", ppo.distil_coef),
        ("reach", ppo.reach_coef),
        ("reach_steps", ppo.reach_coef),
        ("reach_distil", ppo.reach_distil_coef),
    ):
        loss = loss + coef * extra.get(f"{name}_loss", 0.0)
    return loss, {k: v.detach() for k, v in extra.items()}
