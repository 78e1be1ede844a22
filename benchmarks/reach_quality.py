"""Is a run's reach head a "walk to object j" skill? (a diagnostic for issue 53)

    python benchmarks/reach_quality.py RUN_DIR [--threads 1] [--out reach_quality.json]

Rolls out one training rollout of the run's latest weights as training would (sampled moves, training tasks)
and scores, at every step inside a trial and off the objects, the reach head's logits toward each object j
(``--ppo.reach-coef``: taught by the agent's own walks, each relabelled by the object it ended on) against the
gridworld's shortest walks to j (``Teacher.untried_moves`` shown j as the goal: privileged, used here only to
score; the run never saw it):

- ``top_move_optimal``: how often the head's top move toward j starts a shortest walk to j;
- ``prob_on_optimal``: the head's probability on those moves;
- ``at_random``: the share of moves that do (a head that knows nothing);
- ``confident``: for each threshold, the share of steps whose top move has at least that probability
  (``coverage``) and how often such a top move is optimal (``precision``).

A head on the trunk that copies the policy's intent scores near ``at_random`` (the policy walks wherever it
walks, and the head names that move for every j); a skill scores near 1. Also the policy's own top move
toward the task's goal. Needs a gridworld run with the reach head. Prints one JSON object.
"""

from __future__ import annotations

import numpy as np
import torch
from run_cli import emit, parse, run_parser

THRESHOLDS = (0.4, 0.5, 0.6, 0.7, 0.8)


def score(logits: torch.Tensor, moves: np.ndarray, keep: np.ndarray) -> dict:
    """Scores of logits [T, B, A] against the optimal moves bool [T, B, A] over the steps ``keep`` bool
    [T, B] (where some move is optimal)."""
    keep = keep & moves.any(-1)
    prob = torch.softmax(logits.float(), -1).numpy()
    top = prob.argmax(-1)
    hit = np.take_along_axis(moves, top[..., None], -1)[..., 0]
    sure = prob.max(-1)
    confident = {}
    for tau in THRESHOLDS:
        gate = keep & (sure >= tau)
        confident[str(tau)] = {"coverage": float(gate.sum() / max(keep.sum(), 1)),
                               "precision": float(hit[gate].mean()) if gate.any() else None}  # fmt: skip
    return {
        "steps": int(keep.sum()),
        "top_move_optimal": float(hit[keep].mean()),
        "prob_on_optimal": float((prob * moves).sum(-1)[keep].mean()),
        "at_random": float((moves.sum(-1) / moves.shape[-1])[keep].mean()),
        "confident": confident,
    }


def main():
    args = parse(run_parser(__doc__))
    from failmem.algos.labels import goal_shown
    from failmem.train import trainer_from_run

    trainer = trainer_from_run(args.run_dir, device="cpu")
    if trainer.net.recovery.reach is None:
        raise SystemExit(f"{args.run_dir} was trained without the reach head (--ppo.reach-coef 0): nothing to score")
    env = trainer.env
    if not callable(getattr(env, "untried_moves", None)):
        raise SystemExit(f"{trainer.cfg.env} has no teacher to score the reach head against")
    batch = trainer.collect()
    data = trainer.rollout_tensors(batch)
    with torch.no_grad():
        out = trainer.net(data.obs, data.prev_actions, data.prev_rewards, data.episode_start, data.memory,
                          frames=data.frames, aux=True)  # fmt: skip
    logits, reach = out[0], out[2]["reach"]
    keep = np.ones(logits.shape[:2], bool) if batch.valid is None else batch.valid
    result = {"run": str(args.run_dir), "env_steps": trainer.env_steps,
              "reach_input": trainer.cfg.model.reach_input, "objects": {}}  # fmt: skip
    for j in range(env.num_objects):
        moves = env.untried_moves(
            batch.task_ids, batch.states, goal_shown(np.full(len(batch.task_ids), j), env.num_objects)
        )
        result["objects"][str(j)] = score(reach[:, :, j], moves, keep)
    to_goal = env.untried_moves(batch.task_ids, batch.states, goal_shown(batch.goal, env.num_objects))
    result["policy_toward_goal"] = score(logits, to_goal, keep)
    emit(result, args.out, indent=1)


if __name__ == "__main__":
    main()
