"""Traces and videos of test episodes (failmem eval --trace, failmem video), and the attention they show."""

import numpy as np
import pytest
import torch
from conftest import run_cli
from PIL import Image

from failmem.algos.agents import NetAgent, agent_spec, make_banks, make_policy
from failmem.envs.gridworld import GridworldBatch, GridworldConfig
from failmem.models.memory_reader import MemoryReader
from failmem.models.policy import ModelConfig
from failmem.trials import run_trials, write_trials

TINY = ModelConfig(cnn_dim=32, embed_dim=16, tc_filters=4, attn_key=8, attn_value=8, heads=2, hidden=32)


def cli(*args):
    return run_cli(*args, check=False)


def test_attention_weights_are_the_reads_own_and_zero_on_empty_slots():
    torch.manual_seed(0)
    reader = MemoryReader(16, 4, heads=4)
    b, n = 5, 6
    obs, traj = torch.randn(b, 16), torch.randn(n, b, 16)
    mask = torch.rand(b, n) < 0.6
    mask[0] = False  # an empty bank
    mask[1, 0] = True
    weights = reader.attention_weights(obs, traj, mask)
    assert weights.shape == (b, 4, n)
    has = mask.any(1)
    blocked = ~(mask | ~has[:, None])
    _, expect = reader.attend(
        obs[None], traj, traj, key_padding_mask=blocked, need_weights=True, average_attn_weights=False
    )
    torch.testing.assert_close(weights[has], expect[:, :, 0][has], rtol=1e-5, atol=1e-6)
    assert (weights[~mask[:, None, :].expand_as(weights)] == 0).all()  # empty slots and the empty bank
    torch.testing.assert_close(weights[has].sum(-1), torch.ones(int(has.sum()), 4))


def test_tracing_leaves_the_actions_and_numbers_unchanged(plain_and_traced):
    env = GridworldBatch(
        GridworldConfig(size=5, cell_px=1, num_train_tasks=40, num_test_tasks=8, max_episode_steps=10), 4
    )
    spec = agent_spec("memory")
    torch.manual_seed(0)
    net = make_policy(spec, env, TINY, 24, 4)
    banks = make_banks(spec, env, 4, 4)
    tasks = np.arange(4)
    batch = run_trials(
        env,
        NetAgent(net, 4, 24, torch.Generator().manual_seed(0)),
        tasks,
        24,
        [banks[0].read(tasks, env.render_states)],
    )
    write_trials(banks[0], batch)
    memory = [banks[0].read(tasks, env.render_states)]
    assert memory[0].slot_mask.any()
    plain, traced = plain_and_traced(env, net, tasks, 24, memory, seed=1)
    assert np.array_equal(plain.actions, traced.actions)
    assert np.array_equal(plain.extras["logprob"], traced.extras["logprob"])
    probs, attention = traced.extras["probs"], traced.extras["attention0"]
    assert probs.shape == (24, 4, 4) and np.allclose(probs.sum(-1), 1, atol=1e-5)
    assert attention.shape == (24, 4, 2, 4)  # [T, B, heads, N]
    filled = traced.extras["slot_mask0"]
    assert (attention[~np.broadcast_to(filled[:, :, None], attention.shape)] == 0).all()


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("video") / "mem"
    proc = cli("train", "--preset", "smoke", "--run-dir", str(run_dir), "--threads", "1")
    assert proc.returncode == 0, proc.stderr[-2000:]
    return run_dir


def test_train_writes_its_learning_curve(smoke_run):
    assert (smoke_run / "learning_curve.png").stat().st_size > 1000


def test_the_trace_and_the_video_have_one_entry_per_step(smoke_run, tmp_path):
    trace = tmp_path / "t.npz"
    proc = cli("eval", str(smoke_run), "--tasks", "2", "--episodes", "2", "--trace", str(trace), "--threads", "1")
    assert proc.returncode == 0, proc.stderr[-2000:]
    d = np.load(trace)
    s, n = d["valid"].shape
    assert n == 2 and d["probs"].shape == (s, 2, 4) and d["attention0"].shape[:2] == (s, 2)
    assert d["success"].shape == d["hit"].shape == (2, 2)
    steps = d["valid"].sum(0)
    assert (d["episode"][d["valid"]] < 2).all() and steps.min() >= 2
    out = tmp_path / "v.gif"
    proc = cli("video", str(smoke_run), "--tasks", "2", "--episodes", "2", "--out", str(out), "--threads", "1")
    assert proc.returncode == 0, proc.stderr[-2000:]
    for task, count in zip(d["task_ids"], steps):
        gif = Image.open(tmp_path / f"v-task{task}.gif")
        assert gif.n_frames == count  # one frame per step of the task's episodes
        sizes = set()
        for f in range(gif.n_frames):
            gif.seek(f)
            sizes.add(gif.size)
        assert len(sizes) == 1 and min(next(iter(sizes))) > 150
    mp4 = tmp_path / "one.mp4"
    proc = cli("video", str(smoke_run), "--tasks", "1", "--episodes", "1", "--out", str(mp4), "--threads", "1")
    assert proc.returncode == 0 and mp4.stat().st_size > 1000, proc.stderr[-2000:]


