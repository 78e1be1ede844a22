"""Every agent of ``failmem train --agent``: trains and evaluates through the CLI at smoke size; the
PPO-finetune agents' test-time fine-tuning."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from conftest import run_cli

from failmem.algos.agents import AGENTS, NetAgent
from failmem.algos.finetune import FinetuneAgent, FinetuneConfig, episode_tensors
from failmem.config import preset
from failmem.envs.registry import make_env
from failmem.eval.policy import evaluate_policy
from failmem.eval.protocol import EvalConfig, evaluate
from failmem.train import Trainer

cli = run_cli


@pytest.mark.parametrize("agent", [a for a in AGENTS if a != "memory"])  # memory: tests/test_train.py
def test_every_agent_trains_and_evaluates_through_the_cli(tmp_path, agent):
    run_dir = tmp_path / agent
    cli("train", "--preset", "smoke", "--agent", agent, "--run-dir", str(run_dir), "--threads", "1")
    saved = json.loads((run_dir / "eval.json").read_text())
    again = json.loads(cli("eval", str(run_dir), "--tasks", "16", "--episodes", "3", "--threads", "1", "--json").stdout)
    assert again["agent"] == agent and again["context"] == AGENTS[agent].eval_context
    assert again["success_by_episode"] == saved["success_by_episode"]  # greedy evaluation is deterministic
    config = json.loads((run_dir / "config.json").read_text())
    assert config["agent"] == agent


def test_memory_length_is_an_option_of_the_memory_agents(tmp_path):
    cfg = replace(preset("smoke", agent="memory-sf"), run_dir=tmp_path / "l20", threads=1, agent="memory-sf")
    cfg = replace(cfg, memory=replace(cfg.memory, length=20), total_steps=80)
    trainer = Trainer(cfg, quiet=True)
    trainer.run()
    assert all(bank.length == 20 for bank in trainer.banks) and len(trainer.banks) == 2
    assert trainer.net.memory.readers[0].length == 20


def _finetune_setup(tmp_path):
    cfg = replace(preset("smoke", agent="ppo-finetune"), run_dir=tmp_path / "ft", threads=1, agent="ppo-finetune")
    cfg = replace(cfg, total_steps=80)
    trainer = Trainer(cfg, quiet=True)
    trainer.run()
    return cfg, trainer.net


def _run(cfg, net, make_agent, tasks=6):
    env = make_env(cfg.env_config, tasks)
    ecfg = EvalConfig(tasks=tasks, episodes=3, context="episode", batch=tasks)
    return evaluate(lambda n: make_env(cfg.env_config, n), make_agent, ecfg, lambda: [], env.test_tasks)


def test_finetuning_adapts_a_copy_per_task_and_leaves_the_trained_policy_alone(tmp_path):
    cfg, net = _finetune_setup(tmp_path)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    agents = []

    def make(n):
        agents.append(FinetuneAgent(net, n, 80, FinetuneConfig(lr=1e-2), 0.999, 0.95, 0.2, deterministic=True))
        return agents[-1]

    _run(cfg, net, make)
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())
    own = agents[0].own
    assert sorted(own) == list(range(6))  # every task's first episode ended, so every task has its copy
    first = [dict(a.net.named_parameters())["pi.weight"] for a in own.values()]
    assert all(not torch.equal(w, net.pi.weight) for w in first)
    assert not torch.equal(first[0], first[1])  # separately for every task


def test_finetuning_with_a_zero_learning_rate_is_the_plain_policy(tmp_path):
    cfg, net = _finetune_setup(tmp_path)
    plain = _run(cfg, net, lambda n: NetAgent(net, n, 80, deterministic=True))
    tuned = _run(
        cfg, net, lambda n: FinetuneAgent(net, n, 80, FinetuneConfig(lr=0.0), 0.999, 0.95, 0.2, deterministic=True)
    )
    assert np.array_equal(plain.success, tuned.success) and np.array_equal(plain.lengths, tuned.lengths)
    assert np.allclose(plain.returns, tuned.returns)


def test_evaluate_policy_fine_tunes_the_finetune_agents(tmp_path, monkeypatch):
    cfg, net = _finetune_setup(tmp_path)
    env = make_env(cfg.env_config, 1)
    calls = []
    original = FinetuneAgent._finetune
    monkeypatch.setattr(FinetuneAgent, "_finetune", lambda self, b: (calls.append(b), original(self, b)))
    evaluate_policy(cfg, net, 16, 3, "episode", env.test_tasks)
    assert len(calls) == 16 * 2  # after episodes 1 and 2 of every task, not after the last


def test_finetuning_on_a_successful_episode_makes_its_moves_more_likely(tmp_path):
    """An episode that reached the goal must be reinforced, not half punished: the episode as a whole and
    its last move (onto the goal) gain probability in the task's copy (the value at the episode's end is
    bootstrapped from its start, and the advantages are not centred within the one episode)."""
    cfg, net = _finetune_setup(tmp_path)
    with torch.no_grad():  # a value head that has learned the rest of a trial's return: 5 everywhere
        net.v.weight.zero_()
        net.v.bias.fill_(5.0)
    env = make_env(cfg.env_config, 1)
    obs, info = env.reset(env.test_tasks[:1])
    agent = FinetuneAgent(net, 1, 80, FinetuneConfig(lr=1e-3, epochs=5), 0.999, 0.95, 0.2)
    agent.start(None, [])
    prev_a, prev_r, start = np.array([-1]), np.zeros(1, np.float32), np.array([True])
    for t in range(6):
        actions, _ = agent.act(obs.copy(), prev_a, prev_r, start, info)
        obs, _, _, _, info = env.step(actions)
        reward = np.array([5.0 if t == 5 else 0.0], np.float32)  # this episode ends at the goal
        agent.observe(reward, np.array([t == 5]))
        prev_a, prev_r, start = actions, reward, np.array([False])
    record = list(agent.record[0])
    agent._finetune(0)

    def logp(policy):
        o, pa, pr, st, a, _ = episode_tensors(record)
        with torch.no_grad():
            logits = policy(o, pa, pr, st, [])[0]
        return torch.log_softmax(logits, -1).gather(-1, a.unsqueeze(-1)).squeeze()

    tuned, plain = logp(agent.own[0].net), logp(net)
    assert tuned.sum() > plain.sum() and tuned[-1] > plain[-1]
