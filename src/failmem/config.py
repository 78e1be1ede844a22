"""The training configuration and its named presets.

``failmem train --preset NAME`` starts from a preset and every field can be overridden on the command line
(``failmem train --help`` lists them). Presets:

- ``cpu`` (the default): the gridworld at 16x16x3 pixels with a keypoint encoder, 10,000 training tasks,
  6M env steps, sized for an hour on a 2-core CPU, and on the gridworld trained beyond the paper's rule
  (trained as it is tested, with the goal, hit and path heads: RECOVERY_TRAINING); ``docs/presets.md``
  says what differs from the paper and why.
- ``cpu-paper-rule``: the same sizes with the paper's training rule (the ``cpu`` preset before
  2026-12-17, which every comparison spec measured before then uses).
- ``paper``: the paper's settings (64x64x3 pixels, IMPALA-CNN, 48 parallel trials, minibatches of 12
  trials, Adam 2.5e-4, gamma 0.999, entropy 0.004, N = 8, L = 6).
- ``smoke``: a tiny run that checks the whole pipeline in seconds.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path

from failmem.algos.finetune import FinetuneConfig
from failmem.algos.ppo import PPOConfig
from failmem.envs.gridworld import GridworldConfig
from failmem.envs.miniworld_boxes import MiniWorldConfig
from failmem.envs.registry import EnvConfig
from failmem.envs.ur5_reacher import ReacherConfig
from failmem.errors import ConfigError, check_choice, check_non_negative, check_positive
from failmem.eval.protocol import EvalConfig
from failmem.models.policy import ModelConfig


@dataclass
class MemoryConfig:
    """The memory banks (paper section 2): per task, the last L steps of up to N past episodes."""

    capacity: int = 8
    """N: episodes kept per task."""
    length: int = 6
    """L: steps kept per episode (80 keeps whole gridworld episodes)."""
    cut_is_failure: bool = False
    """Offer the episode cut off by the end of a trial to the failure bank too."""
    write: str = "trial"
    """When training writes the banks: ``trial`` (the paper, section 2: a trial's failures enter at its end)
    or ``episode`` (each failure enters when its episode ends and the trial's next episode reads the
    updated bank, as the evaluation protocol does)."""
    forget: float = 0.0
    """Probability that a training trial's task has its bank emptied before the trial, so that training
    also meets first visits with an empty bank, as every evaluation task does (0: the paper)."""

    def validate(self) -> None:
        """Raise ConfigError naming the first option out of range."""
        check_positive({"--memory.capacity": self.capacity, "--memory.length": self.length})
        check_choice("--memory.write", self.write, MEMORY_WRITE_RULES)
        if not 0 <= self.forget <= 1:
            raise ConfigError(f"--memory.forget must lie in [0, 1] (got {self.forget})")


#: When training writes the memory banks (MemoryConfig.write).
MEMORY_WRITE_RULES = ("trial", "episode")


@dataclass
class TrainConfig:
    """One training run: an agent trained with PPO over trials on one environment.

    Its field defaults are the ``cpu-paper-rule`` preset (every option beyond the paper off, so that a
    config.json written before an option existed reads back without it); the other presets override
    fields (see PRESETS and :func:`preset`)."""

    env: str = "gridworld"
    """Environment: gridworld, miniworld, reacher, a factory as ``package.module:function``, or the name
    of an entry point of the ``failmem.envs`` group (docs/tasks.md). The presets adapt to it:
    ``--env miniworld`` alone gives the CPU preset of the 3D room."""
    gridworld: GridworldConfig = field(default_factory=lambda: GridworldConfig(cell_px=1, num_train_tasks=10_000))
    """Settings of the 2D gridworld (--env gridworld)."""
    miniworld: MiniWorldConfig = field(default_factory=MiniWorldConfig)
    """Settings of the 3D MiniWorld room (--env miniworld)."""
    reacher: ReacherConfig = field(default_factory=ReacherConfig)
    """Settings of the UR5 reacher (--env reacher)."""
    env_workers: int = 0
    """Subprocesses stepping the MiniWorld / reacher envs (0: in the training process)."""
    agent: str = "memory"
    """Agent: memory (the paper's method), snail, snail-cat, ppo-finetune, ppo-finetune-attn, memory-sf,
    memory-sf-mix or rl2 (``failmem.algos.agents.AGENTS`` describes each)."""
    train_context: str = "agent"
    """What the history core sees in training: ``agent`` (the agent's training rule: the whole trial for
    memory, snail, rl2), ``test`` (the agent's test-time rule: the current episode for the memory agents,
    the trial for snail and rl2), ``trial`` or ``episode``."""
    preset: str = "cpu-paper-rule"
    """The preset these defaults came from (cpu, cpu-paper-rule, paper or smoke)."""
    total_steps: int = 6_000_000
    """Env steps to train for (rounded up to whole rollouts)."""
    seed: int = 0
    """Seed of the weights, the task sampler and the action sampler."""
    run_dir: Path | None = None
    """Run directory; default runs/{env}-{agent}-{preset}-s{seed}."""
    resume: str = "auto"
    """auto: continue the run in --run-dir if it has a checkpoint; never: refuse to touch an existing run;
    or a path to a run directory or checkpoint file to continue."""
    device: str = "auto"
    """auto (cuda if available), cpu or cuda."""
    threads: int = 0
    """torch CPU threads; 0: start on every core and adapt to the machine's load rollout by rollout
    (:mod:`failmem.algos.threads`; a fixed count also fixes the arithmetic's rounding)."""
    ppo: PPOConfig = field(
        default_factory=lambda: PPOConfig(
            num_trials=64, minibatch_trials=16, epochs=3, lr=2.5e-4, ent_coef=0.004, reward_scale=0.2, clip_vloss=False
        )
    )
    """PPO over trials."""
    model: ModelConfig = field(
        default_factory=lambda: ModelConfig(encoder="keypoints", cnn_dim=128, hidden=128, invert=True)
    )
    """Network sizes."""
    memory: MemoryConfig = field(default_factory=MemoryConfig)
    """Memory banks."""
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)
    """Test-time fine-tuning of the ppo-finetune agents (the others ignore it)."""
    eval: EvalConfig = field(default_factory=lambda: EvalConfig(context="agent"))
    """The evaluation at the end of training; context ``agent`` takes the agent's own rule."""
    eval_every_steps: int = 1_000_000
    """Also evaluate on --eval-during-tasks held-out tasks every this many env steps (0: never)."""
    eval_during_tasks: int = 200
    """Held-out tasks of the evaluations during training."""
    checkpoint_every_s: float = 120.0
    """Write checkpoints/latest.pt at most this often (and at the end)."""
    keep_every_steps: int = 1_000_000
    """Also keep a numbered checkpoint every this many env steps (0: never)."""
    log_every_s: float = 30.0
    """Plain log lines (when stdout is not a terminal) at most this often."""

    @property
    def env_config(self) -> EnvConfig:
        """The environment's name and settings, as the env registry takes them."""
        return EnvConfig(
            name=self.env,
            gridworld=self.gridworld,
            miniworld=self.miniworld,
            reacher=self.reacher,
            workers=self.env_workers,
        )

    def resolved_run_dir(self) -> Path:
        return (
            self.run_dir
            if self.run_dir is not None
            else Path("runs") / f"{self.env}-{self.agent}-{self.preset}-s{self.seed}"
        )


def cpu_paper_rule_preset() -> TrainConfig:
    """The field defaults of TrainConfig: the CPU preset's sizes, trained by the paper's rule."""
    return TrainConfig(preset="cpu-paper-rule")


#: What the ``cpu`` preset adds to ``cpu-paper-rule`` on the gridworld (docs/presets.md, "Training beyond
#: the paper"; measured in docs/results/gridworld-cpu-tested.md): the history core sees what the test shows
#: it (the current episode for the memory agents), failures enter the bank when their episode ends, and
#: three auxiliary heads (privileged labels, training only) predict the task's goal, each stored
#: episode's end (agents with a memory reader only) and the scripted oracle's move (a shortest move to the
#: nearest block not shown to be a trap: ``--ppo.path-target untried``), the path head is distilled into the
#: policy (``--ppo.distil-coef``), and Adam's rate is twice the paper's.
RECOVERY_TRAINING = {
    "train_context": "test",
    "memory.write": "episode",
    "ppo.goal_coef": 0.5,
    "ppo.hit_coef": 0.5,
    "ppo.path_coef": 0.5,
    "ppo.path_target": "untried",
    "ppo.distil_coef": 0.5,
    "ppo.lr": 5e-4,
}


def cpu_preset(env: str = "gridworld", agent: str = "memory") -> TrainConfig:
    """``cpu-paper-rule`` with RECOVERY_TRAINING for ``agent`` on the gridworld; the paper's rule on other envs
    (:func:`preset` then adapts the sizes to the 3D room and the arm)."""
    plain = dataclasses.replace(cpu_paper_rule_preset(), preset="cpu")
    return with_recovery_training(plain, agent) if env == "gridworld" else plain


def with_recovery_training(cfg: TrainConfig, agent: str = "memory") -> TrainConfig:
    """``cfg`` with RECOVERY_TRAINING's options, as far as ``agent`` takes them: the hit head needs a memory
    reader (stored episodes to label) and writing the bank each episode only matters with one; an agent
    whose bank is the start of its context (snail-cat) keeps the paper's context and bank rule, which it
    requires (:func:`validate`). Unknown agent names get everything (validate names them)."""
    from failmem.algos.agents import AGENTS

    spec = AGENTS.get(agent)
    reader = spec is None or spec.has_reader
    prefix = spec is not None and spec.memory_input == "concat"
    r = RECOVERY_TRAINING
    return dataclasses.replace(
        cfg,
        train_context=cfg.train_context if prefix else r["train_context"],
        memory=dataclasses.replace(cfg.memory, write=r["memory.write"]) if reader else cfg.memory,
        ppo=dataclasses.replace(
            cfg.ppo,
            goal_coef=r["ppo.goal_coef"],
            hit_coef=r["ppo.hit_coef"] if reader else 0.0,
            path_coef=r["ppo.path_coef"],
            path_target=r["ppo.path_target"],
            distil_coef=r["ppo.distil_coef"],
            lr=r["ppo.lr"],
        ),
    )


def paper_preset() -> TrainConfig:
    return TrainConfig(
        gridworld=GridworldConfig(cell_px=4),
        preset="paper",
        total_steps=100_000_000,
        ppo=PPOConfig(num_trials=48, minibatch_trials=12, epochs=4, lr=2.5e-4, ent_coef=0.004, gamma=0.999),
        model=ModelConfig(encoder="impala", cnn_dim=256, hidden=256, invert=True),
        keep_every_steps=10_000_000,
    )


def smoke_preset() -> TrainConfig:
    return TrainConfig(
        gridworld=GridworldConfig(cell_px=1, num_train_tasks=64, num_test_tasks=16, max_episode_steps=20),
        preset="smoke",
        total_steps=2 * 4 * 20,
        ppo=PPOConfig(num_trials=4, trial_steps=20, minibatch_trials=2, epochs=2),
        model=ModelConfig(
            cnn_dim=16,
            embed_dim=16,
            tc_filters=4,
            attn_key=8,
            attn_value=8,
            snail_pairs=1,
            heads=2,
            encoder_layers=1,
            decoder_layers=1,
            hidden=16,
        ),
        eval=EvalConfig(tasks=16, episodes=3, context="agent"),
        eval_during_tasks=8,
        checkpoint_every_s=0.0,
        keep_every_steps=80,
        log_every_s=0.0,
    )


PRESETS = {"cpu": cpu_preset, "cpu-paper-rule": cpu_paper_rule_preset, "paper": paper_preset, "smoke": smoke_preset}

TRAIN_CONTEXTS = ("agent", "test", "trial", "episode")
#: The evaluation's context rules at training time (``agent``: the agent's own).
EVAL_CONTEXTS = ("agent", "episode", "trial")
DEVICES = ("auto", "cpu", "cuda")

#: Python-stepped envs (64x64 first-person or camera images, milliseconds per step).
PIXEL_ENVS = ("miniworld", "reacher")


def _pixel_env_preset(cfg: TrainConfig, env: str) -> TrainConfig:
    """The 3D room and the arm: 64x64 images of a textured scene, not a white-floored grid.

    cpu: the DQN CNN with bf16 (IMPALA is 8x dearer), 16 trials per rollout (the envs step at 0.5-2k
    steps/s), 1M steps; paper: the paper's settings on that env; smoke: tiny, for CI."""
    if cfg.preset == "smoke":
        tiny = dict(max_episode_steps=20, num_train_tasks=16, num_test_tasks=8)
        return dataclasses.replace(
            cfg,
            env=env,
            miniworld=MiniWorldConfig(**tiny),
            reacher=ReacherConfig(**tiny),
            model=dataclasses.replace(cfg.model, invert=False),
            eval=EvalConfig(tasks=8, episodes=3, context="agent"),
            eval_during_tasks=4,
        )
    if cfg.preset == "paper":
        return dataclasses.replace(cfg, env=env, model=dataclasses.replace(cfg.model, invert=False))
    return dataclasses.replace(
        cfg,
        env=env,
        total_steps=1_000_000,
        ppo=PPOConfig(
            num_trials=16, minibatch_trials=4, epochs=3, lr=2.5e-4, ent_coef=0.01, reward_scale=0.2, clip_vloss=False
        ),
        model=ModelConfig(encoder="nature", cnn_dim=256, hidden=128, invert=False, bf16="on"),
        eval=EvalConfig(tasks=100, episodes=5, context="agent", batch=100),
        eval_during_tasks=50,
        keep_every_steps=250_000,
        eval_every_steps=250_000,
        env_workers=2 if env == "reacher" else 0,  # measured: docs/performance.md
    )


def preset(name: str, env: str = "gridworld", agent: str = "memory") -> TrainConfig:
    """The preset ``name`` for ``env`` and ``agent`` (the gridworld's, adapted for the 3D room and the arm).

    The ``cpu`` preset's training beyond the paper (RECOVERY_TRAINING) was measured on the gridworld with
    the memory agent: other envs get the paper's rule (the path head needs the gridworld's shortest walks),
    other agents what they can take (:func:`with_recovery_training`)."""
    if name not in PRESETS:
        raise ConfigError(f"--preset must be one of {', '.join(PRESETS)} (got {name!r})")
    cfg = cpu_preset(env, agent) if name == "cpu" else PRESETS[name]()
    return _pixel_env_preset(cfg, env) if env in PIXEL_ENVS else cfg


def eval_context(cfg: TrainConfig) -> str:
    """The evaluation's context rule (``--eval.context``; ``agent`` takes the agent's own)."""
    from failmem.algos.agents import agent_spec

    return agent_spec(cfg.agent).eval_context if cfg.eval.context == "agent" else cfg.eval.context


def train_context(cfg: TrainConfig) -> str:
    """The history core's context in training (``--train-context``; ``test`` follows the evaluation's)."""
    return eval_context(cfg) if cfg.train_context == "test" else cfg.train_context


def validate(cfg: TrainConfig) -> None:
    """Raise ConfigError naming the first option that is out of range: each sub-config checks its own
    fields, this checks the run's and the combinations."""
    from failmem.algos.agents import agent_spec
    from failmem.envs.registry import check_env_name

    spec = agent_spec(cfg.agent)
    check_env_name(cfg.env)
    env_cfg = {"gridworld": cfg.gridworld, "miniworld": cfg.miniworld, "reacher": cfg.reacher}.get(cfg.env)
    if env_cfg is not None:
        env_cfg.validate()
    check_choice("--preset", cfg.preset, tuple(PRESETS))
    cfg.ppo.validate()
    cfg.model.validate()
    cfg.memory.validate()
    check_positive(
        {
            "--total-steps": cfg.total_steps,
            "--eval.tasks": cfg.eval.tasks,
            "--eval.episodes": cfg.eval.episodes,
            "--eval.batch": cfg.eval.batch,
            "--eval-during-tasks": cfg.eval_during_tasks,
        }
    )
    check_non_negative(
        {
            "--env-workers": cfg.env_workers,
            "--eval-every-steps": cfg.eval_every_steps,
            "--keep-every-steps": cfg.keep_every_steps,
            "--threads": cfg.threads,
        }
    )
    check_choice("--device", cfg.device, DEVICES)
    check_choice("--train-context", cfg.train_context, TRAIN_CONTEXTS)
    check_choice("--eval.context", cfg.eval.context, EVAL_CONTEXTS)
    if cfg.model.read_film and not spec.has_reader:
        raise ConfigError(f"--model.read-film needs an agent with a memory reader (--agent {cfg.agent} has none)")
    if spec.memory_input == "concat":
        if cfg.memory.write == "episode":
            raise ConfigError(
                f"--memory.write episode is not supported by --agent {cfg.agent} (its bank is the start of its "
                "context); use --memory.write trial"
            )
        ctx = train_context(cfg)
        if (spec.context if ctx == "agent" else ctx) == "episode":
            raise ConfigError(
                f"--train-context {cfg.train_context} is not supported by --agent {cfg.agent}: its bank is the start "
                "of its context, which each episode's reset would drop in rollouts but not in the update; "
                "use --train-context agent or trial"
            )


def to_dict(cfg) -> dict:
    """A JSON-ready dict of a config (paths as strings)."""
    out = dataclasses.asdict(cfg)

    def fix(d):
        for k, v in d.items():
            if isinstance(v, Path):
                d[k] = str(v)
            elif isinstance(v, dict):
                fix(v)

    fix(out)
    return out


def from_dict(data: dict) -> TrainConfig:
    """Rebuild a TrainConfig from :func:`to_dict`'s output."""

    def build(cls, d):
        hints = typing.get_type_hints(cls)
        kwargs = {}
        for f in dataclasses.fields(cls):
            if f.name not in d:
                continue
            value, kind = d[f.name], hints[f.name]
            if dataclasses.is_dataclass(kind) and isinstance(value, dict):
                value = build(kind, value)
            elif f.name == "run_dir" and value is not None:
                value = Path(value)
            kwargs[f.name] = value
        return cls(**kwargs)

    return build(TrainConfig, data)


__all__ = ["MemoryConfig", "PRESETS", "TrainConfig", "from_dict", "preset", "to_dict", "validate"]