def test_video_and_probe_take_one_checkpoint_file_as_eval_does(smoke_run):
    """``RUN/checkpoints/step_*.pt``: the agent at that step (its config the checkpoint's); the video goes to
    the run's videos/ by default."""
    import json

    first = sorted((smoke_run / "checkpoints").glob("step_*.pt"))[0]
    proc = cli("video", str(first), "--tasks", "1", "--episodes", "1", "--threads", "1")
    assert proc.returncode == 0 and (smoke_run / "videos" / "test.mp4").stat().st_size > 1000, proc.stderr[-2000:]
    probes = [cli("probe", str(target), "--tasks", "2", "--json") for target in (first, smoke_run)]
    assert all(p.returncode == 0 for p in probes), probes[0].stderr[-2000:]
    at_first, at_last = (json.loads(p.stdout.splitlines()[-1]) for p in probes)
    assert at_first["agent"] == at_last["agent"] == "memory" and set(at_first) == set(at_last)


def test_probe_runs_where_its_device_says_not_where_the_run_trained(smoke_run, tmp_path):
    """A run trained with --device cuda is probed on a machine without one: ``--device`` (auto by default)
    is the probe's own, as eval's and video's."""
    import shutil

    from failmem.algos.agents import resolve_device
    from failmem.runs import atomic_save, load_checkpoint
    from failmem.train import trainer_from_run

    state = load_checkpoint(smoke_run / "checkpoints" / "latest.pt")
    state["config"]["device"] = "cuda"
    flat = tmp_path / "on-gpu"
    flat.mkdir()
    shutil.copy2(smoke_run / "config.json", flat / "config.json")
    atomic_save(state, flat / "latest.pt")
    trainer = trainer_from_run(flat / "latest.pt")
    assert trainer.device == resolve_device("auto") and trainer.cfg.device == "auto"
    assert trainer_from_run(flat / "latest.pt", device="cpu").device == torch.device("cpu")
    proc = cli("probe", str(flat / "latest.pt"), "--tasks", "1", "--device", "cpu", "--json")
    assert proc.returncode == 0, proc.stderr[-2000:]


@pytest.mark.parametrize(
    "args, message",
    [
        (["video", "/nonexistent/run"], "not a run directory"),
        (["video", "RUN", "--offset", "99"], "--offset must be between 0 and"),
        (["video", "RUN", "--tasks", "99"], "--tasks must be between 1 and"),
        (["video", "RUN", "--out", "/nonexistent/dir/v.mp4"], "--out: cannot write to /nonexistent/dir"),
        (["video", "RUN", "--out", "v.avi"], "--out must end in .mp4 or .gif"),
        (["eval", "RUN", "--trace", "t.txt"], "--trace must end in .npz"),
        (["eval", "--trace", "t.npz"], "--trace needs a RUN_DIR"),
        (["eval", "RUN", "--device", "tpu"], "--device must be one of auto, cpu, cuda (got 'tpu')"),
        (["video", "RUN", "--device", "tpu"], "--device must be one of auto, cpu, cuda (got 'tpu')"),
        (["probe", "RUN", "--device", "tpu"], "--device must be one of auto, cpu, cuda (got 'tpu')"),
    ],
)
def test_bad_video_and_trace_input_is_one_line(smoke_run, args, message):
    proc = cli(*[str(smoke_run) if a == "RUN" else a for a in args])
    assert proc.returncode == 2 and message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr


@pytest.mark.parametrize("agent", ["snail", "ppo-finetune"])
def test_agents_without_a_bank_get_videos_of_their_view_and_probabilities(agent, tmp_path):
    run_dir = tmp_path / agent
    proc = cli("train", "--preset", "smoke", "--agent", agent, "--run-dir", str(run_dir), "--threads", "1")
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = tmp_path / "v.gif"
    proc = cli("video", str(run_dir), "--tasks", "1", "--episodes", "2", "--out", str(out), "--threads", "1")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert Image.open(out).n_frames >= 2


def test_the_quickstarts_video_of_the_shipped_agent_leaves_its_folder_untouched(tmp_path, monkeypatch):
    """``failmem video pretrained/memory-gridworld16`` (the README's second command) writes under runs/ of
    the working directory, not into the shipped folder of the checkout."""
    import shutil
    from pathlib import Path

    shipped = tmp_path / "pretrained" / "memory-gridworld16"
    shutil.copytree(Path(__file__).parents[1] / "pretrained" / "memory-gridworld16", shipped)
    before = sorted(p.relative_to(shipped) for p in shipped.rglob("*"))
    monkeypatch.chdir(tmp_path)
    proc = run_cli("video", str(shipped), "--tasks", "1", "--episodes", "2", "--threads", "1")
    assert sorted(p.relative_to(shipped) for p in shipped.rglob("*")) == before
    video = tmp_path / "runs" / "videos" / "memory-gridworld16-test.mp4"
    assert video.stat().st_size > 1000 and proc.stdout.strip().splitlines()[-1] == str(video.relative_to(tmp_path))
