"""The trial engine: B trials of T steps in parallel, each on one task, recorded time-major.

A trial is a fixed budget of T steps on one task; when an episode ends inside it, the environment restarts
the same task (same-step autoreset) and the trial goes on. The engine records what the agent saw and did;
what happens to the record (a PPO update, the memory bank) is the caller's business.

Episode outcomes: an episode that ends by the env is a SUCCESS, a TRAP (a failure that hit an object) or a
TIMEOUT (a failure by the env's time limit); the episode still running when the trial's budget runs out is
CUT, which is not a failure unless the caller says so.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from failmem.agent import NO_ACTION, Agent
from failmem.envs.base import INFO_HIT, INFO_IS_SUCCESS, INFO_STATE, TaskEnv
from failmem.memory.bank import MemoryBank, MemoryRead


class Outcome(IntEnum):
    """How an episode ended."""

    NONE = -1  # no episode ended at this step
    SUCCESS = 0
    TRAP = 1
    TIMEOUT = 2
    CUT = 3  # still running at the end of the trial


@dataclass
class TrialBatch:
    """The record of B trials of T steps; every array is time-major [T, B, ...].

    Step t holds the observation o_t the agent acted on, its compact state, the action a_t, the reward r_t
    it earned, whether o_t starts an episode, the index of o_t's episode within the trial, and, where the
    episode ended with that step, its outcome (CUT marks the last step of an episode the trial cut off).

    Attributes:
        task_ids: int64 [B].
        obs: uint8 [T, B, H, W, C].
        states: [T, B, *state_shape].
        actions: int64 [T, B].
        prev_actions: int64 [T, B] (NO_ACTION at t = 0).
        prev_rewards: float32 [T, B].
        rewards: float32 [T, B].
        episode_start: bool [T, B].
        episode_index: int16 [T, B].
        outcome: int8 [T, B] (an :class:`Outcome`).
        hit: int64 [T, B], object hit by the step, -1 if none.
        extras: what the agent returned per step, each [T, B, ...].
        goal: int64 [B], the object that is each task's goal, where the env reports it (info ``goal`` or
            ``priv_goal``); privileged, a training label only (``--ppo.goal-coef``). None otherwise.
        memory: the bank snapshots the agent started the trials with.
        memory_by_episode: when the banks were written at every episode's end (``run_trials`` with
            ``episode_banks``): entry k holds, per bank, the snapshots that the trials' k-th episodes started
            with (entry 0 is ``memory``; a trial's column of entry k means something only if it reached
            episode k). Empty when the snapshot was fixed for the whole trial.
        valid: bool [T, B], the steps inside each trial, where a trial ends after its K-th episode
            (``run_trials`` with ``max_episodes``): the steps after it are padding (no reward, no outcome).
            None: every step is inside (a trial of T steps).
    """

    task_ids: np.ndarray
    obs: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    prev_actions: np.ndarray
    prev_rewards: np.ndarray
    rewards: np.ndarray
    episode_start: np.ndarray
    episode_index: np.ndarray
    outcome: np.ndarray
    hit: np.ndarray
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    goal: np.ndarray | None = None
    memory: list[MemoryRead] = field(default_factory=list)
    memory_by_episode: list[list[MemoryRead]] = field(default_factory=list)
    valid: np.ndarray | None = None

    @property
    def num_steps(self) -> int:
        return self.actions.shape[0]

    @property
    def num_valid_steps(self) -> int:
        """The env steps inside the trials (all T x B, unless trials ended after K episodes)."""
        return int(self.valid.sum()) if self.valid is not None else self.num_steps * self.num_trials

    @property
    def num_trials(self) -> int:
        return self.actions.shape[1]

    def episodes(self):
        """Yield (trial b, first step, last step, outcome) for every episode, in order."""
        ends = np.argwhere(self.outcome.T != Outcome.NONE)  # [k, 2] (b, t), sorted by b then t
        first = np.zeros(self.num_trials, np.int64)
        for b, t in ends:
            yield int(b), int(first[b]), int(t), Outcome(int(self.outcome[t, b]))
            first[b] = t + 1

    def shown_outcomes(self, num_objects: int, own_record: bool, goal: np.ndarray | None = None) -> np.ndarray:
        """What the agent had been shown about each object at each step: int8 [T, B, X], 1 where a stored or
        earlier episode ended on the object as a trap, 2 where one ended on it as the goal, 0 elsewhere.

        The stored episodes are those of the bank snapshots the step's episode read (``memory_by_episode``,
        else ``memory``) and their ``hits``; with ``own_record`` (a context that spans the trial), also the
        trial's earlier episodes that ended on an object. Telling the goal from a trap reads ``goal`` (default:
        the env's, a privileged label for training only, ``--ppo.path-target untried``); given the record's
        own, :meth:`found_goal`, the same array comes from what was shown alone (an object shown by a success
        is the goal, by a failure a trap)."""
        goal = self.goal if goal is None else goal
        if goal is None:
            raise ValueError("shown_outcomes needs each trial's goal (the env reports no goal)")
        objects = np.arange(num_objects)
        shown = np.zeros((self.num_steps, self.num_trials, num_objects), bool)
        for k, reads in enumerate(self.memory_by_episode or [self.memory]):
            at = self.episode_index == k if self.memory_by_episode else np.ones(shown.shape[:2], bool)
            for read in reads:
                if read.hits is None:
                    continue
                stored = (np.where(read.slot_mask, read.hits, -1)[..., None] == objects).any(1)  # [B, X]
                shown |= at[..., None] & stored
        if own_record:
            ended = (self.outcome == Outcome.TRAP) | (self.outcome == Outcome.SUCCESS)
            hits = (self.hit[..., None] == objects) & ended[..., None]  # [T, B, X]
            shown |= np.cumsum(hits, 0) - hits > 0  # known from the step after the hit
        is_goal = objects == np.asarray(goal)[:, None]  # [B, X]
        return np.where(shown, np.where(is_goal, 2, 1), 0).astype(np.int8)

    def found_goal(self) -> np.ndarray:
        """int64 [B]: the object each trial's first successful episode ended on (its ``hit``), -1 where no
        episode of the trial succeeded on an object. The task's goal in hindsight, from what every env with a
        ``hit`` reports (success and the object hit), no hidden label: ``--ppo.goal-label hindsight``."""
        found = np.full(self.num_trials, -1, np.int64)
        won = (self.outcome == Outcome.SUCCESS) & (self.hit >= 0)  # [T, B]
        any_won = won.any(0)
        first = won.argmax(0)  # the first success's step where there is one
        cols = np.flatnonzero(any_won)
        found[cols] = self.hit[first[cols], cols]
        return found

    def ended_on(self) -> np.ndarray:
        """int64 [T, B]: the object each step's episode ended on (the hit of its last step, success or trap),
        -1 where it timed out, was cut by the trial's end, or on padding. Hindsight: every step of a walk
        that ended on object j is a step of a walk to j (the reach head's label)."""
        out = np.full(self.hit.shape, -1, np.int64)
        for b, first, last, outcome in self.episodes():
            if outcome in (Outcome.SUCCESS, Outcome.TRAP):
                out[first : last + 1, b] = self.hit[last, b]
        return out

    def steps_to_end(self) -> np.ndarray:
        """int64 [T, B]: how many steps after each step its episode ended (0 on an episode's last step), -1
        where the episode did not end inside the rollout (cut by the trial's end) and on padding."""
        out = np.full(self.hit.shape, -1, np.int64)
        for b, first, last, outcome in self.episodes():
            if outcome != Outcome.CUT:
                out[first : last + 1, b] = np.arange(last - first, -1, -1)
        return out

    def arrival_counts(self, frame_ids: np.ndarray) -> np.ndarray:
        """int64 [T, B]: for each step t, how many times the trial showed the frame that step led to
        (o_{t+1}) before it: among o_0 .. o_t of the same trial, every episode so far counted (a cross-episode
        count, reset at the trial's start). -1 where step t has no arrival of its own: it ends an episode
        (o_{t+1} is the next episode's reset), it is the rollout's last step, or o_{t+1} is padding.
        ``frame_ids``: int [T, B], equal where two steps showed the same frame (byte-equal frames:
        :func:`failmem.models.policy.unique_frames`); where frames repeat exactly (the gridworld's top view is
        the agent's cell) this is the visit count of the state, where they never repeat (a camera) every
        arrival counts 0."""
        t_max, b = self.actions.shape
        ids = np.asarray(frame_ids, np.int64)
        key = ids + (ids.max() + 1) * np.arange(b)[None]  # frames of different trials never match
        order = np.lexsort((np.arange(t_max)[:, None].repeat(b, 1).ravel(), key.ravel()))
        sorted_key = key.ravel()[order]
        group_start = np.r_[0, np.flatnonzero(np.diff(sorted_key)) + 1]
        run = np.repeat(group_start, np.diff(np.r_[group_start, sorted_key.size]))
        seen = np.empty(t_max * b, np.int64)
        seen[order] = np.arange(t_max * b) - run  # how many earlier steps of the trial showed o_t
        seen = seen.reshape(t_max, b)
        out = np.full((t_max, b), -1, np.int64)
        arrive = ~self.episode_start[1:]  # o_{t+1} continues o_t's episode
        if self.valid is not None:
            arrive &= self.valid[1:]
        out[:-1][arrive] = seen[1:][arrive]
        return out

    def avoidable_failures(self) -> np.ndarray:
        """bool [T, B]: the steps that end a failure the trial's own record shows was avoidable: a timeout,
        an episode ended on an object an earlier episode of the trial ended on as a trap, or any failure
        after the trial found the goal. From the env's success and ``hit`` alone (no hidden label); an
        optimal agent has none (it never times out where an object is in reach, never tries a trap twice and
        goes back to a found goal), so a penalty on them (``--ppo.avoidable-penalty``) leaves it optimal."""
        trap = self.outcome == Outcome.TRAP
        timeout = self.outcome == Outcome.TIMEOUT
        num_objects = int(self.hit.max()) + 1 if (self.hit >= 0).any() else 0
        if num_objects:
            hit_trap = (self.hit[..., None] == np.arange(num_objects)) & trap[..., None]  # [T, B, X]
            tried = np.cumsum(hit_trap, 0) - hit_trap > 0  # shown a trap by an earlier episode
            again = trap & np.take_along_axis(tried, np.maximum(self.hit, 0)[..., None], -1)[..., 0]
        else:
            again = np.zeros_like(trap)
        won = self.outcome == Outcome.SUCCESS
        found = np.cumsum(won, 0) - won > 0  # the trial found the goal at an earlier step
        return timeout | again | ((trap | timeout) & found)

    def success_rate(self) -> float:
        """Fraction of ended (not cut) episodes that succeeded."""
        ended = (self.outcome != Outcome.NONE) & (self.outcome != Outcome.CUT)
        return float((self.outcome[ended] == Outcome.SUCCESS).mean()) if ended.any() else 0.0

    def success_rate_all(self) -> float:
        """Fraction of all episodes that succeeded, counting the one cut by the trial's end as not."""
        ended = self.outcome != Outcome.NONE
        return float((self.outcome[ended] == Outcome.SUCCESS).mean()) if ended.any() else 0.0

    def trial_return(self) -> float:
        """Mean over trials of the trial's sum of rewards."""
        return float(self.rewards.sum(0).mean())


def outcome_of(terminated: np.ndarray, truncated: np.ndarray, success: np.ndarray) -> np.ndarray:
    """int8 [B] outcome of each slot's step from the env's flags."""
    out = np.full(terminated.shape, Outcome.NONE, np.int8)
    out[terminated] = Outcome.TRAP
    out[terminated & success] = Outcome.SUCCESS
    out[truncated & ~terminated] = Outcome.TIMEOUT
    return out


def task_goal(info: dict) -> np.ndarray | None:
    """int64 [B] goal object of each slot's task from a reset's info (``goal``, or ``priv_goal`` of an
    adapted env), or None where the env does not report it."""
    goal = info.get("goal", info.get("priv_goal"))
    return None if goal is None else np.array(goal, np.int64).reshape(-1)


def run_trials(
    env: TaskEnv,
    agent: Agent,
    task_ids: np.ndarray,
    num_steps: int,
    memory: list[MemoryRead],
    episode_banks: list[MemoryBank] | None = None,
    max_episodes: int = 0,
) -> TrialBatch:
    """Run one trial of ``num_steps`` steps in every slot of ``env``; slot b runs task ``task_ids[b]``.

    With ``max_episodes`` K > 0 a trial ends after its K-th episode (or after ``num_steps`` steps): the
    slot's later steps are padding (``valid`` False, no reward, no outcome), and the record stops at the step
    where the last trial ended; an agent with ``retire`` is told of each slot whose trial ended (it then
    computes for the others alone; not with ``episode_banks``). Trials shaped like the test (K episodes):
    for an agent whose test context spans them, or, with ``episode_banks`` (each trial's own, empty at its
    start, as at test), for an agent that reads a bank; the padding's episodes never enter a bank.

    The agent starts with the given bank snapshots (one per bank it reads) and keeps its context for the
    whole trial. With ``episode_banks`` (the banks those snapshots were read from), every episode that ends
    inside the trial is offered to them at once and the next episode starts with a fresh snapshot, as in
    the evaluation protocol; the snapshots are recorded in ``memory_by_episode``. Without, the snapshot is
    fixed for the trial and writing the banks is the caller's business (:func:`write_trials`).
    """
    b = env.num_envs
    task_ids = np.asarray(task_ids, np.int64)
    obs, info = env.reset(task_ids)
    agent.start(task_ids, memory)
    t_max = num_steps
    rec = TrialBatch(
        task_ids=task_ids.copy(),
        obs=np.empty((t_max, *obs.shape), obs.dtype),
        states=np.empty((t_max, b, *env.state_space.shape), env.state_space.dtype),
        actions=np.empty((t_max, b), np.int64),
        prev_actions=np.empty((t_max, b), np.int64),
        prev_rewards=np.empty((t_max, b), np.float32),
        rewards=np.empty((t_max, b), np.float32),
        episode_start=np.empty((t_max, b), bool),
        episode_index=np.empty((t_max, b), np.int16),
        outcome=np.empty((t_max, b), np.int8),
        hit=np.empty((t_max, b), np.int64),
        memory=memory,
        goal=task_goal(info),
    )
    prev_action = np.full(b, NO_ACTION, np.int64)
    prev_reward = np.zeros(b, np.float32)
    episode_start = np.ones(b, bool)
    episode_index = np.zeros(b, np.int16)
    episode_first = np.zeros(b, np.int64)  # first step of each slot's running episode
    if episode_banks is not None:
        rec.memory_by_episode = [list(memory)]
    inside = np.ones(b, bool)  # the slot's trial has not ended (trials of K episodes)
    if max_episodes:
        rec.valid = np.zeros((t_max, b), bool)
    for t in range(t_max):
        rec.obs[t] = obs
        rec.states[t] = info[INFO_STATE]
        actions, extras = agent.act(obs, prev_action, prev_reward, episode_start, info)
        for key, value in extras.items():
            if key not in rec.extras:
                rec.extras[key] = np.empty((t_max, *np.shape(value)), np.asarray(value).dtype)
            rec.extras[key][t] = value
        obs, reward, terminated, truncated, info = env.step(actions)
        rec.actions[t], rec.rewards[t] = actions, reward
        rec.prev_actions[t], rec.prev_rewards[t] = prev_action, prev_reward
        rec.episode_start[t], rec.episode_index[t] = episode_start, episode_index
        rec.outcome[t] = outcome_of(terminated, truncated, info[INFO_IS_SUCCESS])
        rec.hit[t] = info[INFO_HIT]
        episode_start = terminated | truncated
        episode_index = episode_index + episode_start
        prev_action, prev_reward = np.asarray(actions, np.int64), reward.astype(np.float32)
        ended_inside = episode_start & inside  # a finished trial's padding episodes enter no bank
        if episode_banks is not None and ended_inside.any():
            _write_and_reread(env, agent, rec, episode_banks, t, episode_first, ended_inside, episode_index, info)
        episode_first[episode_start] = t + 1
        if max_episodes:
            rec.valid[t] = inside
            rec.rewards[t, ~inside] = 0.0
            rec.outcome[t, ~inside] = Outcome.NONE
            rec.hit[t, ~inside] = -1
            ended = inside & (episode_index >= max_episodes)
            inside &= ~ended
            if not inside.any():  # every trial has ended: the record stops here
                _truncate(rec, t + 1)
                break
            if ended.any() and episode_banks is None and hasattr(agent, "retire"):  # the others alone
                agent.retire(~inside)
    last = rec.num_steps - 1
    running = (rec.outcome[last] == Outcome.NONE) & (rec.valid[last] if rec.valid is not None else True)
    rec.outcome[last, running] = Outcome.CUT
    return rec


#: The time-major arrays of a TrialBatch.
TIME_MAJOR = ("obs", "states", "actions", "prev_actions", "prev_rewards", "rewards", "episode_start", "episode_index")
TIME_MAJOR += ("outcome", "hit", "valid")


def _truncate(rec: TrialBatch, steps: int) -> None:
    """Keep the first ``steps`` steps of every time-major array of the record."""
    for name in TIME_MAJOR:
        setattr(rec, name, getattr(rec, name)[:steps])
    rec.extras = {k: v[:steps] for k, v in rec.extras.items()}


def _write_and_reread(env, agent, rec, banks, t, episode_first, ended, episode_index, info) -> None:
    """The episodes of the slots ``ended`` finished at step t: offer them to the banks and, unless the
    trial is over, start the next episodes with fresh snapshots (recorded in ``rec.memory_by_episode``)."""
    idx = np.flatnonzero(ended)
    for i in idx:
        steps = slice(episode_first[i], t + 1)
        for bank in banks:
            bank.add(
                rec.task_ids[i], rec.states[steps, i], rec.actions[steps, i], rec.rewards[steps, i],
                bool(info[INFO_IS_SUCCESS][i]), hit=int(rec.hit[t, i]), obs=rec.obs[steps, i],
            )  # fmt: skip
    if t + 1 == rec.num_steps:
        return
    reads = [bank.read(rec.task_ids[idx], env.render_states) for bank in banks]
    agent.restart(ended, reads, keep_context=True)
    by_episode = rec.memory_by_episode
    for k in np.unique(episode_index[idx]):
        while len(by_episode) <= k:
            by_episode.append([read.copy() for read in by_episode[-1]])
        here = episode_index[idx] == k
        for snapshot, read in zip(by_episode[k], reads):
            snapshot.assign(idx[here], read.index(np.flatnonzero(here)))


def write_trials(bank: MemoryBank, batch: TrialBatch, ended: bool = True) -> int:
    """Offer the episodes that ended inside the trials to the bank (at the end of a trial; ``ended`` False:
    none, ``run_trials`` wrote them already); returns how many entered. An episode cut by the trial's end
    is neither a success nor a failure: it is not offered.
    """
    admitted = 0
    for b, first, last, outcome in batch.episodes():
        if outcome == Outcome.CUT or not ended:
            continue
        steps = slice(first, last + 1)
        admitted += bank.add(
            batch.task_ids[b],
            batch.states[steps, b],
            batch.actions[steps, b],
            batch.rewards[steps, b],
            success=outcome == Outcome.SUCCESS,
            hit=int(batch.hit[last, b]),
            obs=batch.obs[steps, b],
        )
    return admitted
