"""The task protocol: what the trial engine, the memory bank and the evaluation need from an environment.

A *task* is one sampled MDP, named by an integer id. Every implementation holds two disjoint sets of ids:
``train_tasks`` and ``test_tasks``. An implementation is *batched*: ``num_envs`` copies step together, each
on its own task, and every array it returns has the batch as its first axis.

Episodes restart on the same task by themselves (same-step autoreset): when ``step`` reports that an
episode ended in slot ``b``, the observation it returns for ``b`` is already the first observation of the
next episode of that slot's task. A trial is therefore nothing more than ``T`` calls to ``step`` after one
``reset``.

The memory bank stores a compact ``state`` per step, not the observation, and renders observations back
with ``render_states`` when it is read. An environment whose observation is its only state (any gymnasium
env behind :class:`failmem.envs.adapter.GymTaskAdapter`) uses the observation itself as the state. One
whose ``draws_frames`` attribute is True (an adapter given ``render``: the 3D room, the arm) draws a frame
at a cost: the banks then also keep the frames of their stored steps (``--memory.frames-mb``).

An env may also be a :class:`Teacher`: it labels any stored state with the scripted oracle's move given
what the agent was shown (``untried_moves``). That label is what the recovery training (``--recipe
recovery``, :mod:`failmem.recovery`) distils into the policy; an env without one trains by the paper's rule.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from gymnasium import spaces

#: Keys of the ``info`` dict that every :class:`TaskEnv` returns from ``step`` (arrays of length num_envs).
INFO_IS_SUCCESS = "is_success"  # bool: this transition ended the episode with a success
INFO_HIT = "hit"  # int: index of the object touched by this transition, -1 if none
INFO_STATE = "state"  # compact state of the *returned* observation (what the bank stores)


@runtime_checkable
class TaskEnv(Protocol):
    """A batch of ``num_envs`` environments, each running episodes of one task.

    Attributes:
        num_envs: batch size B.
        single_observation_space: ``Box`` of uint8 images, shape (H, W, C).
        single_action_space: ``Discrete``.
        state_space: ``Box`` of one step's compact state (what the memory bank stores).
        train_tasks: int64 ids of the training tasks.
        test_tasks: int64 ids of the held-out tasks, disjoint from ``train_tasks``.
        val_tasks: optional, int64 ids of the validation tasks, disjoint from both: the evaluations during
            training and every choice between variants read them, the test split is read once per finished
            run (:func:`val_tasks_of`; an env without them is evaluated during training on ``test_tasks``).
        num_objects: how many objects an episode can end on (for the error modes), or None if the env
            reports no hit label.
        max_episode_steps: an episode is truncated (a timeout, which counts as a failure) after this many
            steps.
    """

    num_envs: int
    single_observation_space: spaces.Box
    single_action_space: spaces.Discrete
    state_space: spaces.Box
    train_tasks: np.ndarray
    test_tasks: np.ndarray
    num_objects: int | None
    max_episode_steps: int

    def reset(self, task_ids: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
        """Put slot b on task ``task_ids[b]`` and start its first episode, for every b where ``mask``.

        Args:
            task_ids: int [B].
            mask: bool [B], or None for every slot.

        Returns:
            obs uint8 [B, H, W, C] (slots outside the mask unchanged) and info with ``state`` [B, ...].
        """
        ...

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Advance every slot by one step.

        Args:
            actions: int [B].

        Returns:
            obs uint8 [B, H, W, C] (the next episode's first observation where an episode ended),
            reward float32 [B], terminated bool [B] (success or failure), truncated bool [B] (timeout),
            info with at least ``is_success`` bool [B], ``hit`` int [B] and ``state`` [B, ...].
            Arrays may be buffers the env overwrites on the next call: copy what you keep.
        """
        ...

    def render_states(self, task_ids: np.ndarray, states: np.ndarray) -> np.ndarray:
        """Observations of stored states.

        Args:
            task_ids: int [M].
            states: [M, *state_shape].

        Returns:
            uint8 [M, H, W, C].
        """
        ...


@runtime_checkable
class Teacher(Protocol):
    """The optional part of the task protocol that the recovery training needs: the scripted oracle's move.

    The built-in envs implement it from the geometry their scripted oracles use; a user's gymnasium env
    offers one through ``GymTaskAdapter(..., teacher=fn)``. The label must be a function of the state and
    of what the agent was shown (``known``), never of the hidden goal alone: then imitating it teaches
    the policy to recover, not to read the answer.
    """

    def untried_moves(self, task_ids: np.ndarray, states: np.ndarray, known: np.ndarray) -> np.ndarray:
        """The oracle's moves from stored states, given what was shown about each object.

        Args:
            task_ids: int [B].
            states: [..., B, *state_shape], compact states (``info["state"]``; e.g. a trial's [T, B, ...]).
            known: int8 [..., B, X] per step and object: 0 not shown, 1 shown to be a trap, 2 shown to be the
                goal (:meth:`failmem.trials.TrialBatch.shown_outcomes`).

        Returns:
            bool [..., B, A]: the moves that head for the nearest object that may still be the goal (the
            goal where it was shown; every move that does so where several tie); all False where the step has
            no label (then it is left out of the loss).
        """
        ...


