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
  arm: its spec's ``recipe_exceptions``, :data:`failmem.envs.ur5_reacher.SPEC`);
- Adam's rate twice the paper's (5e-4).

This module holds the rules (:data:`RULES`, :func:`recipe_fields`): the config layer. The heads are
:mod:`failmem.models.heads`, their labels :mod:`failmem.algos.labels`, their losses
:mod:`failmem.algos.losses`.
"""

from __future__ import annotations

import dataclasses

from failmem.envs.base import TEACHER_METHOD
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
        "ppo.reach_coef": 0.0,
        "ppo.reach_distil_coef": 0.0,
        "ppo.trial_episodes": 0,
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
        "ppo.reach_coef": 0.0,
        "ppo.reach_distil_coef": 0.0,
        "ppo.trial_episodes": 0,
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
        # the reach head, the label-free stand-in for the path head: without it the memory agent did not learn
        # to walk (NoHit 0.87 at 2M), with it 0.636 by the third episode at 6M (docs/results/label-free.md)
        "ppo.reach_coef": 0.5,
        "ppo.reach_distil_coef": 0.5,
        # trials shaped like the test (5 episodes, each at most the env's step limit: config.preset sets
        # --ppo.trial-steps): on the corridor 0.995 by the third episode in 300k steps against 0.28 on 80-step
        # trials; every grid result of the rule used them (docs/results/label-free.md)
        "ppo.trial_episodes": 5,
        "ppo.lr": 5e-4,
    },
}


def rule_fields(recipe: str, section: str) -> dict:
    """The fields of one sub-config (``ppo``, ``memory``) that ``recipe`` sets, by field name."""
    head = section + "."
    return {k[len(head) :]: v for k, v in RULES[recipe].items() if k.startswith(head)}


#: The log line of a run on an env without a teacher (the rule it trains by instead of the recovery recipe).
NO_TEACHER = (
    "--env {env} offers no teacher (the scripted oracle's move, untried_moves), so it trains by the {rule} rule "
    "(label-free: what needs no teacher and no hidden label); to offer one, pass GymTaskAdapter(..., teacher=fn) "
    "(docs/tasks.md)"
)


def env_offers_teacher(env_name: str) -> bool:
    """Whether the env ``env_name`` offers the path head's labels (the recovery recipe's teacher): a built-in
    env's spec says; any other env is built once, one copy, and asked
    (:func:`failmem.envs.registry.user_env_facts`; False where it cannot be loaded or built: config.validate
    names why)."""
    from failmem.envs.registry import builtin, user_env_facts

    spec = builtin(env_name)
    if spec is not None:
        return spec.teacher
    facts = user_env_facts(env_name)
    return bool(facts and facts["teacher"])


def default_recipe(preset: str, env_name: str) -> str:
    """``recovery`` where the env offers a teacher, else ``label-free`` (the best rule without one measured:
    docs/results/label-free.md); the ``paper`` preset is the paper's setting throughout, its rule included."""
    if preset == "paper":
        return "paper"
    return "recovery" if env_offers_teacher(env_name) else "label-free"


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


def recipe_fields(recipe: str, env: str, spec=None) -> dict:
    """The fields (dotted) that training by ``recipe`` sets on ``env``: every field of :data:`RULES` at the
    recipe's value where the agent (``spec``, its :class:`failmem.algos.agents.AgentSpec`) takes it, else at
    the paper's. The hit head needs a memory reader (stored episodes to label) and writing the bank each
    episode only matters with one; an agent whose bank is the start of its context (snail-cat) keeps the
    paper's context, bank rule and trials, which it requires (``config.validate``); a built-in env leaves out what
    its spec's ``recipe_exceptions`` list (the arm's distillation). ``spec`` None (an unknown agent name)
    takes everything (validate names it). :func:`failmem.config.preset` applies them."""
    from failmem.envs.registry import builtin

    check_recipe(recipe, env)
    reader = spec is None or spec.has_reader
    prefix = spec is not None and spec.memory_input == "concat"
    untaken = set() if reader else {"ppo.hit_coef", "memory.write"}
    if prefix:
        untaken |= {"train_context", "memory.write", "ppo.trial_episodes"}
    values = {k: RULES["paper" if k in untaken else recipe][k] for k in RULES[recipe]}
    env_spec = builtin(env)
    if env_spec is not None:
        values |= env_spec.recipe_exceptions.get(recipe, {})
    return {"recipe": recipe, **values}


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
