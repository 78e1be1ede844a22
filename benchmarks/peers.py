"""Other libraries' recurrent PPO on failmem's gridworld, beside failmem's agents, at equal env steps.

    pip install -e '.[peers]'
    python benchmarks/peers.py [--steps 300000] [--envs 16] [--tasks 500] [--seed 0] [--peers sb3-lstm]
                               [--failmem memory,snail] [--threads 2] [--out DIR]

Every agent trains for ``--steps`` env steps on the CPU preset's gridworld (16x16x3, 10,000 training
tasks) under the trial protocol (trials of 80 steps on one task, episodes restarting inside them) and is
evaluated with failmem's own protocol on the held-out tasks: 5 episodes per task, success by episode and
the error modes. The peers see a trial through :class:`failmem.envs.trial_wrapper.TrialWrapper` (the
frame, the previous action and reward, the episode start) and keep their recurrent state across a task's
test episodes (like SNAIL and RL²). The peer:

- ``sb3-lstm``: sb3-contrib's RecurrentPPO, ``MultiInputLstmPolicy`` (the frame flattened into an MLP:
  Stable-Baselines3's CNN needs images of 36x36 or more), 80-step rollouts, 4 epochs, the paper's gamma,
  lambda, learning rate and entropy coefficient.

failmem's agents train with ``failmem train --preset cpu`` in a scratch directory. The JSON document has,
per agent, env-steps/s of its training and the evaluation's summary; ``--out DIR`` also writes
``DIR/peers.json`` and ``DIR/peers.md``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TRIAL_STEPS = 80


def grid_config(num_train_tasks: int):
    from failmem.envs.gridworld import GridworldConfig

    return GridworldConfig(cell_px=1, num_train_tasks=num_train_tasks)


def flat_frames(obs: dict) -> dict:
    """The frame as floats in [0, 1], flattened (the MLP policy's input); the other keys unchanged."""
    frame = np.asarray(obs["obs"], np.float32) / 255.0
    return obs | {"obs": frame.reshape(*frame.shape[: frame.ndim - 3], -1)}


def make_peer_env(grid, seed: int):
    import gymnasium as gym

    from failmem.envs.gridworld import GridworldEnv
    from failmem.envs.trial_wrapper import TrialWrapper

    class FlatFrames(gym.ObservationWrapper):
        def __init__(self, env):
            super().__init__(env)
            frame = env.observation_space["obs"]
            size = int(np.prod(frame.shape))
            self.observation_space = gym.spaces.Dict(
                dict(env.observation_space.spaces) | {"obs": gym.spaces.Box(0.0, 1.0, (size,), np.float32)}
            )

        def observation(self, observation):
            return flat_frames(observation)

    def make():
        env = FlatFrames(TrialWrapper(GridworldEnv(**vars(grid)), TRIAL_STEPS))
        env.reset(seed=seed)
        return env

    return make


class SB3Agent:
    """A trained RecurrentPPO as a :class:`failmem.agent.Agent`: the LSTM state spans a task's test episodes."""

    def __init__(self, model, num_envs: int, num_actions: int):
        self.model, self.n, self.num_actions = model, num_envs, num_actions
        self.state, self.first = None, np.ones(num_envs, bool)

    def start(self, task_ids, memory):
        self.state, self.first = None, np.ones(self.n, bool)

    def restart(self, mask, memory, keep_context):
        if not keep_context:
            self.first[mask] = True

    def observe(self, reward, done):
        pass

    def act(self, obs, prev_action, prev_reward, episode_start, info):
        batch = flat_frames(
            {
                "obs": obs,
                "prev_action": np.where(prev_action < 0, self.num_actions, prev_action),
                "prev_reward": np.asarray(prev_reward, np.float32)[:, None],
                "episode_start": episode_start.astype(np.int64),
            }
        )
        actions, self.state = self.model.predict(batch, state=self.state, episode_start=self.first, deterministic=True)
        self.first = np.zeros(self.n, bool)
        return np.asarray(actions, np.int64), {}


def evaluate_peer(model, grid, tasks: int) -> dict:
    from failmem.envs.gridworld import GridworldBatch
    from failmem.eval.protocol import EvalConfig, evaluate

    probe = GridworldBatch(grid, 1)
    n_actions = int(probe.single_action_space.n)
    result = evaluate(
        lambda n: GridworldBatch(grid, n),
        lambda n: SB3Agent(model, n, n_actions),
        EvalConfig(tasks=tasks, episodes=5, context="trial", batch=min(tasks, 100)),
        lambda: [],
        probe.test_tasks,
    )
    return result.summary()


def train_sb3_lstm(steps: int, envs: int, seed: int, grid) -> tuple[object, float]:
    from sb3_contrib import RecurrentPPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv([make_peer_env(grid, seed * 1000 + i) for i in range(envs)])
    model = RecurrentPPO(
        "MultiInputLstmPolicy",
        venv,
        n_steps=TRIAL_STEPS,
        batch_size=envs * TRIAL_STEPS // 4,
        n_epochs=4,
        learning_rate=2.5e-4,
        gamma=0.999,
        gae_lambda=0.95,
        ent_coef=0.004,
        seed=seed,
        device="cpu",
        verbose=0,
    )
    start = time.perf_counter()
    model.learn(total_timesteps=steps)
    return model, time.perf_counter() - start


def train_failmem(agent: str, steps: int, seed: int, tasks: int, threads: int, extra: list[str], tmp: Path) -> dict:
    run_dir = tmp / agent
    cmd = [sys.executable, "-m", "failmem.cli", "train", "--agent", agent, "--seed", str(seed)]
    cmd += ["--run-dir", str(run_dir), "--total-steps", str(steps), "--eval-every-steps", "0"]
    cmd += ["--eval.tasks", str(tasks), "--threads", str(threads), *extra]
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
    import csv

    rows = list(csv.DictReader(open(run_dir / "progress.csv")))
    wall = float(rows[-1]["wall_s"])
    summary = json.loads((run_dir / "eval.json").read_text())
    steps = int(rows[-1]["env_steps"])
    return {"env_steps": steps, "train_s": wall, "env_steps_per_s": steps / wall, "eval": summary}


def markdown(doc: dict) -> str:
    lines = [
        f"Trained for {doc['steps']:,} env steps each on the gridworld of the CPU preset, evaluated on "
        f"{doc['tasks']} held-out tasks (5 episodes, greedy); {doc['date']}, {doc['machine']}.",
        "",
        "| agent | library | env-steps/s | ep 1 | ep 2 | ep 3 | ep 4 | ep 5 | Success | EndDiff | EndSame | NoHit |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, row in doc["agents"].items():
        s = row["eval"]
        eps = " | ".join(f"{x:.3f}" for x in s["success_by_episode"])
        modes = " | ".join(f"{s['error_modes'][m]:.3f}" for m in ("Success", "EndDiff", "EndSame", "NoHit"))
        lines.append(f"| {name} | {row['library']} | {row['env_steps_per_s']:,.0f} | {eps} | {modes} |")
    return "\n".join(lines) + "\n"


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--envs", type=int, default=16, help="parallel trials of the peers")
    parser.add_argument("--tasks", type=int, default=500, help="held-out tasks of the evaluation")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--peers", default="sb3-lstm")
    parser.add_argument("--failmem", default="memory,snail", help="failmem agents to train beside them ('' for none)")
    parser.add_argument("--train-tasks", type=int, default=10_000)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--extra", default="", help="more failmem train flags (e.g. '--preset smoke')")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    import os
    import platform

    import torch

    torch.set_num_threads(args.threads)
    grid = grid_config(args.train_tasks)
    agents = {}
    for peer in [p for p in args.peers.split(",") if p]:
        if peer != "sb3-lstm":
            raise SystemExit(f"--peers: unknown {peer!r}; available: sb3-lstm")
        try:
            model, train_s = train_sb3_lstm(args.steps, args.envs, args.seed, grid)
        except ImportError as err:
            raise SystemExit(f"{peer} needs the peers extra: pip install -e '.[peers]' ({err})") from None
        steps = model.num_timesteps
        agents[peer] = {"library": "sb3-contrib RecurrentPPO", "env_steps": steps, "train_s": train_s,
                        "env_steps_per_s": steps / train_s, "eval": evaluate_peer(model, grid, args.tasks)}  # fmt: skip
        print(json.dumps({peer: {k: v for k, v in agents[peer].items() if k != "eval"}}), file=sys.stderr, flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for agent in [a for a in args.failmem.split(",") if a]:
            row = train_failmem(agent, args.steps, args.seed, args.tasks, args.threads, args.extra.split(), Path(tmp))
            agents[f"failmem {agent}"] = {"library": "failmem", **row}
            print(json.dumps({agent: {k: v for k, v in row.items() if k != "eval"}}), file=sys.stderr, flush=True)
    doc = {
        "date": time.strftime("%Y-%m-%d", time.gmtime()),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {args.threads} torch threads",
        "steps": args.steps,
        "tasks": args.tasks,
        "seed": args.seed,
        "agents": agents,
    }
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "peers.json").write_text(json.dumps(doc, indent=2) + "\n")
        (args.out / "peers.md").write_text(markdown(doc))
    print(json.dumps(doc))


if __name__ == "__main__":
    main()