def colour_mask(img: np.ndarray, channel: int) -> np.ndarray:
    """bool [H, W]: the pixels of int [H, W, 3] where ``channel`` (0 red, 1 green, 2 blue) is bright and
    dominates the other two: object ``channel`` of the 3D room (its boxes) and of the arm (its balls), lit or
    shaded. What the view benchmarks and tests count."""
    img = np.asarray(img, np.int64)
    own = img[..., channel]
    return (own > 90) & (np.delete(img, channel, -1).max(-1) < 0.5 * own)


def candidates(known: np.ndarray) -> np.ndarray:
    """The objects that may still be the goal given what was shown (``known``, int8 [..., X]: 0 not shown,
    1 a trap, 2 the goal): bool [..., X], the goal where it was shown, else every object not shown a trap."""
    known = np.asarray(known)
    return np.where((known == 2).any(-1, keepdims=True), known == 2, known != 1)


class LayoutTeacher:
    """A :class:`Teacher` built from a task's object layout and a vectorised move rule: the scripted
    oracle's move towards the nearest object that may still be the goal (:func:`candidates`).

    The 3D room and the arm are teachers of this kind. Picklable where its two functions are (module-level
    functions or ``functools.partial`` of them), so that a subprocess env can hand it to the trainer.

    Args:
        objects_of: task id -> float [X, D], where the task's objects are (cached per task id).
        moves: (objects [..., X, D], states [..., S], candidate bool [..., X]) -> int64 [...], the oracle's
            action (states are vectors: ``state_shape`` is (S,)).
        num_actions: A.
    """

    def __init__(self, objects_of: Callable[[int], np.ndarray], moves: Callable, num_actions: int):
        self.objects_of, self.moves, self.num_actions = objects_of, moves, num_actions
        self._objects: dict[int, np.ndarray] = {}

    def objects(self, task_ids: np.ndarray) -> np.ndarray:
        """float [B, X, D], the objects of each task."""
        for t in task_ids:
            if int(t) not in self._objects:
                self._objects[int(t)] = np.asarray(self.objects_of(int(t)))
        return np.stack([self._objects[int(t)] for t in task_ids])

    def __call__(self, task_ids: np.ndarray, states: np.ndarray, known: np.ndarray) -> np.ndarray:
        """bool [..., B, A] from task_ids [B], states [..., B, S] and known [..., B, X]: the
        :meth:`Teacher.untried_moves` label (one move per step: the oracle's rule picks one)."""
        objects = self.objects(np.asarray(task_ids))  # [B, X, D]
        states, known = np.asarray(states), np.asarray(known)
        lead = np.broadcast_shapes(states.shape[:-1], known.shape[:-1])  # (..., B)
        objects = np.broadcast_to(objects, (*lead, *objects.shape[-2:]))
        cand = np.broadcast_to(candidates(known), objects.shape[:-1])
        action = self.moves(objects, states, cand)
        return (np.arange(self.num_actions) == action[..., None]) & cand.any(-1)[..., None]


#: The method by which an env offers its teacher (:class:`Teacher`).
TEACHER_METHOD = "untried_moves"


def has_teacher(env: Any) -> bool:
    """Whether a TaskEnv offers the recovery training's teacher (:class:`Teacher`)."""
    return callable(getattr(env, TEACHER_METHOD, None))


