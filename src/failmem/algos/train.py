"""The training loop: rollouts of B trials, the memory banks, PPO updates, checkpoints, logs, evaluation.

Data flows one way. Each rollout samples B training tasks, snapshots their memory banks, runs the trials
(:func:`failmem.trials.run_trials`), offers the trials' episodes to the banks (the memory agent's bank
keeps failures), and updates the policy with PPO on the trials and the snapshots they saw.

A run directory holds::

    config.json          the full config
    progress.csv         one row per rollout (env steps, wall time, success, returns, losses, speed)
    events.*             TensorBoard events (tb/)
    checkpoints/latest.pt, checkpoints/step_*.pt   written atomically
    eval.json, success_by_episode.png              the held-out evaluation at the end
    eval_during.csv      evaluations during training (with --eval-every-steps)
"""

from __future__ import annotations

import csv
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
import tyro

import failmem
from failmem.algos.agents import NetAgent, agent_spec, make_banks, make_policy
from failmem.algos.finetune import FinetuneAgent
from failmem.algos.ppo import PPO, RolloutTensors
from failmem.algos.threads import ThreadTuner
from failmem.config import TrainConfig, eval_context, from_dict, preset, to_dict, train_context, validate
from failmem.envs.registry import make_env
from failmem.errors import ConfigError, TrainingDiverged
from failmem.eval.metrics import ERROR_MODES
from failmem.eval.protocol import EvalConfig, evaluate
from failmem.trials import run_trials, write_trials

PROGRESS_FIELDS = [
    "env_steps",
    "rollouts",
    "wall_s",
    "train_success",
    "train_success_all",
    "trial_return",
    "episodes_per_trial",
    "bank_episodes",
    "policy_loss",
    "value_loss",
    "entropy",
    "approx_kl",
    "clipfrac",
    "grad_norm",
    "explained_variance",
    "first_ratio_dev",
    "goal_loss",
    "goal_acc",
    "hit_loss",
    "hit_acc",
    "lr",
    "rollout_s",
    "update_s",
    "env_steps_per_s",
    "threads",
]


def policy_for(cfg: TrainConfig, spec, env):
    """The run's network, with the auxiliary heads that --ppo.goal-coef / --ppo.hit-coef train."""
    x = env.num_objects
    if (cfg.ppo.goal_coef > 0 or cfg.ppo.hit_coef > 0) and not x:
        raise ConfigError(
            f"--ppo.goal-coef and --ppo.hit-coef need an env that names the objects an episode can end on "
            f"(num_objects); {cfg.env} does not"
        )
    if cfg.ppo.hit_coef > 0 and (not spec.banks or spec.memory_input != "reader"):
        raise ConfigError(
            f"--ppo.hit-coef reads the memory reader's trajectory vectors; --agent {cfg.agent} has none "
            "(use memory, memory-sf or memory-sf-mix)"
        )
    return make_policy(
        spec, env, cfg.model, cfg.ppo.trial_steps, cfg.memory.length, cfg.memory.capacity, train_context(cfg),
        goal_classes=x if cfg.ppo.goal_coef > 0 else 0,
        hit_classes=x + 1 if cfg.ppo.hit_coef > 0 else 0,
    )  # fmt: skip


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda was asked for, but torch sees no CUDA device (use --device cpu or auto)")
    return torch.device(name)


