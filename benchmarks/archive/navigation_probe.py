"""How many labelled frames does an encoder need to learn the gridworld's navigation? (a diagnostic)

The memory agent must first learn to walk to a block from pixels; RL gets that signal far more sparsely
than supervised learning does, so an encoder that needs many labelled frames here will need many more env
steps in training. This probe trains encoder + MLP head by cross-entropy to imitate the oracle's move
towards the nearest block (any shortest-path move counts as right) on frames of random training tasks with
the agent at a random free cell, and reports the accuracy on held-out tasks after each budget of frames.

    python benchmarks/archive/navigation_probe.py [--encoders small,small-coords,...] [--steps 600] [--threads 1]

With ``--run RUN_DIR`` it instead measures a trained policy on the same question: on 2,000 frames of
held-out tasks (agent at a random free cell, first step of an episode, empty bank), how often its most
probable move is a shortest-path move to the nearest block, and the probability it puts on such moves
(chance: about 0.46).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
from torch.nn import functional as F

from failmem.envs.gridworld import MOVES, GridworldBatch, GridworldConfig, distance_fields
from failmem.models.encoders import make_encoder


def sample(env: GridworldBatch, task_ids: np.ndarray, rng: np.random.Generator):
    """Frames uint8 [M, H, W, 3] with the agent at a random free cell, and the good moves bool [M, 4]."""
    lay = env.tasks.layouts
    size = env.cfg.size
    blocks = lay.blocks[task_ids].astype(np.int64)
    m = len(task_ids)
    cells = rng.integers(0, size, (m, 2))
    on_block = (cells[:, None] == blocks).all(-1).any(1)
    while on_block.any():
        cells[on_block] = rng.integers(0, size, (int(on_block.sum()), 2))
        on_block = (cells[:, None] == blocks).all(-1).any(1)
    fields = distance_fields(blocks, size)  # [M, X, W, W]
    rows = np.arange(m)
    nxt = np.clip(cells[:, None, :] + MOVES[None], 0, size - 1)  # [M, 4, 2]
    cost = fields[
        rows[:, None, None], np.arange(blocks.shape[1])[None, :, None], nxt[:, None, :, 0], nxt[:, None, :, 1]
    ]
    best = cost.min(1)  # [M, 4]: distance to the nearest block after each move
    good = best == best.min(1, keepdims=True)
    return env.render_layout(task_ids, cells), good


def probe(name: str, cfg: GridworldConfig, steps: int, batch: int, seed: int, report_every: int) -> list[dict]:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    env = GridworldBatch(cfg, 1)
    enc_name, _, variant = name.partition("-")
    enc = make_encoder(
        enc_name, env.single_observation_space.shape, 128, bf16=False, chunk=0, coords="coords" in variant, invert=True
    )
    head = torch.nn.Sequential(torch.nn.Linear(enc.out_dim, 128), torch.nn.ReLU(), torch.nn.Linear(128, 4))
    params = list(enc.parameters()) + list(head.parameters())
    opt = torch.optim.Adam(params, lr=1e-3)
    test_obs, test_good = sample(env, rng.choice(env.test_tasks, 2000), rng)
    test_obs, test_good = torch.from_numpy(test_obs), torch.from_numpy(test_good)
    rows, t0 = [], time.perf_counter()
    for step in range(1, steps + 1):
        obs, good = sample(env, rng.choice(env.train_tasks, batch), rng)
        logp = F.log_softmax(head(enc(torch.from_numpy(obs))), -1)
        loss = -torch.logsumexp(logp.masked_fill(~torch.from_numpy(good), -1e9), -1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % report_every == 0:
            with torch.no_grad():
                pred = head(enc(test_obs)).argmax(-1)
            acc = float(test_good[torch.arange(len(pred)), pred].float().mean())
            rows.append(
                dict(
                    encoder=name,
                    frames=step * batch,
                    test_accuracy=round(acc, 4),
                    seconds=round(time.perf_counter() - t0, 1),
                )
            )
            print(json.dumps(rows[-1]), flush=True)
    return rows


def probe_run(run_dir: str, frames: int = 2000, seed: int = 0) -> dict:
    from failmem.algos.agents import agent_spec, make_policy
    from failmem.config import from_dict, train_context
    from failmem.envs.registry import make_env
    from failmem.models.policy import MemoryTensors
    from failmem.runs import find_checkpoint, load_checkpoint

    state = load_checkpoint(find_checkpoint(run_dir))
    cfg = from_dict(state["config"])
    env = make_env(cfg.env_config, 1)
    spec = agent_spec(cfg.agent)
    net = make_policy(
        spec, env, cfg.model, cfg.ppo.trial_steps, cfg.memory.length, cfg.memory.capacity, train_context(cfg)
    )
    net.load_state_dict(state["model"])
    rng = np.random.default_rng(seed)
    obs, good = sample(env, rng.choice(env.test_tasks, frames), rng)
    length, n = cfg.memory.length, cfg.memory.capacity
    empty = MemoryTensors(
        torch.zeros(length, frames, n, *obs.shape[1:], dtype=torch.uint8),
        torch.zeros(length, frames, n, dtype=torch.long),
        torch.zeros(length, frames, n),
        torch.zeros(length, frames, n, dtype=torch.bool),
        torch.zeros(frames, n, dtype=torch.bool),
    )
    with torch.no_grad():
        logits, _ = net(
            torch.from_numpy(obs)[None],
            torch.full((1, frames), -1),
            torch.zeros(1, frames),
            torch.ones(1, frames, dtype=torch.bool),
            [empty] * len(spec.banks),
        )
    p = logits[0].softmax(-1).numpy()
    return dict(
        run=str(run_dir),
        env_steps=state["env_steps"],
        greedy_accuracy=round(float(good[np.arange(frames), p.argmax(-1)].mean()), 4),
        prob_on_good_moves=round(float((p * good).sum(1).mean()), 4),
        chance=round(float(good.mean()), 4),
        mean_action_probs=[round(float(x), 3) for x in p.mean(0)],
    )


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--encoders", default="small,small-coords", help="comma-separated: small, small-coords, impala")
    p.add_argument("--cell-px", type=int, default=1)
    p.add_argument("--num-train-tasks", type=int, default=2000)
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--report-every", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--run", nargs="*", help="measure these trained runs instead of training encoders")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    if a.run:
        for run in a.run:
            print(json.dumps(probe_run(run, seed=a.seed)), flush=True)
        return
    cfg = GridworldConfig(cell_px=a.cell_px, num_train_tasks=a.num_train_tasks)
    for name in a.encoders.split(","):
        probe(name, cfg, a.steps, a.batch, a.seed, a.report_every)


if __name__ == "__main__":
    main()
