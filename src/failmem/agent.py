"""The interface between an agent and the loops that run it (the trial engine and the evaluation).

An agent acts for B slots at once. ``start`` begins a fresh context for every slot; ``restart`` begins a
new episode in some slots, with a fresh snapshot of their memory banks and with the context either kept
(SNAIL in the paper's evaluation: it sees every earlier episode) or wiped (the Memory agent: information
carries only through the bank). ``act`` sees, for every slot, the current observation, the previous action
and reward (``NO_ACTION`` and 0 at the start of a context) and whether this observation starts an episode;
``observe`` then gets the reward of the actions (the evaluation calls it; the trial engine records rewards
itself).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from failmem.memory.bank import MemoryRead

#: The previous action fed to an agent at the start of a context (the step features one-hot it as an extra
#: index past the last real action).
NO_ACTION = -1


class Agent(Protocol):
    def start(self, task_ids: np.ndarray, memory: list[MemoryRead]) -> None:
        """Begin a new context in every slot. task_ids int [B]; one snapshot per bank the agent reads."""
        ...

    def restart(self, mask: np.ndarray, memory: list[MemoryRead], keep_context: bool) -> None:
        """A new episode starts in the slots where mask (bool [B]); memory holds those slots only."""
        ...

    def act(
        self,
        obs: np.ndarray,
        prev_action: np.ndarray,
        prev_reward: np.ndarray,
        episode_start: np.ndarray,
        info: dict,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Actions int [B] for obs uint8 [B, H, W, C], and per-slot extras to record (log-probs, values)."""
        ...

    # Optional: ``retire(mask)``, where the agent has it: the slots where mask (bool [B]) have ended their
    # trial (trials of K episodes) and need no more actions; ``act`` may return anything for them.

    def observe(self, reward: np.ndarray, done: np.ndarray) -> None:
        """The reward float [B] that the last actions earned and whether they ended the episode (bool [B]).
        Called by the evaluation after every step; most agents ignore it (the PPO-finetune ones learn)."""
        ...
