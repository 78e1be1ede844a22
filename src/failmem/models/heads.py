"""The recovery recipe's auxiliary heads on the policy's trunk (training only; the policy and value never
read them): which object is the goal, which object each stored episode ended on, and the teacher's move.
Their labels are :mod:`failmem.algos.labels`, their losses :mod:`failmem.algos.losses`, the rules that turn
them on :mod:`failmem.recovery`."""

from __future__ import annotations

import torch
from torch import nn

#: What the reach head reads (``--model.reach-input``): the trunk, or the current frame's CNN features.
REACH_INPUTS = ("trunk", "frame")
#: The shown head's classes per object: nothing shown, shown as a failure (a trap), shown as the goal (the
#: codes of :meth:`failmem.trials.TrialBatch.shown_outcomes`).
SHOWN_CLASSES = 3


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
        reach_classes: X > 0 builds the reach head: logits [T, B, X, A] of the move toward each object, taught
            by the agent's own episodes, each relabelled by the object it ended on (no teacher).
        reach_input: what the reach head reads (:data:`REACH_INPUTS`): ``trunk``, the trunk h (one linear
            layer); ``frame``, the current frame's CNN features only (width ``frame_dim``; an MLP of width
            ``hidden``), a walk toward object j from what the step shows, as GCSL's pi(a | s, g).
        reach_steps: builds beside the reach head, on the same input, the steps head: logits [T, B, X] of
            log(1 + the steps the agent's walk from here to object j took), taught by the same relabelled
            episodes (``--ppo.reach-choice near``: which object not shown to fail is nearest).
        shown_classes: X > 0 builds the shown head: logits [T, B, X, 3] of what the agent was shown about each
            object (nothing, a failure on it, a success on it; :data:`SHOWN_CLASSES`), from the trunk h.
    """

    def __init__(
        self,
        hidden: int,
        embed: int,
        num_actions: int,
        goal_classes=0,
        hit_classes=0,
        path_head=False,
        reach_classes=0,
        reach_input: str = "trunk",
        frame_dim: int = 0,
        reach_steps: bool = False,
        shown_classes: int = 0,
    ):
        super().__init__()
        self.goal = nn.Linear(hidden, goal_classes) if goal_classes else None
        self.shown = nn.Linear(hidden, shown_classes * SHOWN_CLASSES) if shown_classes else None
        self.hit = nn.Linear(embed, hit_classes) if hit_classes else None
        self.path = nn.Linear(hidden, num_actions) if path_head else None
        if reach_input not in REACH_INPUTS:
            raise ValueError(f"reach_input must be one of {REACH_INPUTS} (got {reach_input!r})")
        width = hidden if reach_input == "trunk" else frame_dim  # what the reach head and its steps head read
        self.reach = None
        if reach_classes and reach_input == "trunk":
            self.reach = nn.Linear(width, reach_classes * num_actions)
        elif reach_classes:
            self.reach = nn.Sequential(
                nn.Linear(width, hidden), nn.ReLU(), nn.Linear(hidden, reach_classes * num_actions)
            )
        self.reach_steps = None
        if reach_classes and reach_steps:
            self.reach_steps = nn.Sequential(nn.Linear(width, hidden), nn.ReLU(), nn.Linear(hidden, reach_classes))
        self.reach_classes, self.num_actions, self.reach_input = reach_classes, num_actions, reach_input

    def forward(self, h: torch.Tensor, trajs: list[torch.Tensor], frame: torch.Tensor | None = None) -> dict:
        """``goal`` [T, B, X], ``hit`` (one [N, B, X + 1] per bank read), ``path`` [T, B, A], ``reach``
        [T, B, X, A], ``reach_steps`` [T, B, X] and ``shown`` [T, B, X, 3], where built,
        from the trunk h [T, B, hidden], the banks' trajectory vectors, each [N, B, E], and (the reach head
        on ``frame``) the steps' CNN features [T, B, frame_dim]."""
        out = {}
        if self.goal is not None:
            out["goal"] = self.goal(h)
        if self.hit is not None:
            out["hit"] = [self.hit(v) for v in trajs]
        if self.path is not None:
            out["path"] = self.path(h)
        if self.shown is not None:
            out["shown"] = self.shown(h).unflatten(-1, (-1, SHOWN_CLASSES))
        if self.reach is not None:
            x = h if self.reach_input == "trunk" else frame
            out["reach"] = self.reach(x).unflatten(-1, (self.reach_classes, self.num_actions))
            if self.reach_steps is not None:
                out["reach_steps"] = self.reach_steps(x)
        return out


#: Parameter names of checkpoints written before the heads were one module.
RENAMED_HEADS = {"goal_head.": "recovery.goal.", "hit_head.": "recovery.hit.", "path_head.": "recovery.path."}
