"""The training configuration, its named presets and its training rules.

``failmem train --preset NAME --recipe RULE`` starts from a preset's sizes and budget and a training rule, and
every field can be overridden on the command line (``failmem train --help`` lists them). Presets:

- ``cpu`` (the default): the gridworld at 16x16x3 pixels with a keypoint encoder, 10,000 training tasks,
  6M env steps, sized for an hour on a 2-core CPU (the 3D room and the arm get their own sizes).
- ``paper``: the paper's settings (64x64x3 pixels, IMPALA-CNN, 48 parallel trials, minibatches of 12
  trials, Adam 2.5e-4, gamma 0.999, entropy 0.004, N = 8, L = 6), its training rule included.
- ``smoke``: a tiny run that checks the whole pipeline in seconds.

Recipes (:mod:`failmem.recovery`, where the recovery recipe is defined): ``recovery`` (the default where the
env offers a teacher: trained as tested, the goal, hit and path heads, the path head distilled into the
policy), ``label-free`` (what needs no teacher and no hidden label: trained as tested, the hit and reach heads;
the default of envs without a teacher) or ``paper`` (the paper's rule; the default of the ``paper`` preset).
``--preset cpu-paper-rule``, the name runs before 2026-12-21 used, is ``--preset cpu --recipe paper``.
``docs/presets.md`` says what each differs from the paper and why.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path

from failmem.algos.agents import DEVICES
from failmem.algos.finetune import FinetuneConfig
from failmem.algos.ppo import PPOConfig
from failmem.envs import registry
from failmem.errors import ConfigError, check_choice, check_non_negative, check_positive
from failmem.eval.protocol import EvalConfig
from failmem.models.policy import ModelConfig
from failmem.recovery import RULES, check_recipe, default_recipe, recipe_fields, recipe_of, rule_fields, with_fields


@dataclass
class MemoryConfig:
    """The memory banks (paper section 2): per task, the last L steps of up to N past episodes."""

    capacity: int = 8
    """N: episodes kept per task."""
    length: int = 6
    """L: steps kept per episode (80 keeps whole gridworld episodes)."""
    write: str = "trial"
    """When training writes the banks: ``trial`` (the paper, section 2: a trial's failures enter at its end)
    or ``episode`` (each failure enters when its episode ends and the trial's next episode reads the
    updated bank, as the evaluation protocol does)."""
    forget: float = 0.0
    """Probability that a training trial's task has its bank emptied before the trial, so that training
    also meets first visits with an empty bank, as every evaluation task does (0: the paper)."""
    frames_mb: float = 4096
    """Megabytes of observations the banks keep beside their stored steps, on an env that draws its frames
    (the 3D room, the arm: a draw costs about an env step): the frames the episodes were acted on, so that
    a read draws only what no longer fits (the frames of the tasks read longest ago). The same frames either
    way, so it changes only the time: 0 draws every stored step at every read. The room's 10,000 tasks with
    full banks take 3.3 GB at 48x48 (docs/performance.md); not saved in checkpoints."""

    def validate(self) -> None:
        """Raise ConfigError naming the first option out of range."""
        check_positive({"--memory.capacity": self.capacity, "--memory.length": self.length})
        check_non_negative({"--memory.frames-mb": self.frames_mb})
        check_choice("--memory.write", self.write, MEMORY_WRITE_RULES)
        if not 0 <= self.forget <= 1:
            raise ConfigError(f"--memory.forget must lie in [0, 1] (got {self.forget})")


#: When training writes the memory banks (MemoryConfig.write).
MEMORY_WRITE_RULES = ("trial", "episode")


#: One block of settings per built-in env (``--gridworld.*``, ``--miniworld.*``, ``--reacher.*``), at the cpu
#: preset's sizes: the env registry's (:data:`failmem.envs.registry.BUILTIN`), each env's settings class and
#: sizes in its own module.
EnvBlocks = registry.settings_class("EnvBlocks", "cpu", "The built-in envs' settings.")


@dataclass
class TrainConfig(EnvBlocks):
    """One training run: an agent trained with PPO over trials on one environment.

    Its field defaults are ``failmem train``'s: the ``cpu`` preset, the memory agent on the gridworld,
    trained by the recovery recipe, and each is set here once (a sub-config's, where it differs from its
    class's default, in its field's factory; each built-in env's settings by its module's spec). Every other
    preset, env, agent and recipe is a named set of fields over these, applied by :func:`preset` (the
    recipe's fields depend on the agent); a config.json written before a field existed reads back with the
    paper's rule for it (:func:`from_dict`). Besides the fields below, one block per built-in env:
    ``gridworld`` (the 2D gridworld), ``miniworld`` (the 3D MiniWorld room), ``reacher`` (the UR5 arm)."""

    env: str = "gridworld"
    """Environment: gridworld, miniworld, reacher, a factory as ``package.module:function``, or the name
    of an entry point of the ``failmem.envs`` group (docs/tasks.md). The presets adapt to it:
    ``--env miniworld`` alone gives the CPU preset of the 3D room."""
    env_workers: int = 0
    """Subprocesses stepping the MiniWorld / reacher envs (0: in the training process)."""
    agent: str = "memory"
    """Agent: memory (the paper's method), snail, snail-cat, ppo-finetune, ppo-finetune-attn, memory-sf,
    memory-sf-mix or rl2 (``failmem.algos.agents.AGENTS`` describes each)."""
    recipe: str = "recovery"
    """The training rule the rule's fields came from (:mod:`failmem.recovery`): ``recovery`` (trained as
    tested, the goal, hit and path heads, the path head distilled into the policy, Adam 5e-4; the default
    where the env offers a teacher), ``label-free`` (the hit and reach heads, no teacher and no hidden label;
    the default of envs without a teacher) or ``paper`` (the paper's rule; the default of ``--preset paper``).
    The fields it sets can still be overridden one by one."""
    train_context: str = RULES["recovery"]["train_context"]
    """What the history core sees in training: ``agent`` (the agent's training rule: the whole trial for
    memory, snail, rl2), ``test`` (the agent's test-time rule: the current episode for the memory agents,
    the trial for snail and rl2), ``trial`` or ``episode``."""
    preset: str = "cpu"
    """The preset these defaults came from (cpu, paper or smoke)."""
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
            num_trials=64, minibatch_trials=16, epochs=3, ent_coef=0.004, reward_scale=0.2, clip_vloss=False,
            **rule_fields("recovery", "ppo"),
        )
    )  # fmt: skip
    """PPO over trials."""
    model: ModelConfig = field(
        default_factory=lambda: ModelConfig(encoder="keypoints", cnn_dim=128, hidden=128, invert=True)
    )
    """Network sizes."""
    memory: MemoryConfig = field(default_factory=lambda: MemoryConfig(**rule_fields("recovery", "memory")))
    """Memory banks."""
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)
    """Test-time fine-tuning of the ppo-finetune agents (the others ignore it)."""
    eval: EvalConfig = field(default_factory=lambda: EvalConfig(context="agent"))
    """The evaluation at the end of training; context ``agent`` takes the agent's own rule."""
    eval_every_steps: int = 1_000_000
    """Also evaluate on --eval-during-tasks tasks of --eval-during-split every this many env steps (0: never)."""
    eval_during_tasks: int = 200
    """Tasks of the evaluations during training (the first of the split)."""
    eval_during_split: str = "val"
    """The split the evaluations during training read: ``val`` (the validation tasks, where the env has them,
    else the test split, said once in the log), so that the test split is read once per finished run, at its
    end; ``test`` (every run before 2026-12-24 read the held-out tasks during training)."""
    checkpoint_every_s: float = 120.0
    """Write checkpoints/latest.pt at most this often (and at the end)."""
    keep_every_steps: int = 1_000_000
    """Also keep a numbered checkpoint every this many env steps (0: never)."""
    log_every_s: float = 30.0
    """Plain log lines (when stdout is not a terminal) at most this often."""

    @property
    def env_config(self):
        """The environment's name and settings, as the env registry takes them (an ``EnvConfig``)."""
        return registry.env_config(self.env, self.env_workers, self)

    def resolved_run_dir(self) -> Path:
        return (
            self.run_dir
            if self.run_dir is not None
            else Path("runs") / f"{self.env}-{self.agent}-{self.preset}-s{self.seed}"
        )


#: Each preset as the fields it sets over TrainConfig's defaults (the ``cpu`` preset), dotted; each built-in
#: env adds its own sizes under the preset (its spec's ``presets``: the gridworld's cells, the room's camera,
#: the pixel envs' CNN). ``paper`` is the paper's settings, its training rule included (:func:`default_recipe`).
PRESETS: dict[str, dict] = {
    "cpu": {},
    "paper": {
        "total_steps": 100_000_000,
        "keep_every_steps": 10_000_000,
        "ppo.num_trials": 48,
        "ppo.minibatch_trials": 12,
        "ppo.epochs": 4,
        "ppo.reward_scale": 1.0,
        "ppo.clip_vloss": True,
        "model.encoder": "impala",
        "model.cnn_dim": 256,
        "model.hidden": 256,
    },
    "smoke": {
        "total_steps": 2 * 4 * 20,
        "ppo.num_trials": 4,
        "ppo.trial_steps": 20,
        "ppo.minibatch_trials": 2,
        "ppo.epochs": 2,
        "ppo.reward_scale": 1.0,
        "ppo.clip_vloss": True,
        "model": ModelConfig(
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
        "eval.tasks": 16,
        "eval.episodes": 3,
        "eval_during_tasks": 8,
        "checkpoint_every_s": 0.0,
        "keep_every_steps": 80,
        "log_every_s": 0.0,
    },
}
#: Earlier preset names: name -> (preset, recipe).
PRESET_ALIASES = {"cpu-paper-rule": ("cpu", "paper")}

TRAIN_CONTEXTS = ("agent", "test", "trial", "episode")
#: ``--eval-during-split``: the validation tasks or the held-out ones.
EVAL_DURING_SPLITS = ("val", "test")
#: The evaluation's context rules at training time (``agent``: the agent's own).
EVAL_CONTEXTS = ("agent", "episode", "trial")


def preset(name: str, env: str = "gridworld", agent: str = "memory", recipe: str | None = None) -> TrainConfig:
    """The preset ``name`` for ``env``, trained by ``recipe`` as far as ``agent`` takes it (None: the
    default, ``recovery`` where the env offers a teacher and the preset is not ``paper``): TrainConfig's
    defaults with, in this order, the preset's fields, every built-in env's settings under the preset, the
    env's own sizes under it (its spec), and the recipe's fields (:func:`failmem.recovery.recipe_fields`);
    where the recipe trains on trials of K episodes, ``ppo.trial_steps`` is K times the env's episode step
    limit. The one place the presets and recipes are applied."""
    from failmem.algos.agents import AGENTS

    name, alias_recipe = PRESET_ALIASES.get(name, (name, None))
    if name not in PRESETS:
        raise ConfigError(f"--preset must be one of {', '.join(PRESETS)} (got {name!r})")
    spec = registry.builtin(env)
    recipe = recipe or alias_recipe or default_recipe(name, env)
    fields = {"env": env, "preset": name, **PRESETS[name]}
    fields |= {s.name: s.settings_at(name) for s in registry.BUILTIN.values()}
    fields |= spec.training_fields(name) if spec is not None else {}
    fields |= recipe_fields(recipe, env, AGENTS.get(agent))
    cfg = with_fields(TrainConfig(), fields)
    limit = registry.episode_limit(env, cfg) if cfg.ppo.trial_episodes else None
    if limit:  # a trial of K episodes takes at most K of the env's longest
        cfg = with_fields(cfg, {"ppo.trial_steps": cfg.ppo.trial_episodes * limit})
    return cfg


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
    if registry.builtin(cfg.env) is not None:
        getattr(cfg, cfg.env).validate()
    check_choice("--preset", cfg.preset, tuple(PRESETS))
    check_recipe(cfg.recipe, cfg.env)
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
    check_choice("--eval-during-split", cfg.eval_during_split, EVAL_DURING_SPLITS)
    check_choice("--eval.context", cfg.eval.context, EVAL_CONTEXTS)
    if cfg.ppo.trial_episodes and spec.banks and spec.memory_input == "concat":
        raise ConfigError(
            f"--ppo.trial-episodes is not supported by --agent {cfg.agent} (its bank is the start of its context, "
            "written at a trial's end); the memory agents and the agents without a bank take it"
        )
    if cfg.ppo.trial_episodes and spec.banks and cfg.memory.write != "episode":
        raise ConfigError(
            f"--ppo.trial-episodes with --agent {cfg.agent} starts each trial's bank empty and writes it as each "
            "episode ends, as at test: it needs --memory.write episode (the recipes recovery and label-free set it)"
        )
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


@dataclass
class _Base:
    """The flags that pick ``failmem train``'s defaults (:func:`preset`), parsed first; every other flag
    then overrides a field of those defaults."""

    preset: str = "cpu"
    env: str = "gridworld"
    agent: str = "memory"
    recipe: str | None = None


def parse_train_config(argv: list[str], prog: str = "failmem train") -> TrainConfig:
    """``failmem train``'s flags: ``--preset NAME`` and ``--recipe RULE`` (for ``--env ENV`` and ``--agent
    AGENT``) pick the defaults (:func:`preset`); every other flag overrides a field. Both passes are tyro's
    parser, so ``--preset=paper`` and ``--preset paper`` mean the same, and the last one given wins."""
    import tyro

    if any(a in ("-h", "--help") for a in argv):  # the help lists every field, with the cpu preset's defaults
        first = _Base()
    else:
        first, _ = tyro.cli(_Base, args=argv, return_unknown_args=True, prog=prog)
    base = preset(first.preset, first.env, first.agent, first.recipe)
    cfg = tyro.cli(TrainConfig, default=base, args=argv, prog=prog, description=(TrainConfig.__doc__ or "").strip())
    return dataclasses.replace(cfg, preset=base.preset)  # an earlier preset's name (PRESET_ALIASES) is its preset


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


#: Options removed on 2026-12-21 (issue 39: no preset, spec or committed result used them, and each measured
#: neutral or worse): (sub-config, field) -> the only value a config.json may still hold.
REMOVED_OPTIONS = {("memory", "cut_is_failure"): False, ("model", "init"): "orthogonal"}


def from_dict(data: dict) -> TrainConfig:
    """Rebuild a TrainConfig from :func:`to_dict`'s output. A field that a config.json written before it
    existed lacks takes the paper's rule's value (every option beyond the paper was added off); an earlier
    preset name maps onto the preset and recipe (PRESET_ALIASES), and a config without ``recipe`` gets the
    one its fields amount to (:func:`failmem.recovery.recipe_of`)."""

    def build(cls, d, base):
        hints = typing.get_type_hints(cls)
        kwargs = {}
        for f in dataclasses.fields(cls):
            if f.name not in d:
                kwargs[f.name] = getattr(base, f.name)
                continue
            value, kind = d[f.name], hints[f.name]
            if dataclasses.is_dataclass(kind) and isinstance(value, dict):
                value = build(kind, value, getattr(base, f.name))
            elif f.name == "run_dir" and value is not None:
                value = Path(value)
            kwargs[f.name] = value
        return cls(**kwargs)

    for (section, name), kept in REMOVED_OPTIONS.items():
        value = data.get(section, {}).get(name, kept)
        if value != kept:
            raise ConfigError(
                f"this run was trained with --{section}.{name.replace('_', '-')} {value}, an option failmem no longer "
                'has (docs/presets.md, "Options removed"); train it with failmem 0.1 of before 2026-12-21'
            )
    # what a config.json lacks it was written without: the paper's rule, and an env's settings class defaults
    classes = {s.name: s.settings() for s in registry.BUILTIN.values()}
    base = with_fields(TrainConfig(), {"recipe": "paper", **recipe_fields("paper", "gridworld"), **classes})
    cfg = build(TrainConfig, data, base)
    if "tc_span" not in data.get("model", {}):  # written before it: SNAIL sized to the trial in every context
        cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, tc_span="trial"))
    if "eval_during_split" not in data:  # written before the validation split: its curves read the test split
        cfg = dataclasses.replace(cfg, eval_during_split="test")
    name, recipe = PRESET_ALIASES.get(cfg.preset, (cfg.preset, None))
    recipe = data.get("recipe") or recipe or recipe_of(cfg.ppo)
    return dataclasses.replace(cfg, preset=name, recipe=recipe)


__all__ = ["MemoryConfig", "PRESETS", "TrainConfig", "from_dict", "preset", "to_dict", "validate"]
