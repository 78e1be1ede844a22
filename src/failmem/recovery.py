"""The recovery training: what failmem adds to the paper's rule so that an agent learns to recover, in one place.

The paper trains the memory agent by PPO alone, on trials whose history core sees the whole trial and whose
bank is written at the trial's end (``--recipe paper``). On the 16x16 grid at CPU budgets that agent does
not learn to avoid a failure it has stored (docs/results/). The **recovery recipe** (``--recipe recovery``,
the default where the env offers a teacher) adds, each part measured against the paper's rule at the same
budget in docs/presets.md:

- *trained as tested*: the history core sees what the evaluation shows it (``--train-context test``: the
  current episode for the memory agents) and a failure enters the bank as its episode ends
  (``--memory.write episode``);
- three auxiliary heads on the policy's trunk (training only; the policy and value never read them):
  the **goal head** predicts which object is the task's goal (the only label computed from hidden state),
  the **hit head** predicts from each stored episode's trajectory vector which object it ended on, and the
  **path head** predicts the scripted oracle's move: a shortest move to the nearest object that what the
  agent was shown does not rule out (the env's teacher, :class:`failmem.envs.base.Teacher`: the gridworld,
  the 3D room and the arm have one, a user's env offers one through ``GymTaskAdapter(..., teacher=fn)``);
- the path head **distilled into the policy** (KL from the head, held fixed): imitation of the oracle on
  the agent's own states, through a teacher that sees only what the agent's inputs determine (not on the
  arm: :data:`ENV_EXCEPTIONS`);
- Adam's rate twice the paper's (5e-4).

This module holds the recipe (:data:`RULES`, :func:`apply_recipe`), the teacher's labels
(:func:`path_labels`), the heads (:class:`RecoveryHeads`) and their losses (:func:`add_recovery_losses`). The
training loop (:mod:`failmem.algos.train`) and the PPO update (:mod:`failmem.algos.ppo`) call it; the policy
(:mod:`failmem.models.policy`) holds the heads.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from failmem.errors import ConfigError

#: The training rules of ``--recipe``.
RECIPES = ("paper", "recovery", "label-free")

#: Each training rule as the config fields it sets (dotted: sub-config.field). ``paper`` is the paper's rule
#: (every option beyond it off); ``recovery`` is the recovery recipe.
RULES = {
    "paper": {
        "train_context": "agent",
        "memory.write": "trial",
        "ppo.goal_coef": 0.0,
        "ppo.goal_label": "env",
        "ppo.hit_coef": 0.0,
        "ppo.path_coef": 0.0,
        "ppo.path_target": "goal",
        "ppo.distil_coef": 0.0,
        "ppo.lr": 2.5e-4,
    },
    "recovery": {
        "train_context": "test",
        "memory.write": "episode",
        "ppo.goal_coef": 0.5,
        "ppo.goal_label": "env",
        "ppo.hit_coef": 0.5,
        "ppo.path_coef": 0.5,
        "ppo.path_target": "untried",
        "ppo.distil_coef": 0.5,
        "ppo.lr": 5e-4,
    },
    "label-free": {
        "train_context": "test",
        "memory.write": "episode",
        "ppo.goal_coef": 0.0,  # the hindsight goal head slowed SNAIL on 5-episode trials (docs/results/label-free.md)
        "ppo.goal_label": "hindsight",  # so that --ppo.goal-coef W here never reads the hidden goal
        "ppo.hit_coef": 0.5,
        "ppo.path_coef": 0.0,
        "ppo.path_target": "goal",
        "ppo.distil_coef": 0.0,
        "ppo.lr": 5e-4,
    },
}


#: Parts of the recovery recipe an env does not take, as RULES fields set to another value, each with the
#: measurement that says why (docs/results/pixel-recovery.md, "The arm"). The arm: distilled into its policy
#: from the start, the path head's first guesses (the marginal of the teacher's moves in the plane) became
#: the policy within 20k steps and the tip stopped going down: no ball touched in 0.25M steps. Without the
#: distillation the path head still shapes the trunk and PPO finds the balls (touching from 0.05M steps).
ENV_EXCEPTIONS = {"reacher": {"ppo.distil_coef": 0.0}}


def rule_fields(recipe: str, section: str) -> dict:
    """The fields of one sub-config (``ppo``, ``memory``) that ``recipe`` sets, by field name."""
    head = section + "."
    return {k[len(head) :]: v for k, v in RULES[recipe].items() if k.startswith(head)}


#: The labels of the path head (``--ppo.path-target``): the way to the task's goal (privileged: the teacher
#: shown the goal), or the scripted oracle's move given what the agent was shown. Both come from the env's
#: teacher, its method :data:`TEACHER_METHOD` (:class:`failmem.envs.base.Teacher`).
PATH_TARGETS = ("goal", "untried")

#: The goal head's labels (``--ppo.goal-label``): the env's (the task's goal: hidden state) or in hindsight
#: (the object the trial's success ended on: :meth:`failmem.trials.TrialBatch.found_goal`).
GOAL_LABELS = ("env", "hindsight")
TEACHER_METHOD = "untried_moves"

#: Built-in envs, each of which offers a teacher (any other env is asked: :func:`env_offers_teacher`).
TEACHER_ENVS = ("gridworld", "miniworld", "reacher")


#: The log line of a run on an env without a teacher (the paper's rule, not by choice).
NO_TEACHER = (
    "--env {env} offers no teacher (the scripted oracle's move, untried_moves), so it trains by the paper's rule; "
    "to offer one, pass GymTaskAdapter(..., teacher=fn) (docs/tasks.md)"
)


def env_offers_teacher(env_name: str) -> bool:
    """Whether the env ``env_name`` offers the path head's labels (the recovery recipe's teacher): the
    built-in envs do; any other env is built once, one copy, and asked (:func:`failmem.envs.base.has_teacher`)."""
    return env_name in TEACHER_ENVS or _built_env_has_teacher(env_name)


@functools.cache
def _built_env_has_teacher(env_name: str) -> bool:
    from failmem.envs.base import has_teacher as offers
    from failmem.envs.registry import EnvConfig, make_env, resolve_env

    try:
        if resolve_env(env_name) is None:
            return False
        env = make_env(EnvConfig(name=env_name), 1)
    except ConfigError:
        return False  # an env that cannot be loaded or built: config.validate names it
    try:
        return offers(env)
    finally:
        if hasattr(env, "close"):
            env.close()


def default_recipe(preset: str, env_name: str) -> str:
    """``recovery`` where the env offers a teacher, else ``paper``; the ``paper`` preset is the paper's
    setting throughout, its training rule included."""
    return "recovery" if preset != "paper" and env_offers_teacher(env_name) else "paper"


def check_recipe(recipe: str, env_name: str) -> None:
    """ConfigError unless ``recipe`` is one of RECIPES and the env can be trained by it."""
    from failmem.envs.registry import check_env_name

    if recipe not in RECIPES:
        raise ConfigError(f"--recipe must be one of {', '.join(RECIPES)} (got {recipe!r})")
    if recipe == "recovery":
        check_env_name(env_name)  # an env that cannot be loaded says so first
    if recipe == "recovery" and not env_offers_teacher(env_name):
        raise ConfigError(
            f"--recipe recovery needs an env that offers a teacher (the oracle's move: {TEACHER_METHOD}); "
            f"--env {env_name} does not (use --recipe paper; docs/tasks.md says how to offer one)"
        )


def apply_recipe(cfg, recipe: str, spec=None):
    """``cfg`` (a TrainConfig) trained by ``recipe``: every field of :data:`RULES` set to the recipe's value
    where the agent (``spec``, its :class:`failmem.algos.agents.AgentSpec`) takes it, else to the paper's.
    The hit head needs a memory reader (stored episodes to label) and writing the bank each episode only
    matters with one; an agent whose bank is the start of its context (snail-cat) keeps the paper's context
    and bank rule, which it requires (``config.validate``); an env in :data:`ENV_EXCEPTIONS` leaves out what
    it lists. ``spec`` None (an unknown agent name) takes everything (validate names it)."""
    check_recipe(recipe, cfg.env)
    reader = spec is None or spec.has_reader
    prefix = spec is not None and spec.memory_input == "concat"
    untaken = set() if reader else {"ppo.hit_coef", "memory.write"}
    if prefix:
        untaken |= {"train_context", "memory.write"}
    values = {k: RULES["paper" if k in untaken else recipe][k] for k in RULES[recipe]}
    if recipe == "recovery":
        values |= ENV_EXCEPTIONS.get(cfg.env, {})
    return with_fields(cfg, {"recipe": recipe, **values})


def field_of(cfg, key: str):
    """The field ``key`` of a config: ``total_steps``, or a sub-config's, dotted (``model.bf16``)."""
    for name in key.split("."):
        cfg = getattr(cfg, name)
    return cfg