def task_splits(num_train: int, num_test: int, num_val: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The built-in envs' task ids (int64): ``0 .. num_train-1`` train, the next ``num_test`` held out (test),
    then ``num_val`` for validation. The validation ids come last, so that adding them changes no train or
    test id (every earlier run and result keeps its tasks)."""
    a, b = num_train, num_train + num_test
    return (np.arange(a, dtype=np.int64), np.arange(a, b, dtype=np.int64), np.arange(b, b + num_val, dtype=np.int64))


def val_tasks_of(env: Any) -> np.ndarray:
    """An env's validation task ids (``val_tasks``, an optional member of :class:`TaskEnv`), empty if none."""
    return np.asarray(getattr(env, "val_tasks", np.zeros(0, np.int64)), np.int64)


def check_task_env(env: Any) -> None:
    """Raise a ``TypeError`` naming what is missing if ``env`` does not implement :class:`TaskEnv`."""
    missing = [
        name
        for name in (
            "num_envs",
            "single_observation_space",
            "single_action_space",
            "state_space",
            "train_tasks",
            "test_tasks",
            "num_objects",
            "max_episode_steps",
            "reset",
            "step",
            "render_states",
        )
        if not hasattr(env, name)
    ]
    if missing:
        raise TypeError(f"{type(env).__name__} does not implement the TaskEnv protocol: missing {missing}")
    if not isinstance(env.single_action_space, spaces.Discrete):
        raise TypeError(f"{type(env).__name__}: the action space must be Discrete")
    if np.intersect1d(env.train_tasks, env.test_tasks).size:
        raise ValueError(f"{type(env).__name__}: train and test task ids overlap")
    val = val_tasks_of(env)
    if np.intersect1d(val, env.train_tasks).size or np.intersect1d(val, env.test_tasks).size:
        raise ValueError(f"{type(env).__name__}: the validation task ids overlap the train or test ids")


@dataclass(frozen=True)
class EnvSpec:
    """A built-in env as the core sees it: everything failmem needs to train, test and report on it, kept
    in the env's own module (its ``SPEC``) and listed by one line of :mod:`failmem.envs.registry`. The core
    config names no env: ``TrainConfig`` gets a ``--NAME.*`` block of ``settings`` for every spec listed.

    ``presets`` are the env's sizes under each preset (``cpu``, ``paper``, ``smoke``), as the fields they
    set, dotted: a key under ``NAME.`` sets the env's own settings (over the class's defaults); any other
    (``ppo.num_trials``, ``model.encoder``, ``eval.tasks``) sets the training config's field when the run
    trains on this env, after the preset's own values (:func:`failmem.config.preset`)."""

    name: str
    """``--env NAME``, and the name of its block of settings (``--NAME.field``)."""
    settings: type
    """Its settings, a dataclass with a ``validate()`` that raises ConfigError naming the option."""
    make: Callable[[Any, int], Any]
    """``make(settings, num_envs)`` -> a :class:`TaskEnv` stepping in this process."""
    subprocesses: bool = False
    """Whether ``--env-workers N`` steps it in N subprocesses (``make`` and the settings must pickle)."""
    presets: dict = field(default_factory=dict)
    """preset name -> {dotted field: value}: this env's sizes under that preset (see above)."""
    teacher: bool = False
    """Whether it offers a teacher (:class:`Teacher`), which the recovery recipe needs."""
    oracle: Callable[[Any, int], Any] | None = None
    """``oracle(settings, num_envs)`` -> the scripted oracle agent of ``failmem eval --agent oracle``."""
    recipe_exceptions: dict = field(default_factory=dict)
    """recipe -> {dotted field: value}: parts of a training rule this env leaves out, each with its reason
    where it is defined (the arm's distillation)."""

    def settings_at(self, preset: str):
        """The env's settings under ``preset``: the class's defaults with the preset's ``NAME.`` fields."""
        head = self.name + "."
        own = {k[len(head) :]: v for k, v in self.presets.get(preset, {}).items() if k.startswith(head)}
        return dataclasses.replace(self.settings(), **own)

    def training_fields(self, preset: str) -> dict:
        """The training config's fields (dotted) this env sets under ``preset``, its own settings aside."""
        return {k: v for k, v in self.presets.get(preset, {}).items() if not k.startswith(self.name + ".")}


#: The training sizes of an env of images of a textured scene (the 3D room, the arm), not a white-floored
#: grid, under the cpu preset (docs/presets.md): the DQN CNN (bf16 where the CPU computes it natively, AVX-512
#: BF16 or AMX: emulated on an AVX2 CPU it made the CNN's forward and backward 10.7x slower; IMPALA is 8x
#: dearer), 32 trials per rollout, entropy 0.01, evaluations on 100-task batches, every 0.5M steps.
PIXEL_CPU = {
    "ppo.num_trials": 32,
    "ppo.minibatch_trials": 8,
    "ppo.ent_coef": 0.01,
    "model.encoder": "nature",
    "model.cnn_dim": 256,
    "model.invert": False,
    "eval.batch": 100,
    "eval_every_steps": 500_000,
    "eval_during_tasks": 100,
}
#: ... under the paper preset (its settings; the scene is not inverted) and the smoke preset (tiny, for CI).
PIXEL_PAPER = {"model.invert": False}
PIXEL_SMOKE = {"model.invert": False, "eval.tasks": 8, "eval_during_tasks": 4}


def smoke_splits(name: str) -> dict:
    """The smoke preset's episodes and task splits of a Python-stepped env ``name``: tiny, for CI."""
    sizes = {"max_episode_steps": 20, "num_train_tasks": 16, "num_test_tasks": 8, "num_val_tasks": 8}
    return {f"{name}.{k}": v for k, v in sizes.items()}
