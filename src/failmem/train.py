"""The training loop: rollouts of B trials, the memory banks, PPO updates, and the run around them.

Data flows one way. Each rollout samples B training tasks, snapshots their memory banks, runs the trials
(:func:`failmem.trials.run_trials`), offers the trials' episodes to the banks (the memory agent's bank
keeps failures), and updates the policy with PPO on the trials and the snapshots they saw. The run
directory, its checkpoints and logs are :mod:`failmem.runs`; evaluating a trained run is
:mod:`failmem.report.trained`; the ``failmem train`` command is in :mod:`failmem.cli`.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

import failmem
from failmem.algos.agents import NetAgent, agent_spec, banks_for, policy_for, resolve_device
from failmem.algos.labels import path_labels, reach_labels, reach_weights
from failmem.algos.ppo import PPO, RolloutTensors
from failmem.algos.threads import ThreadTuner
from failmem.config import TrainConfig, eval_context, from_dict, to_dict, train_context, validate
from failmem.envs.base import val_tasks_of
from failmem.envs.registry import make_env
from failmem.errors import ConfigError, RunStopped, TrainingDiverged
from failmem.eval.policy import evaluate_policy
from failmem.runs import (
    PROGRESS_FIELDS,
    DamagedCheckpoint,
    RunLog,
    StopRequests,
    atomic_save,
    check_resumable,
    find_checkpoint,
    load_checkpoint,
    load_run_checkpoint,
    lock_run_dir,
    numbered_checkpoints,
)
from failmem.trials import run_trials, write_trials


class Trainer:
    """One training run (see the module docstring)."""

    def __init__(self, cfg: TrainConfig, quiet: bool = False):
        validate(cfg)
        self.cfg, self.quiet = cfg, quiet
        self.run_dir = cfg.resolved_run_dir()
        self.device = resolve_device(cfg.device)
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        self.tuner = None if cfg.threads else ThreadTuner()  # --threads 0: adapt to the machine's load
        torch.manual_seed(cfg.seed)
        self.spec = agent_spec(cfg.agent)
        self.env = make_env(cfg.env_config, cfg.ppo.num_trials)
        self.banks = banks_for(cfg, self.spec, self.env)
        self.net = policy_for(cfg, self.spec, self.env, train_context(cfg)).to(self.device)
        self.ppo = PPO(self.net, cfg.ppo)
        self.sampler = np.random.default_rng([cfg.seed, 1])  # training tasks
        self.gen = torch.Generator().manual_seed(cfg.seed + 1)  # actions and minibatch order
        self.env_steps, self.rollouts, self.wall_s = 0, 0, 0.0
        self._last_kept = 0
        self._last_eval = 0
        self._rollout_banks = None  # the last rollout's banks, where each trial has its own

    # -- checkpoints ----------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "version": failmem.__version__,
            "config": to_dict(self.cfg),
            "model": self.net.state_dict(),
            "optimizer": self.ppo.optimizer.state_dict(),
            "banks": [bank.state_dict() for bank in self.banks],
            "sampler": self.sampler.bit_generator.state,
            "generator": self.gen.get_state(),
            "torch_rng": torch.get_rng_state(),
            "env_steps": self.env_steps,
            "rollouts": self.rollouts,
            "wall_s": self.wall_s,
            "last_eval": self._last_eval,
            "last_kept": self._last_kept,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a checkpoint; a shipped agent's (weights only, :func:`failmem.runs.export_agent`) restores
        the weights and the step count, with empty banks."""
        self.net.load_state_dict(state["model"])
        if "optimizer" not in state:  # weights only: enough to act and evaluate, not to resume
            self.env_steps, self.rollouts, self.wall_s = state["env_steps"], state["rollouts"], state["wall_s"]
            return
        self.ppo.optimizer.load_state_dict(state["optimizer"])
        for bank, bank_state in zip(self.banks, state["banks"]):
            bank.load_state_dict(bank_state)
        self.sampler.bit_generator.state = state["sampler"]
        self.gen.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        self.env_steps, self.rollouts, self.wall_s = state["env_steps"], state["rollouts"], state["wall_s"]
        self._last_eval, self._last_kept = state.get("last_eval", 0), state.get("last_kept", 0)

    def save(self, name: str = "latest.pt") -> Path:
        path = self.run_dir / "checkpoints" / name
        atomic_save(self.state_dict(), path)
        return path

    # -- one iteration --------------------------------------------------------------------------------
    @property
    def trial_banks(self) -> bool:
        """Whether each trial has banks of its own, empty at its start, written as each episode ends (trials
        of K episodes for an agent with a bank: trained as tested); else the run's banks, kept across trials."""
        return bool(self.cfg.ppo.trial_episodes and self.banks)

    def draw_tasks(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """A rollout's B training tasks, and which of them start with an emptied bank (--memory.forget).
        With banks per trial the B tasks are distinct (a bank is a task's: two trials of one task would
        read each other's failures)."""
        distinct = self.trial_banks and self.cfg.ppo.num_trials <= len(self.env.train_tasks)
        tasks = rng.choice(self.env.train_tasks, self.cfg.ppo.num_trials, replace=not distinct)
        if self.cfg.memory.forget > 0 and self.banks:
            return tasks, rng.random(len(tasks)) < self.cfg.memory.forget
        return tasks, np.zeros(len(tasks), bool)

    def collect(self):
        """One rollout of B trials on sampled training tasks; the banks are read before and written after
        (or at every episode's end, with --memory.write episode)."""
        cfg = self.cfg
        tasks, forget = self.draw_tasks(self.sampler)
        for task in tasks[forget]:
            for bank in self.banks:
                bank.clear(task)
        banks = banks_for(cfg, self.spec, self.env) if self.trial_banks else self.banks  # per trial: empty
        self._rollout_banks = banks if self.trial_banks else None
        memory = [bank.read(tasks, self.env.render_states) for bank in banks]
        agent = NetAgent(self.net, cfg.ppo.num_trials, cfg.ppo.trial_steps, self.gen)
        each_episode = cfg.memory.write == "episode" and bool(banks)
        batch = run_trials(
            self.env, agent, tasks, cfg.ppo.trial_steps, memory, episode_banks=banks if each_episode else None,
            max_episodes=cfg.ppo.trial_episodes,
        )  # fmt: skip
        env_goal = cfg.ppo.goal_coef > 0 and cfg.ppo.goal_label == "env"
        if (env_goal or cfg.ppo.path_coef > 0) and batch.goal is None:
            flag = "--ppo.goal-coef (with --ppo.goal-label env)" if env_goal else "--ppo.path-coef"
            raise ConfigError(
                f"{flag} needs the env to report each task's goal object (info 'goal' or 'priv_goal' of reset, "
                f"a training label the policy never sees); {cfg.env} does not (docs/tasks.md)"
            )
        if not self.trial_banks:
            for bank in self.banks:
                write_trials(bank, batch, ended=not each_episode)
        return batch

    def lr_now(self) -> float:
        if not self.cfg.ppo.anneal_lr:
            return self.cfg.ppo.lr
        return self.cfg.ppo.lr * max(0.0, 1.0 - self.env_steps / self.cfg.total_steps)

    def path_labels(self, batch) -> np.ndarray:
        """The path head's label of a rollout, bool [T, B, A] (``--ppo.path-target``; what the agent was shown
        includes its trial's own episodes where its history spans the trial)."""
        return path_labels(self.env, batch, self.cfg.ppo.path_target, own_record=self.net.context == "trial")

    def rollout_tensors(self, batch, share_frames: bool = True) -> RolloutTensors:
        """A rollout as the PPO update takes it, with the path head's labels where the run trains one."""
        moves = self.path_labels(batch) if self.cfg.ppo.path_coef > 0 else None
        own = self.net.context == "trial"  # the agent's record spans the trial, not only its bank
        reach = None
        if self.cfg.ppo.reach_coef > 0:
            ended_on, allowed = reach_labels(
                batch, self.env.num_objects, own_record=own, target=self.cfg.ppo.reach_target
            )
            discount = self.cfg.ppo.reach_discount
            near = self.cfg.ppo.reach_choice == "near"
            left = batch.steps_to_end() if discount < 1 or near else None
            weight = reach_weights(left, discount, ended_on) if discount < 1 else None
            reach = (ended_on, allowed, weight, left if near else None)  # the steps head's label where built
        shown = None
        if self.cfg.ppo.shown_coef > 0:  # from the bank's hits and the trial's own record: no hidden goal
            shown = batch.shown_outcomes(self.env.num_objects, own_record=own, goal=batch.found_goal())
        return RolloutTensors.from_batch(
            batch, self.cfg.ppo, self.device, share_frames=share_frames, path_moves=moves, reach=reach, shown=shown
        )

    def iterate(self) -> dict:
        t0 = time.perf_counter()
        batch = self.collect()
        t1 = time.perf_counter()
        data = self.rollout_tensors(batch)
        lr = self.lr_now()
        self.ppo.set_lr(lr)
        try:
            stats = self.ppo.update(data, self.gen)
        except FloatingPointError as err:
            path = self.save(f"nan-step-{self.env_steps}.pt")
            raise TrainingDiverged(
                f"the loss became NaN at env step {self.env_steps} (rollout {self.rollouts + 1}); "
                f"state saved to {path}; the last regular checkpoint is checkpoints/latest.pt"
            ) from err
        t2 = time.perf_counter()
        steps = batch.num_valid_steps  # the padding after trials of K episodes is not experience
        self.env_steps += steps
        self.rollouts += 1
        self.wall_s += t2 - t0
        ended = (batch.outcome >= 0).sum() / batch.num_trials
        row = {
            "env_steps": self.env_steps,
            "rollouts": self.rollouts,
            "wall_s": round(self.wall_s, 3),
            "train_success": batch.success_rate(),
            "train_success_all": batch.success_rate_all(),
            "trial_return": batch.trial_return(),
            "episodes_per_trial": float(ended),
            # the episodes the banks hold: the run's, or with banks per trial the rollout's trials' at their end
            "bank_episodes": sum(bank.num_episodes() for bank in self._rollout_banks or self.banks),
            "lr": lr,
            "rollout_s": t1 - t0,
            "update_s": t2 - t1,
            "env_steps_per_s": steps / (t2 - t0),
            "threads": torch.get_num_threads(),
        }
        if data.novelty is not None:  # the training reward's bonus per trial (--ppo.novelty-coef)
            row["novelty_return"] = float(data.novelty.sum(0).mean())
        row.update({k: stats[k] for k in PROGRESS_FIELDS if k in stats})
        return row

    # -- evaluation -----------------------------------------------------------------------------------
    def evaluate(self, tasks: int, episodes: int, context: str | None = None, split: str = "test") -> dict:
        """The protocol on the first ``tasks`` tasks of ``split`` (``test``, or ``val``: the validation split)."""
        pool = self.env.test_tasks if split == "test" else val_tasks_of(self.env)
        return evaluate_policy(self.cfg, self.net, tasks, episodes, context or eval_context(self.cfg), pool)

    @property
    def during_split(self) -> str:
        """The split the evaluations during training read: ``--eval-during-split``, or ``test`` where the env
        has no validation split."""
        return "val" if self.cfg.eval_during_split == "val" and len(val_tasks_of(self.env)) else "test"

    # -- the run --------------------------------------------------------------------------------------
    def _lock(self) -> None:
        """Hold an exclusive lock on the run directory for this process's lifetime (:func:`lock_run_dir`)."""
        self._lock_file = lock_run_dir(self.run_dir)

    def prepare_run_dir(self) -> bool:
        """Create or resume the run directory; returns True if a checkpoint was loaded."""
        cfg = self.cfg
        target = None
        if cfg.resume not in ("auto", "never"):
            target = find_checkpoint(Path(cfg.resume))
        elif (self.run_dir / "checkpoints" / "latest.pt").is_file():
            if cfg.resume == "never":
                raise ConfigError(f"{self.run_dir} already holds a run; pick another --run-dir or use --resume auto")
            target = self.run_dir / "checkpoints" / "latest.pt"
        try:
            self.run_dir.mkdir(parents=True, exist_ok=True)
        except (FileExistsError, NotADirectoryError):
            raise ConfigError(f"--run-dir {self.run_dir} is a file, not a directory; pick another --run-dir") from None
        self._lock()
        for torn in (self.run_dir / "checkpoints").glob(".*.tmp*"):  # left by a run killed mid-write
            torn.unlink()
        if target is None:
            (self.run_dir / "config.json").write_text(json.dumps(to_dict(cfg), indent=2))
            return False
        state, target = self._load_resumable(target, latest=cfg.resume == "auto")
        if "optimizer" not in state:
            raise ConfigError(f"{target} holds a shipped agent's weights only: it evaluates, but cannot be resumed")
        check_resumable(cfg, from_dict(state["config"]), target)
        self.load_state_dict(state)
        (self.run_dir / "config.json").write_text(json.dumps(to_dict(cfg), indent=2))
        return True

    def _load_resumable(self, target: Path, latest: bool) -> tuple[dict, Path]:
        """The state of the checkpoint to resume from and its path. Where the run's own latest.pt is damaged
        (``latest``: --resume auto), one line says so and the newest numbered checkpoint that loads takes its
        place (the logs are cut back to it, so nothing but the steps since it is lost)."""
        try:
            return load_checkpoint(target), target
        except DamagedCheckpoint as err:
            if not latest:
                raise
            for older in numbered_checkpoints(self.run_dir):
                try:
                    state = load_checkpoint(older)
                except DamagedCheckpoint:
                    continue
                print(f"warning: {err}; resuming from {older.name} instead", file=sys.stderr, flush=True)
                return state, older
            raise ConfigError(f"{err}, and the run has no numbered checkpoint that loads") from None

    def run(self) -> dict:
        """Train to ``total_steps``, then evaluate on the held-out tasks. Returns the evaluation summary."""
        try:
            return self._run()
        finally:
            if getattr(self, "_lock_file", None) is not None:
                self._lock_file.close()  # releases the run directory
                self._lock_file = None
            if hasattr(self.env, "close"):
                self.env.close()

    def _run(self) -> dict:
        cfg = self.cfg
        resumed = self.prepare_run_dir()
        log = RunLog(self.run_dir, cfg, quiet=self.quiet, resumed=resumed, start_steps=self.env_steps)
        if cfg.eval_every_steps and cfg.eval_during_split != self.during_split and not self.quiet:
            print(f"--env {cfg.env} has no validation split: the evaluations during training read the test split")
        last_ckpt = time.monotonic()
        try:
            with StopRequests() as stop:
                while self.env_steps < cfg.total_steps:
                    row = self.iterate()
                    log.progress(row)
                    if self.tuner is not None:
                        self.tuner.observe(row["env_steps_per_s"])
                    if cfg.eval_every_steps and self.env_steps - self._last_eval >= cfg.eval_every_steps:
                        self._last_eval = self.env_steps
                        split = self.during_split
                        during = self.evaluate(cfg.eval_during_tasks, cfg.eval.episodes, split=split)
                        log.eval_during(self.env_steps, during, split)
                    if cfg.keep_every_steps and self.env_steps - self._last_kept >= cfg.keep_every_steps:
                        self._last_kept = self.env_steps
                        self.save(f"step_{self.env_steps:010d}.pt")
                    if stop.signum is not None:  # where a periodic checkpoint would be: resuming is exact
                        path = self.save()
                        raise RunStopped(
                            f"stopped at env step {self.env_steps:,} of {cfg.total_steps:,}, checkpoint written "
                            f"to {path}; the same command resumes it",
                            stop.signum,
                        )
                    if time.monotonic() - last_ckpt >= cfg.checkpoint_every_s:
                        self.save()
                        last_ckpt = time.monotonic()
                self.save()
        finally:
            log.close()
        summary = self.evaluate(cfg.eval.tasks, cfg.eval.episodes)
        summary.update(
            agent=cfg.agent, env=cfg.env, env_steps=self.env_steps, context=eval_context(cfg), greedy=cfg.eval.greedy
        )
        (self.run_dir / "eval.json").write_text(json.dumps(summary, indent=2))
        from failmem.eval.plots import plot_run, plot_success_by_episode, reference_curve

        plot_success_by_episode(
            {cfg.agent: summary},
            reference_curve(cfg.env_config, summary["n_tasks"], summary["episodes"]),
            self.run_dir / "success_by_episode.png",
        )
        plot_run(self.run_dir, self.run_dir / "learning_curve.png")
        return summary


def trainer_from_run(run_dir: Path, bf16: str = "saved", device: str = "auto") -> Trainer:
    """A Trainer in the state of a run's latest checkpoint, or of one checkpoint file of it, writing nowhere
    near the run (for diagnostics that roll out a trained agent as training would: ``failmem probe``,
    benchmarks/). The config is the checkpoint's own, on ``device`` here (``--device``: auto, cpu or cuda;
    not the run's own, so a run trained on a GPU is probed on a laptop) with ``bf16`` as
    :func:`failmem.runs.with_bf16`."""
    import tempfile
    from dataclasses import replace

    from failmem.algos.agents import resolve_device
    from failmem.runs import with_bf16

    _, state = load_run_checkpoint(Path(run_dir))
    scratch = Path(tempfile.mkdtemp()) / "run"
    cfg = replace(from_dict(state["config"]), device=device)
    cfg = with_bf16(cfg, bf16, resolve_device(device))
    trainer = Trainer(replace(cfg, run_dir=scratch, resume="never"), quiet=True)
    trainer.load_state_dict(state)
    return trainer