def with_fields(cfg, values: dict):
    """A copy of the dataclass ``cfg`` with ``values`` set, by field name (``total_steps``) or, for a field of
    a sub-config, dotted (``model.bf16``): the one place that writes dotted fields (the recipe, resumption)."""
    top, sub = {}, {}
    for key, value in values.items():
        section, _, name = key.partition(".")
        if name:
            sub.setdefault(section, {})[name] = value
        else:
            top[key] = value
    for section, fields in sub.items():
        top[section] = with_fields(top.get(section, getattr(cfg, section)), fields)
    return dataclasses.replace(cfg, **top)


def recipe_of(ppo) -> str:
    """The recipe a config's fields amount to, for a config.json written before ``recipe`` existed: the
    path head is the recovery recipe's mark (every earlier run with it trained as tested, with the heads)."""
    return "recovery" if getattr(ppo, "path_coef", 0) > 0 else "paper"


# -- the teacher's labels -------------------------------------------------------------------------------
def check_heads(ppo, spec, env, agent: str, env_name: str) -> None:
    """ConfigError naming the option whose head ``env`` or the agent ``spec`` cannot label."""
    if (ppo.goal_coef > 0 or ppo.hit_coef > 0) and not env.num_objects:
        raise ConfigError(
            f"--ppo.goal-coef and --ppo.hit-coef need an env that names the objects an episode can end on "
            f"(num_objects); {env_name} does not"
        )
    if ppo.hit_coef > 0 and not spec.has_reader:
        raise ConfigError(
            f"--ppo.hit-coef reads the memory reader's trajectory vectors; --agent {agent} has none "
            "(use memory, memory-sf or memory-sf-mix)"
        )
    if ppo.path_coef > 0 and not callable(getattr(env, TEACHER_METHOD, None)):
        raise ConfigError(
            f"--ppo.path-coef needs an env that offers a teacher ({TEACHER_METHOD}: the built-in envs do, a user's env "
            f"through GymTaskAdapter(..., teacher=fn)); --env {env_name} does not (use --recipe paper)"
        )