def atomic_save(obj, path: Path) -> None:
    """torch.save to a temporary file beside ``path``, fsync, then rename over it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_checkpoint(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=False)


def find_checkpoint(target: Path) -> Path:
    """A run directory or a checkpoint file -> the checkpoint file; ConfigError if it is neither."""
    target = Path(target)
    if target.is_file():
        return target
    latest = target / "checkpoints" / "latest.pt"
    if latest.is_file():
        return latest
    raise ConfigError(f"{target} is not a run directory with checkpoints/latest.pt, nor a checkpoint file")


#: Fields that may differ between a run and its resumption.
RESUMABLE_CHANGES = {
    "total_steps",
    "resume",
    "device",
    "threads",
    "run_dir",
    "log_every_s",
    "checkpoint_every_s",
}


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
        self.banks = make_banks(self.spec, self.env, cfg.memory.capacity, cfg.memory.length)
        self.net = policy_for(cfg, self.spec, self.env).to(self.device)
        self.ppo = PPO(self.net, cfg.ppo)
        self.sampler = np.random.default_rng([cfg.seed, 1])  # training tasks
        self.gen = torch.Generator().manual_seed(cfg.seed + 1)  # actions and minibatch order
        self.env_steps, self.rollouts, self.wall_s = 0, 0, 0.0
        self._last_kept = 0
        self._last_eval = 0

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
        self.net.load_state_dict(state["model"])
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
    def draw_tasks(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """A rollout's B training tasks, and which of them start with an emptied bank (--memory.forget)."""
        tasks = rng.choice(self.env.train_tasks, self.cfg.ppo.num_trials)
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
        memory = [bank.read(tasks, self.env.render_states) for bank in self.banks]
        agent = NetAgent(self.net, cfg.ppo.num_trials, cfg.ppo.trial_steps, self.gen)
        each_episode = cfg.memory.write == "episode" and bool(self.banks)
        batch = run_trials(
            self.env, agent, tasks, cfg.ppo.trial_steps, memory, episode_banks=self.banks if each_episode else None
        )
        if cfg.ppo.goal_coef > 0 and batch.goal is None:
            raise ConfigError(
                f"--ppo.goal-coef needs the env to report each task's goal (info 'goal' or 'priv_goal'); "
                f"{cfg.env} does not"
            )
        for bank in self.banks:
            write_trials(bank, batch, cut_is_failure=cfg.memory.cut_is_failure, ended=not each_episode)
        return batch

    def lr_now(self) -> float:
        if not self.cfg.ppo.anneal_lr:
            return self.cfg.ppo.lr
        return self.cfg.ppo.lr * max(0.0, 1.0 - self.env_steps / self.cfg.total_steps)

    def iterate(self) -> dict:
        t0 = time.perf_counter()
        batch = self.collect()
        t1 = time.perf_counter()
        data = RolloutTensors.from_batch(batch, self.cfg.ppo, self.device)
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
        steps = batch.num_steps * batch.num_trials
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
            "bank_episodes": sum(bank.num_episodes() for bank in self.banks),
            "lr": lr,
            "rollout_s": t1 - t0,
            "update_s": t2 - t1,
            "env_steps_per_s": steps / (t2 - t0),
            "threads": torch.get_num_threads(),
        }
        row.update({k: stats[k] for k in PROGRESS_FIELDS if k in stats})
        return row

    # -- evaluation -----------------------------------------------------------------------------------
    def evaluate(self, tasks: int, episodes: int, context: str | None = None) -> dict:
        return evaluate_policy(
            self.cfg, self.net, tasks, episodes, context or eval_context(self.cfg), self.env.test_tasks
        )

    # -- the run --------------------------------------------------------------------------------------
    def _lock(self) -> None:
        """Hold an exclusive lock on the run directory for this process's lifetime: two trainers writing
        one run would corrupt it. The lock dies with the process, so a killed run can be resumed."""
        import fcntl

        self._lock_file = open(self.run_dir / ".lock", "w")
        try:
            fcntl.flock(self._lock_file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._lock_file.close()
            raise ConfigError(
                f"{self.run_dir} is in use by another failmem train; wait for it or pick another --run-dir"
            ) from None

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
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._lock()
        for torn in (self.run_dir / "checkpoints").glob(".*.tmp*"):  # left by a run killed mid-write
            torn.unlink()
        if target is None:
            (self.run_dir / "config.json").write_text(json.dumps(to_dict(cfg), indent=2))
            return False
        state = load_checkpoint(target)
        saved = from_dict(state["config"])
        mine, theirs = (
            to_dict(replace(cfg, **{k: getattr(saved, k) for k in RESUMABLE_CHANGES})),
            to_dict(saved),
        )
        if mine != theirs:
            diff = sorted(k for k in mine if mine[k] != theirs[k])
            raise ConfigError(
                f"--resume: the run in {target} was started with other settings ({', '.join(diff)}); "
                "resume it with the same options"
            )
        self.load_state_dict(state)
        (self.run_dir / "config.json").write_text(json.dumps(to_dict(cfg), indent=2))
        return True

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
        last_ckpt = time.monotonic()
        try:
            while self.env_steps < cfg.total_steps:
                row = self.iterate()
                log.progress(row)
                if self.tuner is not None:
                    self.tuner.observe(row["env_steps_per_s"])
                if cfg.eval_every_steps and self.env_steps - self._last_eval >= cfg.eval_every_steps:
                    self._last_eval = self.env_steps
                    log.eval_during(self.env_steps, self.evaluate(cfg.eval_during_tasks, cfg.eval.episodes))
                if cfg.keep_every_steps and self.env_steps - self._last_kept >= cfg.keep_every_steps:
                    self._last_kept = self.env_steps
                    self.save(f"step_{self.env_steps:010d}.pt")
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


def evaluate_policy(
    cfg: TrainConfig,
    net,
    tasks: int,
    episodes: int,
    context: str,
    test_tasks: np.ndarray,
    batch: int | None = None,
    greedy: bool | None = None,
    seed: int = 0,
    tracer=None,
) -> dict:
    """The protocol on the first ``tasks`` held-out tasks: the policy's most probable actions when
    ``greedy`` (default: ``cfg.eval.greedy``), else actions sampled with a generator seeded by ``seed``.
    The summary's ``wall_s`` is the evaluation's wall time (the fine-tuning agents' per-task PPO included).
    A :class:`failmem.eval.trace.Tracer` records every step (its ``result`` is set to the EvalResult)."""
    start = time.perf_counter()
    greedy = cfg.eval.greedy if greedy is None else greedy
    spec = agent_spec(cfg.agent)
    ecfg = EvalConfig(tasks=tasks, episodes=episodes, context=context, batch=batch or cfg.eval.batch)
    probe = make_env(cfg.env_config, 1)
    max_len = episodes * probe.max_episode_steps if context == "trial" else probe.max_episode_steps

    generator = torch.Generator().manual_seed(seed)

    def make_agent(n):
        if spec.finetune:
            p = cfg.ppo
            agent = FinetuneAgent(
                net, n, max_len, cfg.finetune, p.gamma, p.gae_lambda, p.reward_scale, generator, deterministic=greedy
            )
        else:
            agent = NetAgent(net, n, max_len, generator=generator, deterministic=greedy)
        return agent if tracer is None else tracer.wrap(agent)

    was_training = net.training
    try:
        result = evaluate(
            lambda n: make_env(cfg.env_config, n),
            make_agent,
            ecfg,
            lambda: make_banks(spec, probe, cfg.memory.capacity, cfg.memory.length),
            test_tasks,
        )
    finally:
        net.train(was_training)
    if tracer is not None:
        tracer.result = result
    return result.summary() | {"wall_s": round(time.perf_counter() - start, 1)}


def _truncate_csv(path: Path, steps: int, fields: list[str] | None = None) -> None:
    """Keep the rows of a run log up to env step ``steps``, under ``fields`` (default: the file's own); with
    none left, remove the file (its header is written again with the first new row)."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        rows = [r for r in reader if int(r["env_steps"]) <= steps]
        fields = fields or reader.fieldnames
    if not rows:
        path.unlink()
        return
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


class RunLog:
    """progress.csv, TensorBoard and the console (a rich progress bar on a terminal, plain lines otherwise)."""

    def __init__(self, run_dir: Path, cfg: TrainConfig, quiet: bool, resumed: bool, start_steps: int):
        from torch.utils.tensorboard import SummaryWriter

        self.cfg, self.quiet = cfg, quiet
        self.path = run_dir / "progress.csv"
        self.eval_path = run_dir / "eval_during.csv"
        # The logs continue the checkpoint being resumed: rows a killed run wrote after it are dropped (they
        # are written again), and a run started without a checkpoint starts them over.
        for path, fields in ((self.path, PROGRESS_FIELDS), (self.eval_path, None)):
            if path.exists():
                _truncate_csv(path, start_steps if resumed else -1, fields)
        if not resumed:
            (run_dir / "eval.json").unlink(missing_ok=True)
        new = not self.path.exists()
        self.file = open(self.path, "a", newline="")
        self.csv = csv.DictWriter(self.file, PROGRESS_FIELDS, extrasaction="ignore")
        if new:
            self.csv.writeheader()
        self.tb = SummaryWriter(str(run_dir / "tb"))
        self.tty = sys.stdout.isatty() and not quiet
        self.last_line = 0.0
        self.bar = None
        self.recent: list[float] = []
        if self.tty:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self.bar = Progress(
                TextColumn("[bold]train"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[info]}"),
                TimeRemainingColumn(),
            )
            self.bar.start()
            self.task = self.bar.add_task("train", total=cfg.total_steps, completed=start_steps, info="")
        elif not quiet:
            print(
                f"{'resuming' if resumed else 'starting'} {cfg.agent} on {cfg.env} ({cfg.preset} preset) "
                f"in {run_dir} at env step {start_steps:,}",
                flush=True,
            )

    def progress(self, row: dict) -> None:
        self.csv.writerow(row)
        self.file.flush()
        for key, value in row.items():
            if key not in ("env_steps", "rollouts") and value is not None:
                self.tb.add_scalar(f"train/{key}", value, row["env_steps"])
        self.recent = (self.recent + [row["train_success"]])[-20:]
        info = (
            f"{row['env_steps_per_s']:,.0f} steps/s  success {np.mean(self.recent):.2f}  "
            f"return {row['trial_return']:.1f}"
        )
        if self.bar is not None:
            self.bar.update(self.task, completed=min(row["env_steps"], self.cfg.total_steps), info=info)
        elif not self.quiet and time.monotonic() - self.last_line >= self.cfg.log_every_s:
            self.last_line = time.monotonic()
            print(
                f"step {row['env_steps']:>11,}  {info}  entropy {row.get('entropy', float('nan')):.3f}",
                flush=True,
            )

    def eval_during(self, steps: int, summary: dict) -> None:
        new = not self.eval_path.exists()
        fields = (
            ["env_steps"]
            + [f"success_ep{k + 1}" for k in range(len(summary["success_by_episode"]))]
            + list(ERROR_MODES)
        )
        with open(self.eval_path, "a", newline="") as f:
            w = csv.writer(f)
            if new:
                w.writerow(fields)
            w.writerow([steps, *summary["success_by_episode"], *(summary["error_modes"][m] for m in ERROR_MODES)])
        for k, s in enumerate(summary["success_by_episode"]):
            self.tb.add_scalar(f"eval/success_ep{k + 1}", s, steps)
        for m in ERROR_MODES:
            self.tb.add_scalar(f"eval/{m}", summary["error_modes"][m], steps)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()
        self.file.close()
        self.tb.close()


# -- commands ----------------------------------------------------------------------------------------
def _flag_from_argv(argv: list[str], flag: str, default: str) -> str:
    for i, arg in enumerate(argv):
        if arg == flag and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith(flag + "="):
            return arg.split("=", 1)[1]
    return default


def parse_train_config(argv: list[str], prog: str = "failmem train") -> TrainConfig:
    """``--preset NAME`` (for ``--env ENV``) picks the defaults; every other flag overrides a field."""
    base = preset(_flag_from_argv(argv, "--preset", "cpu"), _flag_from_argv(argv, "--env", "gridworld"))
    return tyro.cli(TrainConfig, default=base, args=argv, prog=prog, description=(TrainConfig.__doc__ or "").strip())


def train_command(argv: list[str], prog: str = "failmem train") -> dict:
    from failmem.eval.report import print_table

    cfg = parse_train_config(argv, prog)
    trainer = Trainer(cfg)
    summary = trainer.run()
    print_table(
        summary,
        title=f"{cfg.agent} on {summary['n_tasks']} held-out tasks after {trainer.env_steps:,} env steps",
    )
    print(f"run directory: {trainer.run_dir}")
    return summary


def trainer_from_run(run_dir: Path) -> Trainer:
    """A Trainer in the state of a run's latest checkpoint, writing nowhere near the run (for diagnostics
    that roll out a trained agent as training would)."""
    import tempfile

    cfg = from_dict(json.loads((Path(run_dir) / "config.json").read_text()))
    scratch = Path(tempfile.mkdtemp()) / "run"
    trainer = Trainer(replace(cfg, run_dir=scratch, resume="never"), quiet=True)
    trainer.load_state_dict(load_checkpoint(find_checkpoint(Path(run_dir))))
    return trainer


def load_run(run_dir: Path, device: str = "auto"):
    """A run's latest checkpoint, ready to act: (config, network on the device, a 1-slot env, the
    checkpoint's state, its path). ConfigError for a directory without a checkpoint."""
    path = find_checkpoint(run_dir)
    state = load_checkpoint(path)
    cfg = from_dict(state["config"])
    dev = resolve_device(device)
    env = make_env(cfg.env_config, 1)
    net = policy_for(cfg, agent_spec(cfg.agent), env).to(dev)
    net.load_state_dict(state["model"])
    return cfg, net, env, state, path


