"""The catalogue of comparisons: the paper's figures and this project's studies as named specs.

Each :class:`CompareSpec` is a set of variants (an agent and its ``failmem train`` flags) x seeds on one env,
preset and recipe; ``failmem compare --spec NAME`` trains and aggregates it (:mod:`failmem.experiments.compare`,
the engine). Add a comparison by adding an entry to :data:`SPECS`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace


@dataclass(frozen=True)
class Variant:
    """One compared agent: a name, the ``--agent`` and any further ``failmem train`` flags."""

    name: str
    agent: str
    args: tuple[str, ...] = ()
    total_steps: int | None = None
    """This variant's env-step budget; None: the spec's (``--total-steps`` on the command line sets every
    variant's)."""


@dataclass(frozen=True)
class CompareSpec:
    """A comparison: variants x seeds, the same env, preset and env-step budget for all."""

    variants: tuple[Variant, ...]
    seeds: tuple[int, ...] = (0, 1, 2)
    env: str = "gridworld"
    preset: str = "cpu"
    recipe: str = "paper"
    """The training rule of every run (``--recipe``). Every spec measured before 2026-12-21 but
    gridworld-recovery ran on the paper's rule (``--preset cpu-paper-rule`` then): its variants name the
    options beyond the paper they add."""
    total_steps: int = 1_000_000
    eval_every_steps: int = 250_000
    """Held-out evaluations during training (the error modes over training)."""
    eval_during_tasks: int = 200
    eval_tasks: int = 500
    """Held-out tasks of the final evaluation."""
    extra_args: tuple[str, ...] = ()
    """Flags given to every run."""
    description: str = ""
    claims_of: str | None = "memory"
    """The variant whose claims against the baselines (``failmem.report.claims``: C1, C3, C4) go to claims.md;
    None: no claims."""
    claims_against: tuple[str, ...] = ("snail", "rl2")
    """The baselines of those claims, each trained the paper's way like ``claims_of``."""


PAPER_GRIDWORLD = (
    Variant("memory", "memory"),
    Variant("snail", "snail"),
    Variant("snail-cat", "snail-cat"),
    Variant("ppo-finetune", "ppo-finetune"),
    Variant("ppo-finetune-attn", "ppo-finetune-attn"),
    Variant("memory-sf", "memory-sf"),
    Variant("memory-sf-mix", "memory-sf-mix"),
    Variant("rl2", "rl2"),
    Variant("memory-L80", "memory", ("--memory.length", "80")),
)

#: The auxiliary heads of issue 15: the goal's colour from the trunk and the failed block from v_tau.
AUX = ("--ppo.goal-coef", "0.5", "--ppo.hit-coef", "0.5")
#: Training as it is tested (docs/presets.md, "Training beyond the paper").
TESTED = ("--memory.write", "episode", "--train-context", "episode")
#: The CPU preset of the evening of 2026-12-18 (before the distillation), as flags over the paper's rule.
UNTRIED_LR5E4 = (*TESTED, *AUX, "--ppo.path-coef", "0.5", "--ppo.path-target", "untried", "--ppo.lr", "5e-4")

#: Trials shaped like the test protocol: a trial ends after 5 episodes (at most 5 x 80 steps).
K5 = ("--ppo.trial-episodes", "5", "--ppo.trial-steps", "400")
#: Trials of T = 80 steps (the paper's), turned on explicitly where a rule's default is K-episode trials (the
#: label-free rule's since 2026-12-24).
T80 = ("--ppo.trial-episodes", "0", "--ppo.trial-steps", "80")
#: The reach head and its distillation (issue 53): a path head taught by the agent's own walks.
REACH = ("--ppo.reach-coef", "0.5", "--ppo.reach-distil-coef", "0.5")
#: The reach head's discounted relabelling (issue 53): each step weighted 0.9 ** (steps left to its object).
DRW = ("--ppo.reach-discount", "0.9")
#: ... and the reach head reading the current frame only (issue 53): a goal-conditioned walk, GCSL's.
GCSL = (*DRW, "--model.reach-input", "frame")
#: ... and distilled toward the object not shown to fail that the policy follows most (issue 53).
UNTRIED = ("--ppo.reach-target", "untried")
#: A cross-episode first-visit bonus reset per trial, until the trial's first success (issue 53).
NOVEL = ("--ppo.novelty-coef", "0.02")
#: ... turned off: the label-free rule before it took the reach head (2026-12-24), what its first runs trained by.
NOREACH = ("--ppo.reach-coef", "0", "--ppo.reach-distil-coef", "0")
#: SNAIL's dilations sized for the trial's 400 steps although the memory agent's core sees one episode: how the
#: label-free spec's memory-k5 runs were built before --model.tc-span (2026-12-24), kept so that its seeds match.
TC_TRIAL = ("--model.tc-span", "trial")
#: Minibatches of 4 trials (the grid's cpu preset since issue 55), for specs that pin 16 (MEASURED_BEFORE_55).
MB4 = ("--ppo.minibatch-trials", "4")
#: A penalty of 1 on each failure the trial's record shows avoidable (issue 53; from success and hit).
AVOID = ("--ppo.avoidable-penalty", "1.0")
#: The goal head on its hindsight label, the object the trial's first success ended on (the label-free rule
#: sets --ppo.goal-label hindsight; issue 53).
GOAL_HINDSIGHT = ("--ppo.goal-coef", "0.5")
#: The shown head: what the agent was shown about each object, from the trunk (issue 53; from success and hit).
SHOWN = ("--ppo.shown-coef", "0.5")


def _piles(blocks: int, episodes: int) -> CompareSpec:
    """Issue 54 part 3: a grid of ``blocks`` objects tested over ``episodes`` episodes (enough for the oracle
    to reach 1: docs/results/piles-of-failures/), every agent trained on trials shaped like that test, so that
    a context that times out runs to ``80 * episodes`` steps."""
    k = ("--ppo.trial-episodes", str(episodes), "--ppo.trial-steps", str(80 * episodes))
    return CompareSpec(
        (
            Variant(f"memory-k{episodes}", "memory", k),
            Variant(f"snail-k{episodes}", "snail", k),
            Variant(f"rl2-k{episodes}", "rl2", k),
        ),
        recipe="recovery",
        total_steps=6_000_000,
        eval_every_steps=1_000_000,
        extra_args=("--gridworld.num-blocks", str(blocks), "--eval.episodes", str(episodes)),
        description=f"issue 54 part 3: where failures pile up, {blocks} objects and {episodes} test episodes on the "
        f"16x16 grid (the oracle reaches 1 by episode {blocks}); the memory agent (its bank empty at each trial's "
        f"start, as at test), SNAIL and RL² on trials of {episodes} episodes, by the recovery recipe; the cost side "
        "by side: benchmarks/context_cost.py",
        claims_of=f"memory-k{episodes}",
        claims_against=(f"snail-k{episodes}", f"rl2-k{episodes}"),
    )


SPECS: dict[str, CompareSpec] = {
    "gridworld-cpu": CompareSpec(
        PAPER_GRIDWORLD,
        total_steps=3_000_000,
        eval_every_steps=1_000_000,
        description="the paper's Figures 3, 4a, 4b and 6 on the gridworld at the CPU preset "
        "(27 runs of 3M steps, held-out error modes at 1M, 2M and 3M: about 12 hours of this 2-core "
        "machine, two at a time; resumable)",
    ),
    "gridworld-paper": CompareSpec(
        PAPER_GRIDWORLD,
        preset="paper",
        total_steps=100_000_000,
        eval_every_steps=10_000_000,
        description="the paper's gridworld comparison at its own scale: the paper preset (64x64 pixels, "
        "IMPALA-CNN, 40,000 training tasks), 9 agents x 3 seeds, 100M steps each, for a cluster "
        "(--backend ray, docs/scaling.md)",
    ),
    "gridworld-cpu-speed": CompareSpec(
        (Variant("memory", "memory"), Variant("snail", "snail")),
        total_steps=3_000_000,
        eval_every_steps=1_000_000,
        description="the learning check of the faster training loop (docs/performance.md): the memory agent "
        "with 3 seeds and SNAIL with seed 0 at the CPU preset, 3M steps, against gridworld-cpu's runs "
        "(run with --variants memory --seeds 0,1,2 and --variants snail --seeds 0)",
    ),
    "gridworld-8x8": CompareSpec(
        (
            Variant("memory", "memory"),
            Variant("memory-tested", "memory", TESTED),
            Variant("snail", "snail"),
            Variant("rl2", "rl2"),  # issue 15, part 2: memory against SNAIL and RL^2, each the paper's way
            Variant(
                "memory-tested-aux",
                "memory",
                (*TESTED, *AUX),
            ),
            Variant("memory-aux", "memory", AUX),
            Variant(
                "memory-tested-hit",
                "memory",
                (*TESTED, "--ppo.hit-coef", "0.5"),
            ),
            Variant(
                "memory-tested-aux-lr5e-4",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4"),
            ),
            Variant(
                "memory-tested-aux-lr5e-4-path",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4", "--ppo.path-coef", "0.5"),
            ),
            Variant(
                "memory-tested-aux-lr5e-4-anneal",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4", "--ppo.anneal-lr"),
            ),
            Variant(
                "memory-tested-aux-lr5e-4-10M",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4"),
                total_steps=10_000_000,
            ),
            Variant(
                "memory-tested-aux-lr5e-4-trunk2",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4", "--model.trunk-layers", "2"),
            ),
            Variant(
                "memory-tested-aux-lr5e-4-trunk2-anneal-10M",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4", "--model.trunk-layers", "2", "--ppo.anneal-lr"),
                total_steps=10_000_000,
            ),
            Variant(
                "memory-tested-aux-lr5e-4-film",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4", "--model.read-film"),
            ),
            Variant(
                "memory-tested-aux-lr5e-4-forget0.25",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4", "--memory.forget", "0.25"),
            ),
            Variant(
                "memory-tested-aux-lr5e-4-forget0.1",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4", "--memory.forget", "0.1"),
            ),
            Variant(
                "memory-tested-aux-lr5e-4-gamma0.99",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4", "--ppo.gamma", "0.99"),
            ),
            Variant(
                "memory-tested-aux-lr1e-3",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "1e-3"),
            ),
            Variant(
                "memory-tested-aux-lr1e-3-pool",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "1e-3", "--model.read-pool", "max"),
            ),
        ),
        total_steps=5_000_000,
        eval_every_steps=1_000_000,
        extra_args=("--gridworld.size", "8"),
        description="the ladder's first rung of the paper's central result (issue 15): the 8x8 grid with 3 "
        "blocks, the memory agent trained by the paper's rule and as it is tested, against SNAIL, 5M steps",
    ),
    "gridworld-cpu-tested": CompareSpec(
        (
            Variant("memory", "memory"),
            Variant(
                "memory-tested-aux",
                "memory",
                (*TESTED, *AUX),
            ),
            Variant(
                "memory-tested-aux-lr1e-3",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "1e-3"),
            ),
            Variant(
                "memory-tested-aux-lr5e-4",
                "memory",
                (*TESTED, *AUX, "--ppo.lr", "5e-4"),
            ),
            Variant(
                "memory-tested-aux-gamma0.99",
                "memory",
                (*TESTED, *AUX, "--ppo.gamma", "0.99"),
            ),
            Variant(
                "memory-tested-aux-path",
                "memory",
                (*TESTED, *AUX, "--ppo.path-coef", "0.5"),
            ),
            Variant(  # the CPU preset with 2 optimiser epochs instead of 3: a faster loop, is it as good?
                "memory-tested-aux-path-epochs2",
                "memory",
                (*TESTED, *AUX, "--ppo.path-coef", "0.5", "--ppo.epochs", "2"),
            ),
            Variant(  # the CPU preset with the path head weighted 1.0 instead of 0.5
                "memory-tested-aux-path1",
                "memory",
                (*TESTED, *AUX, "--ppo.path-coef", "1.0"),
            ),
            Variant(  # the CPU preset with the learning rate 5e-4 (8x8's) instead of 2.5e-4
                "memory-tested-aux-path-lr5e-4",
                "memory",
                (*TESTED, *AUX, "--ppo.path-coef", "0.5", "--ppo.lr", "5e-4"),
            ),
            Variant(  # the CPU preset with the path head's label the oracle's move (the nearest untried block)
                "memory-tested-aux-untried",
                "memory",
                (*TESTED, *AUX, "--ppo.path-coef", "0.5", "--ppo.path-target", "untried"),
            ),
            Variant(  # lr 5e-4 with the path head's label the oracle's move (the default until the distillation)
                "memory-tested-aux-untried-lr5e-4",
                "memory",
                UNTRIED_LR5E4,
            ),
            Variant(  # the default since 2026-12-18 (night): the path head distilled into the policy (KL weight 0.5)
                "memory-tested-aux-untried-lr5e-4-distil0.5",
                "memory",
                (*UNTRIED_LR5E4, "--ppo.distil-coef", "0.5"),
            ),
        ),
        total_steps=6_000_000,
        eval_every_steps=1_000_000,
        description="issue 15 on the 16x16 grid at the CPU preset's budget (6M steps): the memory agent trained "
        "by the paper's rule against trained as it is tested with the auxiliary heads (goal, hit and, in the "
        "-path and -untried variants, a path head: the way to the goal, or in -untried the oracle's move to the "
        "nearest block not shown to be a trap; memory-tested-aux-untried-lr5e-4-distil0.5, which also distils the path "
        "head into the policy, is the default `failmem train`)",
    ),
    "gridworld-recovery": CompareSpec(
        (
            Variant("memory", "memory"),  # the default `failmem train`
            Variant("snail", "snail"),
            Variant("rl2", "rl2"),
            Variant("snail-cat", "snail-cat"),
            Variant("memory-nogoal", "memory", ("--ppo.goal-coef", "0")),
            # Trained on trials shaped like their test: 5 episodes (up to 400 steps) instead of 80 steps.
            Variant("snail-k5", "snail", K5),
            Variant("rl2-k5", "rl2", K5),
            # issue 54: the memory agent on trials shaped like its test (each trial's bank empty at its start).
            Variant("memory-k5", "memory", K5),
        ),
        recipe="recovery",
        total_steps=6_000_000,
        eval_every_steps=1_000_000,
        description="issue 37: who recovers on the 16x16 grid at the default's sizes and 6M steps when every "
        "agent gets the recovery recipe (failmem.recovery) as far as it applies: "
        "memory (the default) gets all of it; snail and rl2 get the goal head, the path head (the oracle's move "
        "given the trial's own failures, which their context holds), its distillation into the policy, lr 5e-4 and "
        "their test context (the whole trial: the same as the paper's), but no hit head and no bank writes (no "
        "memory reader, no bank); snail-cat gets the goal and path heads, the distillation and lr 5e-4, but keeps "
        "the paper's context and bank rule (its bank is the start of its context, which a per-episode context or "
        "per-episode bank writes would cut) and has no hit head (no reader); memory-nogoal is the default without "
        "the goal head, the only label computed from hidden state; snail-k5 and rl2-k5 are snail and rl2 trained "
        "on trials shaped like their test, 5 episodes of up to 80 steps each (--ppo.trial-episodes 5); memory-k5 "
        "is the memory agent so (issue 54): each trial's bank starts empty and takes the trial's failures",
        claims_against=("snail", "rl2", "rl2-k5", "snail-k5", "snail-cat"),
    ),
    "label-free": CompareSpec(
        (
            # The rule without the reach head (what it was until 2026-12-24) ...
            Variant("memory", "memory", (*T80, *NOREACH)),
            Variant("snail", "snail", (*T80, *NOREACH)),
            Variant("rl2", "rl2", (*T80, *NOREACH)),
            Variant("snail-k5", "snail", (*K5, *NOREACH)),
            Variant("rl2-k5", "rl2", (*K5, *NOREACH)),
            Variant("memory-k5", "memory", (*K5, *NOREACH, *TC_TRIAL)),
            # candidate signals (issue 53 part 3), each that rule plus one part that needs no label:
            # the goal head on its hindsight label (the object the trial's success ended on) ...
            Variant("snail-k5-goal", "snail", (*K5, *NOREACH, *GOAL_HINDSIGHT)),
            # ... and a penalty on each failure the trial's record shows avoidable (from success and hit).
            Variant("snail-k5-avoid", "snail", (*K5, *NOREACH, *AVOID)),
            Variant("memory-k5-avoid", "memory", (*K5, *NOREACH, *TC_TRIAL, *AVOID)),
            # ... and the reach head: each walk relabelled by the object it ended on, distilled into the policy
            # where the record leaves one object (the label-free stand-in for the teacher's path head); the rule
            # itself since 2026-12-24, named here as before.
            Variant("snail-k5-reach", "snail", (*K5, *REACH)),
            Variant("memory-k5-reach", "memory", (*K5, *REACH, *TC_TRIAL)),
            Variant("rl2-k5-reach", "rl2", (*K5, *REACH)),
            # ... distilled only where the traps shown leave one object before the goal is found (SNAIL's record
            # is its trial, successes included; the memory agent's is its bank of failures, for which the
            # option changes nothing: docs/results/label-free.md)
            Variant("snail-k5-elim", "snail", (*K5, *REACH, "--ppo.reach-target", "eliminated")),
            Variant("memory-reach", "memory", (*T80, *REACH)),
            # ... the reach head taught the quicker of the agent's walks (discounted relabelling, 0.9 per step
            # left to the object: --ppo.reach-discount), where the memory agent's breakdown showed its walks
            # to a named object 2.4x the shortest
            Variant("snail-k5-elim-drw", "snail", (*K5, *REACH, *DRW, "--ppo.reach-target", "eliminated")),
            Variant("memory-k5-reach-drw", "memory", (*K5, *REACH, *DRW, *TC_TRIAL)),
            # ... and the reach head on the current frame alone (--model.reach-input frame), so that it cannot copy
            # the policy's intent from the history (on the trunk it predicted the move taken 94% of the time and
            # its distillation's KL stayed 0.001-0.004): GCSL's pi(a | s, g), with the discounted relabelling
            Variant("snail-k5-elim-gcsl", "snail", (*K5, *REACH, *GCSL, "--ppo.reach-target", "eliminated")),
            Variant("memory-k5-reach-gcsl", "memory", (*K5, *REACH, *GCSL, *TC_TRIAL)),
            # ... the frame head as the teacher of the oracle's rule (--ppo.reach-target untried): at every step,
            # toward the object not shown to fail whose walk the policy follows most (the frame head's top move
            # toward each object started a shortest walk to it at 85-91% of the steps at 2.3M, the trunk head's
            # at 54-58%, one at random 46%: docs/results/label-free.md), its distribution as it is and sharpened
            # (--ppo.reach-temperature 0.5)
            Variant("snail-k5-untried", "snail", (*K5, *REACH, *GCSL, *UNTRIED)),
            Variant("snail-k5-untried-t05", "snail", (*K5, *REACH, *GCSL, *UNTRIED, "--ppo.reach-temperature", "0.5")),
            Variant("memory-k5-untried", "memory", (*K5, *REACH, *GCSL, *UNTRIED, *TC_TRIAL)),
            Variant("rl2-k5-untried", "rl2", (*K5, *REACH, *GCSL, *UNTRIED)),
            # ... toward the mean of the walks to every object not shown to fail (--ppo.reach-choice mix): with
            # "follow" SNAIL chose one object per task and kept walking there (EndSame 0.47 at 2M)
            Variant("snail-k5-untried-mix", "snail", (*K5, *REACH, *GCSL, *UNTRIED, "--ppo.reach-choice", "mix")),
            Variant(
                "memory-k5-untried-mix",
                "memory",
                (*K5, *REACH, *GCSL, *UNTRIED, "--ppo.reach-choice", "mix", *TC_TRIAL),
            ),
            # ... toward the untried object a steps head (log(1 + steps each walk took), the same relabelled
            # episodes) puts nearest (--ppo.reach-choice near): the oracle's rule from the agent's own walks
            Variant("snail-k5-untried-near", "snail", (*K5, *REACH, *GCSL, *UNTRIED, "--ppo.reach-choice", "near")),
            Variant(
                "memory-k5-untried-near",
                "memory",
                (*K5, *REACH, *GCSL, *UNTRIED, "--ppo.reach-choice", "near", *TC_TRIAL),
            ),
            # ... and a cross-episode novelty bonus reset per trial (--ppo.novelty-coef: 0.02 for each step onto a
            # frame the trial has not shown, in episodes that end on an object, until the trial's first success):
            # exploration toward where the trial's earlier episodes did not go, whatever the policy follows (the
            # distillations above narrowed the policy, whose walks the reach head then learnt)
            Variant("snail-k5-elim-novel", "snail", (*K5, *REACH, "--ppo.reach-target", "eliminated", *NOVEL)),
            # ... and minibatches of 4 trials (48 Adam steps a rollout, not 12: what moved the teacher's recipe in
            # issue 55, whose supervised heads were starved; this spec pins 16 for the runs above)
            Variant("snail-k5-elim-mb4", "snail", (*K5, *REACH, "--ppo.reach-target", "eliminated", *MB4)),
            Variant("memory-k5-reach-mb4", "memory", (*K5, *REACH, *TC_TRIAL, *MB4)),
            # ... and the avoidable-failure penalty on it: in minibatches of 4 the memory agent still repeated one
            # trap over all five episodes in 17.5% of the validation tasks (seed 1 at 5M), where its bank names
            # the trap; the reach distillation and the penalty on timeouts leave "touch nothing" no way out
            Variant("memory-k5-reach-mb4-avoid", "memory", (*K5, *REACH, *TC_TRIAL, *MB4, *AVOID)),
            # ... and the frame head toward the mean of the walks to every object the bank has not shown to fail
            # (the trunk head's distillation KL stayed at 0.001 through the mb4 runs: it copies the policy; the
            # probe read each stored trap avoided only half-way)
            Variant(
                "memory-k5-untried-mix-mb4",
                "memory",
                (*K5, *REACH, *GCSL, *UNTRIED, "--ppo.reach-choice", "mix", *TC_TRIAL, *MB4),
            ),
            # ... and the goal head on its hindsight label (the object the trial's success ended on) beside the
            # reach head: a belief "which object is the goal given the bank" for the trunk, the teacher recipe's
            # goal head without the hidden goal (without the reach head it kept SNAIL from learning to walk)
            Variant("memory-k5-reach-mb4-goal", "memory", (*K5, *REACH, *TC_TRIAL, *MB4, *GOAL_HINDSIGHT)),
            # ... and the rule on the recovery recipe's trial shape (80-step trials, each training task's bank kept
            # across its visits), where a bank that already names both traps is common in training, not only in
            # a 5-episode trial's third episode: the grid's default trial shape with nothing from its teacher
            Variant("memory-reach-mb4", "memory", (*T80, *REACH, *MB4)),
            # ... and the shown head on the trunk beside the reach head: what the bank shows about each object
            # (a failure on it or nothing), the goal head's observable half; the probe read each stored trap
            # avoided only half-way, and nothing dense asked the trunk the policy reads to carry the bank
            Variant("memory-k5-reach-mb4-shown", "memory", (*K5, *REACH, *TC_TRIAL, *MB4, *SHOWN)),
        ),
        recipe="label-free",
        total_steps=6_000_000,
        eval_every_steps=1_000_000,
        description="issue 53: who recovers on the 16x16 grid at 6M steps when nothing is labelled by a teacher or by "
        "hidden state (--recipe label-free, failmem.recovery): trained as tested, the hit head (agents with a"
        " reader), lr 5e-4, and since 2026-12-24 the reach head (the variants without -reach turn it off, as "
        "the rule was when they ran; memory-reach is the default agent by the rule); snail-k5, rl2-k5 and "
        "memory-k5 on trials shaped like their test (5 episodes; memory-k5's bank empty at each trial's "
        "start); snail-k5-goal adds the goal head on its hindsight label (the object the trial's success "
        "ended on), snail-k5-avoid and memory-k5-avoid a penalty of 1 on each failure the trial's record "
        "shows avoidable (a timeout, a trap shown before, a failure after the goal was found); "
        "snail-k5-reach, memory-k5-reach and rl2-k5-reach the reach head (the move taken at each step of a "
        "walk, given the object the walk ended on) distilled into the policy where the record leaves one "
        "object not shown to fail; the -mb4 variants in minibatches of 4 trials (the rest pin 16), -mb4-avoid "
        "with the avoidable-failure penalty, memory-k5-untried-mix-mb4 the frame head distilled toward every object "
        "the bank leaves, memory-k5-reach-mb4-goal the goal head on its hindsight label beside the reach head, "
        "memory-reach-mb4 the rule on 80-step trials, memory-k5-reach-mb4-shown the shown head (what the bank "
        "shows about each object, from the trunk) beside the reach head",
        claims_against=("snail", "rl2", "snail-k5", "rl2-k5"),
    ),
    **{f"piles-of-failures-{blocks}": _piles(blocks, episodes) for blocks, episodes in ((5, 6), (8, 10))},
    "smoke": CompareSpec(
        (
            Variant("memory", "memory"),
            Variant("snail", "snail"),
            Variant("memory-L20", "memory", ("--memory.length", "20")),
        ),
        seeds=(0, 1),
        preset="smoke",
        total_steps=160,
        eval_every_steps=80,
        eval_during_tasks=8,
        eval_tasks=16,
        description="a tiny comparison that checks the pipeline in seconds",
    ),
}

#: The gridworld's cpu preset trained on minibatches of 16 trials until 2026-12-25, when issue 55 made them 4
#: (docs/presets.md, "The default since 2026-12-25"). The specs measured before keep 16, so that their figures
#: reproduce as they were run; a spec added since takes the preset's.
CPU_MINIBATCH_BEFORE_55 = ("--ppo.minibatch-trials", "16")
MEASURED_BEFORE_55 = (
    "gridworld-cpu",
    "gridworld-cpu-speed",
    "gridworld-8x8",
    "gridworld-cpu-tested",
    "gridworld-recovery",
    "label-free",
)  # the piles-of-failures specs ran no agent before 2026-12-25: they take the preset's minibatches of 4
for _name in MEASURED_BEFORE_55:
    SPECS[_name] = replace(SPECS[_name], extra_args=(*CPU_MINIBATCH_BEFORE_55, *SPECS[_name].extra_args))