def goal_shown(goal: np.ndarray, num_objects: int) -> np.ndarray:
    """``known`` int8 [B, X] (:meth:`failmem.envs.base.Teacher.untried_moves`) with each task's goal, int
    [B], shown: the teacher's label is then a shortest walk to the goal (privileged: ``--ppo.path-target
    goal``)."""
    return np.where(np.arange(num_objects) == np.asarray(goal)[:, None], 2, 0).astype(np.int8)


def path_labels(env, batch, path_target: str, own_record: bool) -> np.ndarray:
    """The path head's label of a rollout, bool [T, B, A]: the moves that start a shortest walk to the
    task's goal (``goal``), or to the nearest object not shown to be a trap (``untried``: what the agent was
    shown is its bank snapshots' stored episodes and, with ``own_record`` (a history that spans the trial),
    the trial's own earlier episodes: :meth:`failmem.trials.TrialBatch.shown_outcomes`)."""
    if path_target == "goal":  # the same teacher, shown the goal: the shortest walks to it
        return env.untried_moves(batch.task_ids, batch.states, goal_shown(batch.goal, env.num_objects))
    shown = batch.shown_outcomes(env.num_objects, own_record=own_record)
    return env.untried_moves(batch.task_ids, batch.states, shown)


# -- the heads ------------------------------------------------------------------------------------------
class RecoveryHeads(nn.Module):
    """The auxiliary heads (training only; the policy and value never read them).

    Args:
        hidden: width of the trunk h the goal and path heads read.
        embed: E, the width of the trajectory vectors v_tau the hit head reads.
        num_actions: A.
        goal_classes: X > 0 builds the goal head: logits [T, B, X] of which object is the task's goal.
        hit_classes: X + 1 > 0 builds the hit head: logits of which object each stored episode ended on
            (class X: none).
        path_head: builds the path head: logits [T, B, A] of the teacher's move.
    """

    def __init__(self, hidden: int, embed: int, num_actions: int, goal_classes=0, hit_classes=0, path_head=False):
        super().__init__()
        self.goal = nn.Linear(hidden, goal_classes) if goal_classes else None
        self.hit = nn.Linear(embed, hit_classes) if hit_classes else None
        self.path = nn.Linear(hidden, num_actions) if path_head else None

    def forward(self, h: torch.Tensor, trajs: list[torch.Tensor]) -> dict:
        """``goal`` [T, B, X], ``hit`` (one [N, B, X + 1] per bank read) and ``path`` [T, B, A], where built,
        from the trunk h [T, B, hidden] and the banks' trajectory vectors, each [N, B, E]."""
        out = {}
        if self.goal is not None:
            out["goal"] = self.goal(h)
        if self.hit is not None:
            out["hit"] = [self.hit(v) for v in trajs]
        if self.path is not None:
            out["path"] = self.path(h)
        return out