def evaluate_checkpoint(
    run_dir: Path,
    tasks: int,
    episodes: int,
    context: str | None,
    device: str,
    seed: int = 0,
    greedy: bool = True,
    split: str = "test",
    offset: int = 0,
    tracer=None,
) -> dict:
    """``failmem eval RUN_DIR``: the protocol on the run's latest checkpoint, on ``tasks`` tasks of the
    split from its ``offset``-th on (``tracer``: see :func:`evaluate_policy`)."""
    cfg, net, env, state, path = load_run(run_dir, device)
    ctx = context or eval_context(cfg)
    if ctx not in ("episode", "trial"):
        raise ConfigError(f"--context must be one of episode, trial (got {ctx!r})")
    if split not in ("test", "train"):
        raise ConfigError(f"--split must be one of test, train (got {split!r})")
    pool = env.test_tasks if split == "test" else env.train_tasks
    if not 0 <= offset < len(pool):
        raise ConfigError(f"--offset must be between 0 and {len(pool) - 1}, within the {split} split (got {offset})")
    pool = pool[offset:]
    if not 1 <= tasks <= len(pool):
        raise ConfigError(
            f"--tasks must be between 1 and {len(pool)}, the {split} split's tasks from --offset {offset} on "
            f"(got {tasks})"
        )
    summary = evaluate_policy(cfg, net, tasks, episodes, ctx, pool, greedy=greedy, seed=seed, tracer=tracer)
    summary.update(
        agent=cfg.agent,
        env=cfg.env,
        env_steps=state["env_steps"],
        context=ctx,
        greedy=greedy,
        split=split,
        checkpoint=str(path),
    )
    return summary


def bench_train_command(argv: list[str], prog: str = "failmem bench train") -> dict:
    """Time the whole training loop: ``failmem bench train [--preset P] [--rollouts N] [--json] [train options]``."""
    from failmem.bench import bench_train

    json_out = "--json" in argv
    argv = [a for a in argv if a != "--json"]
    rollouts = 5
    if "--rollouts" in argv:
        i = argv.index("--rollouts")
        try:
            rollouts = int(argv[i + 1])
        except (IndexError, ValueError) as err:
            raise ConfigError("--rollouts needs a positive integer") from err
        argv = argv[:i] + argv[i + 2 :]
        if rollouts < 1:
            raise ConfigError(f"--rollouts must be positive (got {rollouts})")
    cfg = parse_train_config(argv, prog)
    result = bench_train(cfg, rollouts)
    if json_out:
        from failmem.console import emit_json

        emit_json(result)
    else:
        print(
            f"{cfg.agent} / {cfg.preset}: {result['env_steps_per_s']:,.0f} env-steps/s "
            f"(rollout {result['rollout_share']:.0%}, update {result['update_share']:.0%} of the time)"
        )
    return result
