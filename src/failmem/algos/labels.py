"""The labels of the recovery recipe's heads, from a rollout's record: the path head's (the env's teacher,
:class:`failmem.envs.base.Teacher`) and the checks that an env and an agent can give the heads theirs. The
goal head's label is the env's or, in hindsight, :meth:`failmem.trials.TrialBatch.found_goal`."""

from __future__ import annotations

import numpy as np

from failmem.envs.base import TEACHER_METHOD, candidates
from failmem.errors import ConfigError

#: The labels of the path head (``--ppo.path-target``): the way to the task's goal (privileged: the teacher
#: shown the goal), or the scripted oracle's move given what the agent was shown. Both come from the env's
#: teacher, its method :data:`failmem.envs.base.TEACHER_METHOD` (:class:`failmem.envs.base.Teacher`).
PATH_TARGETS = ("goal", "untried")

#: What the distillation imitates (``--ppo.distil-from``): the path head's distribution, or the path label itself
#: (DAgger; :func:`failmem.algos.losses.label_distil_loss`).
DISTIL_FROM = ("head", "label")

#: The goal head's labels (``--ppo.goal-label``): the env's (the task's goal: hidden state) or in hindsight
#: (the object the trial's success ended on: :meth:`failmem.trials.TrialBatch.found_goal`).
GOAL_LABELS = ("env", "hindsight")

#: Where the reach head is distilled (``--ppo.reach-target``): every step whose record leaves one object not
#: shown to fail, only those where the traps shown leave it before the goal is found, or every step that
#: leaves any (toward the one of them the policy leans to most: :func:`failmem.algos.losses.reach_distil_loss`).
REACH_TARGETS = ("left", "eliminated", "untried")

#: How the reach distillation chooses among several objects allowed (``--ppo.reach-choice``): the one whose walk
#: the policy follows most, the mean of the walks to all of them, or the nearest by the steps head
#: (:func:`failmem.algos.losses.reach_distil_loss`).
REACH_CHOICES = ("follow", "mix", "near")


def check_heads(ppo, spec, env, agent: str, env_name: str) -> None:
    """ConfigError naming the option whose head ``env`` or the agent ``spec`` cannot label."""
    if (ppo.goal_coef > 0 or ppo.hit_coef > 0 or ppo.shown_coef > 0) and not env.num_objects:
        raise ConfigError(
            f"--ppo.goal-coef, --ppo.hit-coef and --ppo.shown-coef need an env that names the objects an episode "
            f"can end on (num_objects); {env_name} does not"
        )
    if ppo.hit_coef > 0 and not spec.has_reader:
        raise ConfigError(
            f"--ppo.hit-coef reads the memory reader's trajectory vectors; --agent {agent} has none "
            "(use memory, memory-sf or memory-sf-mix)"
        )
    if ppo.reach_coef > 0 and not env.num_objects:
        raise ConfigError(
            f"--ppo.reach-coef relabels each episode by the object it ended on and needs an env that names them "
            f"(num_objects, info 'hit'); {env_name} does not"
        )
    if ppo.path_coef > 0 and not callable(getattr(env, TEACHER_METHOD, None)):
        raise ConfigError(
            f"--ppo.path-coef needs an env that offers a teacher ({TEACHER_METHOD}: the built-in envs do, a user's env "
            f"through GymTaskAdapter(..., teacher=fn)); --env {env_name} does not (use --recipe paper)"
        )


def reach_labels(batch, num_objects: int, own_record: bool, target: str = "left") -> tuple[np.ndarray, np.ndarray]:
    """The reach head's labels of a rollout, from the record alone (no teacher, no hidden goal): the object
    each step's episode ended on, int64 [T, B] (-1: none; :meth:`failmem.trials.TrialBatch.ended_on`), and
    the objects the distillation may walk to, bool [T, B, X] (``target``, :data:`REACH_TARGETS`): with
    ``untried`` every object what the agent was shown leaves not shown to fail (the goal alone once it was
    found); with ``left`` only where that is one object (all False elsewhere); with ``eliminated`` also not
    where what was shown includes the goal. What was shown is its bank snapshots and, with ``own_record`` (a
    context that spans the trial), the trial's earlier episodes, the goal told from a trap by the trial's own
    success (:meth:`failmem.trials.TrialBatch.found_goal`). All False on the padding after a trial's end."""
    if target not in REACH_TARGETS:
        raise ValueError(f"target must be one of {REACH_TARGETS} (got {target!r})")
    known = batch.shown_outcomes(num_objects, own_record=own_record, goal=batch.found_goal())  # [T, B, X]
    allowed = candidates(known)
    if target != "untried":
        keep = allowed.sum(-1) == 1
        if target == "eliminated":
            keep &= ~(known == 2).any(-1)
        allowed &= keep[..., None]
    if batch.valid is not None:
        allowed &= batch.valid[..., None]
    return batch.ended_on(), allowed


def reach_weights(steps_to_end: np.ndarray, discount: float, ended_on: np.ndarray) -> np.ndarray:
    """float32 [T, B]: each step's weight in the reach head's loss, ``discount`` ** (the steps its episode
    still took to end on its object): of two walks from one state to the same object the shorter counts
    more (hindsight with discounted relabelling, as WGCSL weights goal-conditioned imitation), so the head
    learns the quicker of the agent's own walks rather than their average. 0 where the step has no label
    (``ended_on``, the first array of :func:`reach_labels`, is -1: its episode ended on no object or was
    cut, so every labelled step's episode ended inside the rollout). ``steps_to_end``: int [T, B],
    :meth:`failmem.trials.TrialBatch.steps_to_end` (the trainer computes it once for this and the steps
    head)."""
    left = np.maximum(steps_to_end, 0)
    return np.where(ended_on >= 0, np.power(np.float32(discount), left), np.float32(0)).astype(np.float32)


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