#: Parameter names of checkpoints written before the heads were one module.
RENAMED_HEADS = {"goal_head.": "recovery.goal.", "hit_head.": "recovery.hit.", "path_head.": "recovery.path."}


# -- the losses -----------------------------------------------------------------------------------------
def aux_losses(
    heads: dict, goal: torch.Tensor | None, memory: list, path_moves: torch.Tensor | None = None, mask=None
) -> dict:
    """The auxiliary cross-entropies and accuracies of the heads' logits (:meth:`RecoveryHeads.forward`).

    Args:
        heads: ``goal`` logits [T, B, X], ``hit``, one [N, B, X + 1] per bank read, and/or ``path`` [T, B, A].
        goal: int64 [B], each trial's goal object (-1: none, no loss on that trial's steps).
        memory: the snapshots (:class:`failmem.models.policy.MemoryTensors`) the heads read; ``hits`` [B, N]
            labels each slot (-1: none, class X).
        path_moves: bool [T, B, A], the teacher's moves (False everywhere on a step without a label).
        mask: bool [T, B], the steps inside the trials (None: all); the goal head's loss is over these.

    Returns ``goal_loss`` / ``goal_acc`` (mean over every step), ``hit_loss`` / ``hit_acc`` (mean over
    the stored episodes; 0 when no bank holds one) and ``path_loss`` / ``path_acc`` (-log of the head's
    probability of the set of the teacher's moves, and how often its top move is one of them, mean over the
    steps that have a label), for the heads that exist."""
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


def uses_heads(ppo) -> bool:
    """Whether a PPOConfig trains any auxiliary head (the forward pass then returns their logits)."""
    return ppo.goal_coef > 0 or ppo.hit_coef > 0 or ppo.path_coef > 0


def add_recovery_losses(
    ppo, loss: torch.Tensor, logits, heads: dict, goal, memory: list, path_moves, mask=None
) -> tuple[torch.Tensor, dict]:
    """``loss`` plus the recipe's part of it: the heads' losses and the distillation, each weighted by its
    coefficient in ``ppo`` (a PPOConfig: ``goal_coef``, ``hit_coef``, ``path_coef``, ``distil_coef``); and
    each part's statistics, detached."""
    extra = aux_losses(heads, goal, memory, path_moves, mask)
    if ppo.distil_coef > 0:
        extra["distil_loss"] = distil_loss(logits, heads["path"], path_moves.any(-1))
    for name, coef in (
        ("goal", ppo.goal_coef),
        ("hit", ppo.hit_coef),
        ("path", ppo.path_coef),
        ("distil", ppo.distil_coef),
    ):
        loss = loss + coef * extra.get(f"{name}_loss", 0.0)
    return loss, {k: v.detach() for k, v in extra.items()}
