"""Does the path head know a better walk than the policy takes? (a diagnostic for issue 15)

    python benchmarks/act_by_head.py RUN_DIR [--tasks 500] [--threads 1] [--out act_by_head.json]

The evaluation protocol (``failmem eval``: 5 episodes on held-out tasks, an empty bank at the start, greedy
actions) on a run's latest weights three ways, each acting by the argmax of other logits from one trunk h:

- ``policy``: the policy's logits, as trained (the same figures as ``failmem eval RUN_DIR``);
- ``path``: the path head's (``--ppo.path-coef``), trained on the privileged label "which moves start a
  shortest walk to the goal" but computed from the trunk alone, so a policy a deployed agent could run;
- ``both``: the sum of the two heads' log-probabilities.

``path`` well above ``policy`` means the trunk knows the way and the policy head does not follow it (a
reading-out problem: more weight on the path head, or distilling it into the policy, would help); ``path``
near ``policy`` means both read the same trunk as well as it allows, and what limits the walk is the trunk's
features. Needs a run trained with the path head. Prints one JSON object.
"""

from __future__ import annotations

import types

import torch
from run_cli import emit, parse, run_parser

from failmem.config import eval_context
from failmem.eval.policy import evaluate_policy
from failmem.report.trained import load_run

MODES = ("policy", "path", "both")


def act_by(net, mode: str) -> None:
    """Make ``net`` (a TrialPolicy with a path head) act by ``mode``'s logits; values and the trunk unchanged."""
    heads = type(net)._heads

    def _heads(self, feats, v_o, trajs, masks, trace=None):
        logits, values, h = heads(self, feats, v_o, trajs, masks, trace)
        if mode == "path":
            logits = self.recovery.path(h)
        elif mode == "both":
            logits = torch.log_softmax(logits.float(), -1) + torch.log_softmax(self.recovery.path(h).float(), -1)
        return logits, values, h

    net._heads = types.MethodType(_heads, net)


def main():
    args = parse(run_parser(__doc__, tasks=500))
    cfg, net, env, state, _ = load_run(args.run_dir, "cpu")
    if net.recovery.path is None:
        raise SystemExit(f"{args.run_dir} was trained without the path head (--ppo.path-coef 0): nothing to act by")
    if args.tasks < 1 or args.tasks > len(env.test_tasks):
        raise SystemExit(f"--tasks must be between 1 and {len(env.test_tasks)} (got {args.tasks})")
    out = {"run": str(args.run_dir), "tasks": args.tasks, "env_steps": state["env_steps"]}
    for mode in MODES:
        act_by(net, mode)  # replaces the previous mode's swap: each wraps the class's own _heads
        s = evaluate_policy(cfg, net, args.tasks, 5, eval_context(cfg), env.test_tasks)
        out[mode] = {k: s[k] for k in ("success_by_episode", "success_by_episode_ci95", "error_modes")}
    emit(out, args.out)


if __name__ == "__main__":
    main()
