import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import run_cli

from failmem.algos.agents import NetAgent
from failmem.config import TrainConfig, parse_train_config, preset, validate
from failmem.errors import ConfigError, TrainingDiverged
from failmem.runs import load_checkpoint
from failmem.train import Trainer
from failmem.trials import Outcome


def smoke(tmp_path, name="run", **overrides):
    """The smoke preset for ``overrides["agent"]`` (the recipe's fields depend on the agent), overridden."""
    cfg = replace(preset("smoke", agent=overrides.get("agent", "memory")), run_dir=tmp_path / name, threads=1)
    return replace(cfg, **overrides)


def cli_process(*args, check=True, timeout=300):
    """``python -m failmem.cli ARGS`` in a new process: the entry point itself, signals, exit codes."""
    proc = subprocess.run([sys.executable, "-m", "failmem.cli", *args], capture_output=True, text=True, timeout=timeout)
    if check:
        assert proc.returncode == 0, proc.stderr[-2000:]
    return proc


cli = run_cli  # in this process: the same parsing, output and exit codes, without importing torch again


def test_smoke_train_then_eval_through_the_cli(tmp_path):
    run_dir = tmp_path / "smoke"
    started = time.monotonic()
    out = cli_process("train", "--preset", "smoke", "--run-dir", str(run_dir), "--threads", "1")
    elapsed = time.monotonic() - started
    print(f"failmem train --preset smoke took {elapsed:.1f} s")  # recorded, not asserted (see docs/performance.md)
    assert "held-out tasks" in out.stdout
    for name in (
        "config.json",
        "progress.csv",
        "eval.json",
        "success_by_episode.png",
        "checkpoints/latest.pt",
    ):
        assert (run_dir / name).is_file(), name
    assert list((run_dir / "tb").glob("events.*"))
    assert sorted(p.name for p in (run_dir / "checkpoints").glob("step_*.pt")) == [
        "step_0000000080.pt",
        "step_0000000160.pt",
    ]
    config = json.loads((run_dir / "config.json").read_text())
    assert config["preset"] == "smoke" and config["ppo"]["num_trials"] == 4 and config["agent"] == "memory"
    rows = list(csv.DictReader(open(run_dir / "progress.csv")))
    assert [int(r["env_steps"]) for r in rows] == [80, 160]
    assert {"train_success", "trial_return", "policy_loss", "value_loss", "env_steps_per_s", "wall_s"} <= set(rows[0])
    ckpt = load_checkpoint(run_dir / "checkpoints" / "latest.pt")
    assert set(ckpt["model"]) and all(isinstance(v, torch.Tensor) for v in ckpt["model"].values())
    assert {"optimizer", "banks", "sampler", "generator", "torch_rng", "config", "version"} <= set(ckpt)
    saved = json.loads((run_dir / "eval.json").read_text())
    assert {"success_by_episode", "return_by_episode", "error_modes", "n_tasks", "wall_s"} <= set(saved) and saved[
        "n_tasks"
    ] == 16
    again = json.loads(cli("eval", str(run_dir), "--tasks", "16", "--episodes", "3", "--json").stdout)
    assert again["success_by_episode"] == saved["success_by_episode"]  # greedy evaluation is deterministic
    assert again["context"] == "episode" and again["greedy"] is True
    sampled = [
        json.loads(cli("eval", str(run_dir), "--tasks", "16", "--sample", "--seed", str(s), "--json").stdout)
        for s in (1, 1)
    ]
    assert sampled[0]["greedy"] is False and sampled[0]["return_by_episode"] == sampled[1]["return_by_episode"]
    on_train = json.loads(cli("eval", str(run_dir), "--tasks", "16", "--split", "train", "--json").stdout)
    assert on_train["split"] == "train" and on_train["n_tasks"] == 16
    from failmem.eval.plots import plot_run

    plot_run(run_dir, tmp_path / "curve.png")
    assert (tmp_path / "curve.png").stat().st_size > 10_000
    assert float(rows[0]["train_success_all"]) <= float(rows[0]["train_success"])
    bad = cli("eval", str(run_dir), "--split", "dev", check=False)
    assert bad.returncode == 2 and "--split must be one of test, train" in bad.stderr


def test_snail_agent_trains_and_evaluates_with_the_trial_context(tmp_path):
    summary = Trainer(smoke(tmp_path, agent="snail"), quiet=True).run()
    assert summary["context"] == "trial" and len(summary["success_by_episode"]) == 3


def test_resume_is_exact(tmp_path):
    """U steps then --resume to 2U gives the same weights, banks and samplers as 2U in one go."""
    whole = Trainer(smoke(tmp_path, "whole", total_steps=320), quiet=True)
    whole.run()
    first = Trainer(smoke(tmp_path, "split", total_steps=160), quiet=True)
    first.run()
    second = Trainer(smoke(tmp_path, "split", total_steps=320), quiet=True)
    second.run()
    a, b = whole.state_dict(), second.state_dict()
    assert a["env_steps"] == b["env_steps"] == 320
    for key in a["model"]:
        assert torch.equal(a["model"][key], b["model"][key]), key
    for bank_a, bank_b in zip(a["banks"], b["banks"]):
        np.testing.assert_array_equal(bank_a["tasks"], bank_b["tasks"])
        np.testing.assert_array_equal(bank_a["states"], bank_b["states"])
    assert a["sampler"] == b["sampler"] and torch.equal(a["generator"], b["generator"])
    rows_a = list(csv.DictReader(open(tmp_path / "whole" / "progress.csv")))
    rows_b = list(csv.DictReader(open(tmp_path / "split" / "progress.csv")))
    for ra, rb in zip(rows_a, rows_b, strict=True):
        assert ra["env_steps"] == rb["env_steps"] and ra["policy_loss"] == rb["policy_loss"]


def test_resume_refuses_other_settings(tmp_path):
    Trainer(smoke(tmp_path, total_steps=80), quiet=True).run()
    with pytest.raises(ValueError, match="ppo"):
        Trainer(smoke(tmp_path, total_steps=160, ppo=replace(preset("smoke").ppo, lr=1e-3)), quiet=True).run()


def test_resume_takes_another_bf16_but_not_another_model(tmp_path):
    """``--model.bf16`` says how the convolutions compute (``auto`` differs by CPU), so a run resumes with
    another; a field of the model itself (its width) is still refused, naming the field."""
    Trainer(smoke(tmp_path, total_steps=80), quiet=True).run()
    model = preset("smoke").model
    resumed = Trainer(smoke(tmp_path, total_steps=160, model=replace(model, bf16="on")), quiet=True)
    assert resumed.run()["env_steps"] == 160
    with pytest.raises(ValueError, match=r"model\.hidden"):
        Trainer(smoke(tmp_path, total_steps=240, model=replace(model, hidden=model.hidden * 2)), quiet=True).run()


def test_eval_takes_another_bf16_and_says_when_the_runs_own_is_emulated(tmp_path, monkeypatch, capsys):
    """``failmem eval / video / probe --bf16``: how a trained run's convolutions compute here, as ``--device``
    says where. ``saved`` keeps the run's own ``--model.bf16`` and, where that is ``on`` on a CPU without
    native bf16 (emulated: about 10x slower), says so on stderr; another mode reaches the network."""
    from failmem.cli import main
    from failmem.models import encoders
    from failmem.report.trained import load_run

    model = replace(preset("smoke").model, bf16="on")
    Trainer(smoke(tmp_path, total_steps=80, model=model), quiet=True).run()
    monkeypatch.setattr(encoders, "_native_bf16", lambda *device: False)
    cfg, net, *_ = load_run(tmp_path / "run", "cpu")
    assert cfg.model.bf16 == "on" and net.encoder.bf16 is True
    assert "this CPU emulates" in capsys.readouterr().err
    cfg, net, *_ = load_run(tmp_path / "run", "cpu", bf16="off")
    assert cfg.model.bf16 == "off" and net.encoder.bf16 is False
    assert "emulates" not in capsys.readouterr().err
    assert main(["eval", str(tmp_path / "run"), "--bf16", "fp8"]) == 2
    assert "--bf16 must be one of saved, auto, on, off (got 'fp8')" in capsys.readouterr().err


def test_resume_ignores_the_settings_of_envs_the_run_does_not_use():
    """A room run resumes after the arm's preset changed (its config holds every built-in env's settings),
    and after moving its envs into workers; a change of the room's own settings is refused."""
    from failmem.recovery import with_fields
    from failmem.runs import check_resumable

    room = parse_train_config(["--env", "miniworld"])
    for change in ({"reacher.num_train_tasks": 1_000, "reacher.cam_fov": 50.0}, {"env_workers": 2}):
        check_resumable(room, with_fields(room, change), Path("run"))
    with pytest.raises(ConfigError, match=r"other settings \(miniworld\.num_train_tasks\)"):
        check_resumable(room, with_fields(room, {"miniworld.num_train_tasks": 1_000}), Path("run"))


def test_save_load_gives_identical_actions(tmp_path):
    trainer = Trainer(smoke(tmp_path, total_steps=80), quiet=True)
    trainer.run()
    fresh = Trainer(smoke(tmp_path, "other", seed=5, total_steps=80), quiet=True)
    fresh.load_state_dict(load_checkpoint(tmp_path / "run" / "checkpoints" / "latest.pt"))
    tasks = trainer.env.train_tasks[:4]
    for deterministic in (True, False):
        results = []
        for t in (trainer, fresh):
            agent = NetAgent(t.net, 4, 20, torch.Generator().manual_seed(3), deterministic=deterministic)
            memory = [bank.read(tasks, t.env.render_states) for bank in t.banks]
            from failmem.trials import run_trials

            results.append(run_trials(t.env, agent, tasks, 20, memory))
        np.testing.assert_array_equal(results[0].actions, results[1].actions)
        np.testing.assert_allclose(results[0].extras["logprob"], results[1].extras["logprob"], rtol=0, atol=0)


def test_sigkill_resumes_from_the_last_checkpoint(tmp_path):
    run_dir = tmp_path / "killed"
    args = [
        "train",
        "--preset",
        "smoke",
        "--run-dir",
        str(run_dir),
        "--total-steps",
        "2400",
        "--threads",
        "1",
        "--keep-every-steps",
        "0",
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "failmem.cli", *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    latest = run_dir / "checkpoints" / "latest.pt"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (latest.exists() and load_checkpoint(latest)["env_steps"] >= 320):
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    at_kill = load_checkpoint(latest)["env_steps"]
    assert 320 <= at_kill < 2400
    cli(*args)  # resumed in this process
    assert not list((run_dir / "checkpoints").glob(".*.tmp*"))  # a torn temporary file is cleaned up on resume
    final = load_checkpoint(latest)
    assert final["env_steps"] == 2400
    steps = [int(r["env_steps"]) for r in csv.DictReader(open(run_dir / "progress.csv"))]
    assert steps == list(range(80, 2401, 80))  # no gap and no duplicate across the kill


def test_sigterm_stops_at_the_iterations_end_with_a_checkpoint_and_resumes_exactly(tmp_path):
    """SIGTERM (a scheduler's preemption) during an iteration: the run ends that iteration, writes its
    checkpoint there and stops (RunStopped); resumed, it ends with the weights, banks and log of a run that
    was never stopped."""
    from failmem.errors import RunStopped

    whole = Trainer(smoke(tmp_path, "whole", total_steps=320), quiet=True)
    whole.run()
    stopped = Trainer(smoke(tmp_path, "split", total_steps=320), quiet=True)
    iterate = stopped.iterate

    def iterate_then_signal():
        row = iterate()
        if stopped.rollouts == 2:
            os.kill(os.getpid(), signal.SIGTERM)  # handled between bytecodes, before the loop goes on
        return row

    stopped.iterate, sigterm = iterate_then_signal, signal.getsignal(signal.SIGTERM)
    with pytest.raises(RunStopped, match="stopped at env step 160 of 320") as err:
        stopped.run()
    assert err.value.signum == signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is sigterm  # the handler is restored
    assert load_checkpoint(tmp_path / "split" / "checkpoints" / "latest.pt")["env_steps"] == 160
    assert not (tmp_path / "split" / "eval.json").exists()  # stopped before the final evaluation
    resumed = Trainer(smoke(tmp_path, "split", total_steps=320), quiet=True)
    resumed.run()
    a, b = whole.state_dict(), resumed.state_dict()
    for key in a["model"]:
        assert torch.equal(a["model"][key], b["model"][key]), key
    for bank_a, bank_b in zip(a["banks"], b["banks"]):
        np.testing.assert_array_equal(bank_a["states"], bank_b["states"])
    rows = [list(csv.DictReader(open(tmp_path / n / "progress.csv"))) for n in ("whole", "split")]
    assert [r["policy_loss"] for r in rows[0]] == [r["policy_loss"] for r in rows[1]]


def test_a_second_ctrl_c_stops_at_once_but_sigterm_never_does():
    from failmem.runs import StopRequests

    said, before = [], (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
    with StopRequests(say=said.append) as stop:
        stop.handle(signal.SIGTERM)
        stop.handle(signal.SIGTERM)  # a scheduler (or failmem compare) repeating itself
        assert stop.signum == signal.SIGTERM and len(said) == 1 and "end of this iteration" in said[0]
        with pytest.raises(KeyboardInterrupt):
            stop.handle(signal.SIGINT)
    with StopRequests(say=said.append) as stop:
        stop.handle(signal.SIGINT)
        assert stop.signum == signal.SIGINT
        with pytest.raises(KeyboardInterrupt):
            stop.handle(signal.SIGINT)
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # as for a job started with & by a shell without job control
    try:
        with StopRequests(say=said.append):
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            assert signal.getsignal(signal.SIGTERM) is not before[1]
    finally:
        signal.signal(signal.SIGINT, before[0])


def test_failmem_train_stopped_by_sigterm_exits_143_with_its_checkpoint(tmp_path):
    run_dir = tmp_path / "stopped"
    args = ["train", "--preset", "smoke", "--run-dir", str(run_dir), "--total-steps", "40000", "--threads", "1"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "failmem.cli", *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    progress = run_dir / "progress.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (progress.exists() and len(progress.read_text().splitlines()) > 2):
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    steps = [int(r["env_steps"]) for r in csv.DictReader(open(progress))]
    at_stop = load_checkpoint(run_dir / "checkpoints" / "latest.pt")["env_steps"]
    assert at_stop == steps[-1] < 40000  # nothing trained after the checkpoint
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"failmem train: stopped at env step {at_stop:,} of 40,000") and "resumes" in last


def test_nan_loss_stops_with_a_checkpoint_and_the_step(tmp_path):
    cfg = smoke(tmp_path, ppo=replace(preset("smoke").ppo, reward_scale=float("nan")))
    with pytest.raises(TrainingDiverged, match="env step 0") as err:
        Trainer(cfg, quiet=True).run()
    assert (tmp_path / "run" / "checkpoints" / "nan-step-0.pt").is_file()
    assert "checkpoints/latest.pt" in str(err.value)
    proc = cli(
        "train",
        "--preset",
        "smoke",
        "--run-dir",
        str(tmp_path / "cli"),
        "--ppo.reward-scale",
        "nan",
        check=False,
    )
    assert proc.returncode == 1 and "NaN at env step 0" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--env", "atari"], "--env must be one of gridworld"),
        (["--agent", "dqn"], "--agent must be one of memory, snail"),
        (["--preset", "huge"], "--preset must be one of cpu, paper, smoke"),
        (["--total-steps", "0"], "--total-steps must be positive"),
        (["--ppo.num-trials", "-1"], "--ppo.num-trials must be positive"),
        (["--memory.length", "0"], "--memory.length must be positive"),
        (["--gridworld.size", "1"], "--gridworld.size must be at least 2"),
        (["--device", "tpu"], "--device must be one of auto, cpu, cuda"),
        (["--resume", "/nonexistent/run"], "is not a run directory"),
    ],
)
def test_bad_train_input_gets_one_line(tmp_path, args, needle):
    proc = cli("train", "--preset", "smoke", "--run-dir", str(tmp_path / "bad"), *args, check=False)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr


def test_eval_of_a_directory_that_is_not_a_run(tmp_path):
    proc = cli("eval", str(tmp_path), check=False)
    assert proc.returncode == 2 and "is not a run directory" in proc.stderr


def test_bench_train_json():
    out = json.loads(cli("bench", "train", "--preset", "smoke", "--rollouts", "2", "--json").stdout)
    assert out["env_steps"] == 160 and 0 < out["update_share"] < 1 and out["env_steps_per_s"] > 0


def test_presets_parse_and_override():
    cfg = parse_train_config(["--preset", "paper", "--ppo.lr", "1e-3"])
    assert cfg.preset == "paper" and cfg.model.encoder == "impala" and cfg.gridworld.cell_px == 4 and cfg.ppo.lr == 1e-3
    assert parse_train_config([]).preset == "cpu"


def test_the_cpu_preset_is_the_measured_recovery_training():
    """The default is exactly what docs/results/gridworld-cpu-tested.md measured: the old CPU preset
    (cpu-paper-rule) with the spec's variant memory-tested-aux-untried-lr5e-4-distil0.5's flags, the context
    resolved."""
    from failmem.config import to_dict, train_context
    from failmem.experiments.specs import SPECS

    name = "memory-tested-aux-untried-lr5e-4-distil0.5"
    (variant,) = [v for v in SPECS["gridworld-cpu-tested"].variants if v.name == name]
    measured = parse_train_config(["--preset", "cpu", "--recipe", "paper", *variant.args])
    default = parse_train_config([])
    assert train_context(default) == train_context(measured) == "episode"
    same = {"recipe": "recovery", "train_context": default.train_context}
    assert to_dict(replace(measured, **same)) == to_dict(default)
    assert (SPECS["gridworld-cpu-tested"].preset, SPECS["gridworld-cpu-tested"].recipe) == ("cpu", "paper")


def test_the_cpu_presets_recovery_training_trains_end_to_end(tmp_path):
    """The default's options together, at the smoke preset's size: every head trains and logs, and the
    first epoch's ratio is still 1 (the first rollout's banks are empty: no hit labels yet)."""
    cfg = replace(preset("smoke"), run_dir=tmp_path / "run", threads=1, total_steps=160)
    assert cfg.recipe == "recovery"
    summary = Trainer(cfg, quiet=True).run()
    rows = list(csv.DictReader(open(tmp_path / "run" / "progress.csv")))
    assert len(rows) == 2 and summary["n_tasks"] == 16
    for name in ("goal", "hit", "path", "distil"):  # the hit head has labels once the banks hold episodes
        assert all(np.isfinite(float(r[f"{name}_loss"])) for r in rows) and float(rows[-1][f"{name}_loss"]) > 0
    assert all(float(r["first_ratio_dev"]) < 1e-5 for r in rows)


@pytest.mark.parametrize(
    "argv, context, write, heads",
    [
        (["--agent", "snail"], "trial", "trial", (0.5, 0.0, 0.5)),  # no reader: no hit head
        (["--agent", "snail-cat"], "agent", "trial", (0.5, 0.0, 0.5)),  # its bank starts its context
        (["--agent", "ppo-finetune"], "episode", "trial", (0.5, 0.0, 0.5)),
        (["--agent", "memory-sf"], "episode", "episode", (0.5, 0.5, 0.5)),
        (["--preset", "cpu-paper-rule"], "agent", "trial", (0.0, 0.0, 0.0)),
        (["--preset", "paper"], "agent", "trial", (0.0, 0.0, 0.0)),
        (["--env", "miniworld"], "episode", "episode", (0.5, 0.5, 0.5)),  # the room's teacher
        (["--env", "reacher", "--agent", "snail"], "trial", "trial", (0.5, 0.0, 0.5)),  # the arm's
        (["--env", "my_pkg.envs:make"], "episode", "episode", (0.0, 0.5, 0.0)),  # cannot be asked: label-free
        (["--ppo.path-coef", "0", "--ppo.distil-coef", "0"], "episode", "episode", (0.5, 0.5, 0.0)),  # flags override
    ],
)
def test_the_cpu_presets_recovery_training_follows_the_agent_and_env(argv, context, write, heads):
    from failmem.config import train_context, validate

    cfg = parse_train_config(argv)
    if ":" not in cfg.env:
        validate(cfg)  # every agent's default is a valid config
    assert (train_context(cfg), cfg.memory.write) == (context, write)
    assert (cfg.ppo.goal_coef, cfg.ppo.hit_coef, cfg.ppo.path_coef) == heads
    assert cfg.ppo.lr == (5e-4 if any(heads) else 2.5e-4)  # the rate and the path label come with the heads
    assert cfg.ppo.path_target == ("untried" if cfg.recipe == "recovery" else "goal")
    assert cfg.recipe == ("label-free" if ":" in cfg.env else "recovery" if any(heads) else "paper")
    arm = cfg.env == "reacher"  # the arm takes all but the distillation (its spec's recipe_exceptions)
    assert cfg.ppo.distil_coef == (0.5 if heads[2] and not arm else 0.0)  # it comes with the path head


def test_turning_the_default_path_head_off_alone_names_the_distillation():
    """The default distils the path head into the policy, so --ppo.path-coef 0 alone is a one-line error that
    names the other flag to set."""
    from failmem.config import validate

    with pytest.raises(ConfigError, match="--ppo.distil-coef 0.5 .*--ppo.path-coef above 0 .*or --ppo.distil-coef 0"):
        validate(parse_train_config(["--ppo.path-coef", "0"]))


def test_a_run_directory_in_use_is_refused(tmp_path):
    import fcntl

    cfg = smoke(tmp_path, "busy")
    cfg.run_dir.mkdir(parents=True)
    with open(cfg.run_dir / ".lock", "w") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as another trainer would hold it
        with pytest.raises(ConfigError, match="in use by another failmem train"):
            Trainer(cfg, quiet=True).run()
    Trainer(cfg, quiet=True).run()  # free again once that process lets go


@pytest.mark.parametrize(
    "agent, want", [("memory", "episode"), ("memory-sf", "episode"), ("snail", "trial"), ("rl2", "trial")]
)
def test_train_context_test_trains_each_agent_with_its_evaluation_context(tmp_path, agent, want):
    trainer = Trainer(smoke(tmp_path, agent=agent, train_context="test"), quiet=True)
    assert trainer.net.context == want


def test_banks_written_each_episode_in_training(tmp_path):
    """--memory.write episode: a rollout's trials read banks that fill during the trial, and every
    failure that ended inside a trial is in the bank after it (none written twice)."""
    base = preset("smoke")
    cfg = smoke(
        tmp_path, memory=replace(base.memory, write="episode"), gridworld=replace(base.gridworld, max_episode_steps=6)
    )
    trainer = Trainer(cfg, quiet=True)
    batch = trainer.collect()
    assert len(batch.memory_by_episode) > 1
    failures = sum(o in (1, 2) for *_, o in batch.episodes())  # TRAP, TIMEOUT
    stored = trainer.banks[0].num_episodes()
    assert 0 < stored <= failures
    assert trainer.iterate()["first_ratio_dev"] < 1e-5


def test_evaluations_during_training_do_not_change_the_training(tmp_path):
    """--eval-every-steps only observes: the same weights and progress as a run without it."""
    plain = Trainer(smoke(tmp_path, "plain", total_steps=320, eval_every_steps=0), quiet=True)
    plain.run()
    watched = Trainer(smoke(tmp_path, "watched", total_steps=320, eval_every_steps=80), quiet=True)
    watched.run()
    assert (tmp_path / "watched" / "eval_during.csv").is_file()
    a, b = plain.state_dict(), watched.state_dict()
    for key in a["model"]:
        assert torch.equal(a["model"][key], b["model"][key]), key
    assert torch.equal(a["torch_rng"], b["torch_rng"]) and torch.equal(a["generator"], b["generator"])


def test_run_logs_continue_the_checkpoint_they_resume(tmp_path):
    """Rows a killed run logged past its last checkpoint are dropped on resume, and a run started again
    without a checkpoint starts its logs over: no env step is logged twice."""

    def logged(name):
        return [int(r["env_steps"]) for r in csv.DictReader(open(tmp_path / "run" / name))]

    Trainer(smoke(tmp_path, total_steps=160, eval_every_steps=80), quiet=True).run()
    for name in ("progress.csv", "eval_during.csv"):  # what a run killed after logging step 240 leaves
        rows = list(csv.DictReader(open(tmp_path / "run" / name)))
        with open(tmp_path / "run" / name, "a", newline="") as f:
            csv.DictWriter(f, list(rows[-1])).writerow(rows[-1] | {"env_steps": "240"})
    Trainer(smoke(tmp_path, total_steps=320, eval_every_steps=80), quiet=True).run()
    assert logged("progress.csv") == logged("eval_during.csv") == [80, 160, 240, 320]

    for path in (tmp_path / "run" / "checkpoints").iterdir():  # killed before its first checkpoint
        path.unlink()
    Trainer(smoke(tmp_path, total_steps=160, eval_every_steps=80), quiet=True).run()
    assert logged("progress.csv") == logged("eval_during.csv") == [80, 160]
    assert json.loads((tmp_path / "run" / "eval.json").read_text())["env_steps"] == 160


@pytest.mark.parametrize("context", ["episode", "test"])
def test_snail_cat_rejects_an_episode_context_in_training(tmp_path, context):
    """SNAIL + CAT's bank is the prefix of its context: an episode context would drop it in rollouts while
    the update still saw it (the replay would not match the rollout)."""
    with pytest.raises(ConfigError, match="not supported by --agent snail-cat"):
        Trainer(smoke(tmp_path, agent="snail-cat", train_context=context), quiet=True)
    Trainer(smoke(tmp_path, "ok", agent="snail-cat", train_context="trial"), quiet=True)


def test_the_defaults_first_rollouts_are_those_before_the_recipe_became_one_option(tmp_path):
    """Behaviour kept through the refactor that made the recipe one option (issue 39): the default's first two
    rollouts (failmem train, one thread) log the same progress.csv as the code of 1490bef did
    (tests/data/default_first_rollouts.csv, written by that code on this machine kind), timings aside."""
    from failmem.models.encoders import native_bf16

    if not native_bf16(torch.device("cpu")):
        pytest.skip("the recorded rollouts ran the CNN in bf16, which this CPU does not compute natively")
    cfg = replace(TrainConfig(), run_dir=tmp_path / "run", threads=1, total_steps=10_240, eval_every_steps=0)
    cfg = replace(cfg, eval=replace(cfg.eval, tasks=16))
    Trainer(cfg, quiet=True).run()
    recorded = list(csv.DictReader(open(Path(__file__).parent / "data" / "default_first_rollouts.csv")))
    now = list(csv.DictReader(open(tmp_path / "run" / "progress.csv")))
    assert len(now) == len(recorded) == 2
    for old, new in zip(recorded, now):
        for key, value in old.items():
            assert float(new[key]) == pytest.approx(float(value), rel=1e-4, abs=1e-6), key


def test_trainconfig_and_failmem_train_agree_on_the_default():
    """failmem train's default is the cpu preset on the grid: TrainConfig's fields plus the few the grid's
    cpu preset sets over them (its minibatches, budget and evaluations since 2026-12-25, issue 55)."""
    from failmem.config import to_dict
    from failmem.recovery import with_fields

    grid = {"ppo.minibatch_trials": 4, "total_steps": 2_000_000, "eval_every_steps": 500_000}
    assert to_dict(parse_train_config([])) == to_dict(preset("cpu")) == to_dict(with_fields(TrainConfig(), grid))
    assert TrainConfig().recipe == "recovery" and TrainConfig().ppo.distil_coef == 0.5


@pytest.mark.parametrize(
    "argv, recipe",
    [
        ([], "recovery"),
        (["--preset", "smoke"], "recovery"),
        (["--preset", "paper"], "paper"),  # the paper's setting, its rule included
        (["--preset", "paper", "--recipe", "recovery"], "recovery"),
        (["--recipe", "paper"], "paper"),
        (["--preset", "cpu-paper-rule"], "paper"),  # the earlier name
        (["--env", "miniworld"], "recovery"),  # the room's teacher
        (["--env", "reacher", "--preset", "smoke"], "recovery"),  # the arm's
    ],
)
def test_the_recipe_is_one_option(argv, recipe):
    from failmem.config import validate
    from failmem.recovery import RULES

    cfg = parse_train_config(argv)
    validate(cfg)
    assert cfg.recipe == recipe and cfg.preset in ("cpu", "smoke", "paper")
    assert (cfg.ppo.path_coef, cfg.ppo.lr) == (RULES[recipe]["ppo.path_coef"], RULES[recipe]["ppo.lr"])


def test_the_arm_takes_the_recipe_but_the_distillation():
    """The arm's spec (recipe_exceptions): the arm's recipe leaves out the distillation (measured: with it the arm
    touched no ball in 0.25M steps); the room and the grid take all of it; an option given still wins."""
    from failmem.recovery import RULES

    arm, room = parse_train_config(["--env", "reacher"]), parse_train_config(["--env", "miniworld"])
    assert arm.recipe == room.recipe == "recovery" and arm.ppo.distil_coef == 0.0
    assert room.ppo.distil_coef == parse_train_config([]).ppo.distil_coef == RULES["recovery"]["ppo.distil_coef"] > 0
    heads = ("path_coef", "goal_coef", "hit_coef")
    assert [getattr(arm.ppo, h) for h in heads] == [getattr(room.ppo, h) for h in heads]
    assert parse_train_config(["--env", "reacher", "--ppo.distil-coef", "0.5"]).ppo.distil_coef == 0.5
    # 10,000 training tasks for the arm at the cpu preset (the paper's 1,000 are learnt by heart), 1,000 at paper
    assert (arm.reacher.num_train_tasks, arm.reacher.num_test_tasks) == (10_000, 200)
    assert parse_train_config(["--env", "reacher", "--preset", "paper"]).reacher.num_train_tasks == 1_000


def test_with_fields_sets_top_and_dotted_fields_and_leaves_the_rest():
    """recovery.with_fields, the one writer of dotted fields (the recipe, resumption): a top field and two
    fields of one sub-config in one call, the input config unchanged, and field_of reads them back."""
    from failmem.recovery import field_of, with_fields

    cfg = parse_train_config([])
    out = with_fields(cfg, {"total_steps": 7, "ppo.lr": 1e-3, "ppo.path_coef": 0.0, "model.bf16": "off"})
    assert [field_of(out, k) for k in ("total_steps", "ppo.lr", "ppo.path_coef", "model.bf16")] == [7, 1e-3, 0.0, "off"]
    assert (cfg.total_steps, cfg.ppo.lr, cfg.model.bf16) != (7, 1e-3, "off")  # a copy
    assert (
        with_fields(out, {k: field_of(cfg, k) for k in ("total_steps", "ppo.lr", "ppo.path_coef", "model.bf16")}) == cfg
    )


def test_a_bad_recipe_is_one_line():
    for args, needle in (
        (("--recipe", "imitation"), "--recipe must be one of paper, recovery, label-free (got 'imitation')"),
        (("--env", "my_pkg_xyz.envs:make", "--recipe", "recovery"), "cannot load my_pkg_xyz.envs:make"),
    ):
        proc = cli("train", *args, check=False)
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and needle in proc.stderr


def test_an_old_config_json_maps_onto_the_recipe(tmp_path):
    """A config.json of before the recipe was an option (preset cpu-paper-rule, no recipe field, no heads'
    fields) reads back as the cpu preset by the paper's rule; one of the default of 2026-12-18 as recovery."""
    from failmem.config import from_dict, to_dict

    old = to_dict(preset("cpu", recipe="paper"))
    del old["recipe"]
    for name in ("goal_coef", "hit_coef", "path_coef", "path_target", "distil_coef"):
        del old["ppo"][name]
    old["preset"] = "cpu-paper-rule"
    cfg = from_dict(old)
    assert (cfg.preset, cfg.recipe, cfg.ppo.path_coef, cfg.ppo.distil_coef) == ("cpu", "paper", 0.0, 0.0)
    default = to_dict(TrainConfig())
    del default["recipe"]
    assert from_dict(default).recipe == "recovery"


def test_a_damaged_latest_checkpoint_is_one_line_and_resume_takes_the_newest_numbered_one(tmp_path):
    """A truncated checkpoints/latest.pt (a disk that filled up, a copy cut short): failmem eval says so in one
    line naming a numbered checkpoint to give instead (as do failmem probe and export, which load it the same
    way); --resume auto says so in one line and resumes from the
    newest numbered checkpoint that loads, and the run ends as an uninterrupted one would."""
    run = tmp_path / "run"
    args = ("--preset", "smoke", "--run-dir", str(run), "--threads", "1", "--keep-every-steps", "80")
    cli("train", *args)
    latest = run / "checkpoints" / "latest.pt"
    latest.write_bytes(latest.read_bytes()[:1000])
    proc = cli("eval", str(run), check=False)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "latest.pt is damaged" in proc.stderr
    assert proc.stderr.strip().endswith(f"e.g. {run}/checkpoints/step_0000000160.pt")  # the newest numbered one
    for command in (("probe", str(run), "--tasks", "2"), ("export", str(run), str(tmp_path / "out"))):
        proc = cli(*command, check=False)
        assert proc.returncode == 2 and proc.stderr.strip().endswith("step_0000000160.pt"), proc.stderr
    proc = cli("train", *args, "--total-steps", "240", check=False)
    assert proc.returncode == 0, proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert line.startswith(f"warning: {latest} is damaged and cannot be loaded (")
    assert line.endswith("; resuming from step_0000000160.pt instead")
    rows = list(csv.DictReader(open(run / "progress.csv")))
    assert [int(r["env_steps"]) for r in rows] == [80, 160, 240]  # the log cut back to step 160, then on


def test_a_run_dir_that_is_a_file_is_one_line(tmp_path):
    target = tmp_path / "file.txt"
    target.write_text("not a run")
    proc = cli("train", "--preset", "smoke", "--run-dir", str(target), check=False)
    assert proc.returncode == 2 and proc.stderr.strip() == (
        f"failmem train: error: --run-dir {target} is a file, not a directory; pick another --run-dir"
    )


def test_eval_of_a_smoke_run_takes_its_own_split_by_default(tmp_path):
    run = tmp_path / "run"
    cli("train", "--preset", "smoke", "--run-dir", str(run), "--threads", "1")
    out = json.loads(cli("eval", str(run), "--json").stdout)
    assert out["n_tasks"] == 16  # the smoke preset's held-out split, not 500


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--gridworld.num-test-tasks", "10000000"], "must be at most 1,000,000 (got 10,000 + 10,000,000 + 500)"),
        (["--ppo.num-trials", "4", "--ppo.minibatch-trials", "999"], "--ppo.minibatch-trials (999) must be at most"),
    ],
)
def test_sizes_past_what_the_run_can_take_are_one_line(args, needle):
    proc = cli("train", *args, check=False)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and needle in proc.stderr, proc.stderr


def test_a_config_json_with_a_removed_option_is_refused():
    from failmem.config import from_dict, to_dict

    old = to_dict(TrainConfig())
    old["memory"]["cut_is_failure"] = False  # as every config.json of before 2026-12-21 holds it
    assert from_dict(old).memory == TrainConfig().memory
    old["memory"]["cut_is_failure"] = True
    with pytest.raises(ConfigError, match="--memory.cut-is-failure True, an option failmem no longer has"):
        from_dict(old)


def test_an_exported_agent_evaluates_films_and_probes_like_its_run_and_does_not_resume(monkeypatch, tmp_path):
    """failmem export: weights and config only (no optimiser, banks or RNG state), and failmem eval gives the
    same figures as on the run itself, and it keeps the run's reports of these weights, not of others; video
    and probe take it; --resume refuses it in one line."""
    run, shipped = tmp_path / "run", tmp_path / "shipped"
    cli("train", "--preset", "smoke", "--run-dir", str(run), "--threads", "1")
    (run / "eval4.json").write_text(cli("eval", str(run), "--json", "--tasks", "4", "--threads", "1").stdout)
    (run / "failure_probe.json").write_text(json.dumps({"env_steps": 80}))  # of an earlier checkpoint
    cli("export", str(run), str(shipped))
    assert sorted(p.name for p in shipped.glob("*.json")) == ["config.json", "eval.json", "eval4.json", "shipped.json"]
    state = load_checkpoint(shipped / "checkpoints" / "latest.pt")
    assert set(state) == {"version", "config", "model", "env_steps", "rollouts", "wall_s"}
    assert (shipped / "config.json").read_text() == (run / "config.json").read_text()
    assert json.loads((shipped / "shipped.json").read_text())["env_steps"] == state["env_steps"] == 160
    on_run = json.loads(cli("eval", str(run), "--json", "--threads", "1").stdout)
    on_shipped = json.loads(cli("eval", str(shipped), "--json", "--threads", "1").stdout)
    assert {k: v for k, v in on_run.items() if k not in ("wall_s", "checkpoint")} == {
        k: v for k, v in on_shipped.items() if k not in ("wall_s", "checkpoint")
    }
    monkeypatch.chdir(tmp_path)  # a shipped agent's video goes to runs/videos/ here, not into its folder
    cli("video", str(shipped), "--tasks", "1", "--threads", "1")
    assert (tmp_path / "runs" / "videos" / "shipped-test.mp4").is_file() and not (shipped / "videos").exists()
    probe = json.loads(cli("probe", str(shipped), "--tasks", "2", "--json").stdout)
    assert "one failure, on trap k" in cli("probe", str(shipped), "--tasks", "2").stdout  # the table
    assert probe["shown"]["episodes"] + probe["walks_missed"] == 4  # walks longer than the 20 steps are left out
    again = ("--run-dir", str(tmp_path / "again"), "--resume", str(shipped))
    proc = cli("train", "--preset", "smoke", *again, check=False)
    assert proc.returncode == 2 and "weights only: it evaluates, but cannot be resumed" in proc.stderr
    assert cli("export", str(run), str(shipped), check=False).returncode == 2  # not into a non-empty folder
    # a checkpoint file in a flat folder (docs/results/*/unfinished/NAME/latest.pt): that folder's small files
    flat = tmp_path / "flat"
    flat.mkdir()
    for name in ("config.json", "progress.csv"):
        shutil.copy2(run / name, flat / name)
    shutil.copy2(run / "checkpoints" / "latest.pt", flat / "latest.pt")
    cli("export", str(flat / "latest.pt"), str(tmp_path / "from-flat"))
    assert (tmp_path / "from-flat" / "progress.csv").read_text() == (run / "progress.csv").read_text()
    assert json.loads((tmp_path / "from-flat" / "shipped.json").read_text())["source"] == str(flat)


def test_every_committed_run_config_reads_back_and_validates():
    """Old run directories still evaluate and resume: every config.json committed under docs/results/ (written
    by failmem from 2026-12-12 on) maps onto today's fields and is a valid config; the runs of before the
    recipe was an option read back with the recipe their fields amount to."""
    from failmem.config import from_dict, validate

    root = Path(__file__).resolve().parents[1] / "docs" / "results"
    paths = sorted(root.rglob("config.json"))
    assert len(paths) > 50
    recipes = {}
    for path in paths:
        cfg = from_dict(json.loads(path.read_text()))
        validate(cfg)
        recipes[cfg.recipe] = recipes.get(cfg.recipe, 0) + 1
        assert cfg.preset in ("cpu", "paper", "smoke")
    assert recipes.get("paper", 0) > 0 and recipes.get("recovery", 0) > 0


@pytest.mark.parametrize("agent", ["snail", "rl2"])
def test_trials_of_k_episodes_train_end_to_end(tmp_path, agent):
    """--ppo.trial-episodes K: SNAIL and RL² train on trials shaped like their test (K episodes); the env steps
    counted are the steps inside the trials, the first epoch replays the rollout exactly on them, and an agent
    with a bank is refused in one line."""
    cfg = replace(preset("smoke", agent=agent), agent=agent, run_dir=tmp_path / "run", threads=1, total_steps=60)
    cfg = replace(cfg, ppo=replace(cfg.ppo, trial_episodes=3, trial_steps=60))
    trainer = Trainer(cfg, quiet=True)
    trainer.run()
    rows = list(csv.DictReader(open(tmp_path / "run" / "progress.csv")))
    assert all(float(r["first_ratio_dev"]) < 1e-5 for r in rows)
    assert 0 < int(rows[0]["env_steps"]) <= 4 * 60
    batch = trainer.collect()
    ended = ((batch.outcome >= 0) & (batch.outcome != 3)).sum(0)
    assert (ended <= 3).all() and batch.valid is not None and batch.num_valid_steps == int(batch.valid.sum())
    with pytest.raises(ConfigError, match="--ppo.trial-episodes with --agent memory .* needs --memory.write episode"):
        Trainer(replace(preset("smoke", recipe="paper"), ppo=replace(cfg.ppo)), quiet=True)
    with pytest.raises(ConfigError, match="--ppo.trial-episodes is not supported by --agent snail-cat"):
        Trainer(replace(preset("smoke", agent="snail-cat"), agent="snail-cat", ppo=replace(cfg.ppo)), quiet=True)


def test_the_memory_agent_trains_on_trials_shaped_like_its_test(tmp_path):
    """--ppo.trial-episodes K with a bank: each trial's bank starts empty, as at test; episode k reads the
    failures of the trial's episodes 1..k-1 and nothing else; the padding after the K-th episode enters no bank
    and is out of the loss; the run's own banks stay empty."""
    cfg = replace(preset("smoke"), run_dir=tmp_path / "run", threads=1, total_steps=200)
    cfg = replace(cfg, ppo=replace(cfg.ppo, num_trials=8, minibatch_trials=4, trial_episodes=3, trial_steps=60))
    trainer = Trainer(cfg, quiet=True)
    trainer.run()
    rows = list(csv.DictReader(open(tmp_path / "run" / "progress.csv")))
    assert all(float(r["first_ratio_dev"]) < 1e-5 for r in rows)
    assert all(len(bank) == 0 for bank in trainer.banks)
    assert any(int(r["bank_episodes"]) > 0 for r in rows)  # the trials' own banks, as the rollout left them
    batch = trainer.collect()
    assert len(set(batch.task_ids.tolist())) == len(batch.task_ids)  # one trial per task: a bank each
    assert not batch.memory[0].slot_mask.any()  # empty at the trial's start
    failures = {b: [] for b in range(batch.num_trials)}  # each trial's failures inside it, in order
    for b, _first, last, outcome in batch.episodes():
        if outcome == Outcome.TRAP or outcome == Outcome.TIMEOUT:
            failures[b].append((int(batch.episode_index[last, b]), int(batch.hit[last, b])))
    seen = 0
    for k, reads in enumerate(batch.memory_by_episode):
        read = reads[0]
        for b in range(batch.num_trials):
            if not (batch.episode_index[batch.valid[:, b], b] == k).any():
                continue  # the trial never reached episode k
            want = sorted(h for j, h in failures[b] if j < k)
            assert sorted(read.hits[b, read.slot_mask[b]].tolist()) == want
            seen += len(want)
    assert seen > 0
    pad = ~batch.valid
    assert pad.any() and (batch.rewards[pad] == 0).all() and (batch.outcome[pad] == Outcome.NONE).all()
    data = trainer.rollout_tensors(batch)
    assert data.valid is not None and data.valid.sum().item() == batch.num_valid_steps


def test_an_agent_with_a_bank_has_one_network_whatever_its_trials_episodes():
    """--model.tc-span context: where the history core sees one episode (the memory agent), SNAIL's
    dilations are sized for an episode's step limit, so its network (and its cost per step) is the same for
    trials of 5 or 40 episodes; SNAIL over the whole trial grows with it; a config.json written before the
    option loads with SNAIL sized to the trial (``trial``), the network its checkpoint holds."""
    from failmem.config import from_dict, to_dict

    def params(agent, k, tc_span="context"):
        cfg = preset("smoke", agent=agent)
        cfg = replace(cfg, agent=agent, model=replace(cfg.model, tc_span=tc_span))
        cfg = replace(cfg, ppo=replace(cfg.ppo, trial_episodes=k, trial_steps=k * cfg.gridworld.max_episode_steps))
        return sum(p.numel() for p in Trainer(cfg, quiet=True).net.parameters())

    assert params("memory", 2) == params("memory", 40)
    assert params("memory", 2, "trial") < params("memory", 40, "trial")
    assert params("snail", 2) < params("snail", 40)
    old = to_dict(preset("smoke"))
    del old["model"]["tc_span"]
    assert from_dict(old).model.tc_span == "trial" and from_dict(to_dict(preset("smoke"))).model.tc_span == "context"
    with pytest.raises(ConfigError, match="--model.tc-span must be one of context, trial"):
        validate(replace(preset("smoke"), model=replace(preset("smoke").model, tc_span="episode")))


def _full_disk_run(run_dir: Path):
    proc = run_cli("train", "--preset", "smoke", "--run-dir", str(run_dir), "--threads", "1", check=False)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1 and len(lines) == 1, proc.stderr[-2000:]
    assert "No space left on device" in lines[0] and f"the run directory {run_dir} keeps its last good" in lines[0]
    assert not list(run_dir.rglob("*.tmp*"))  # no temporary file left behind
    good = lines[0].rsplit(", ", 1)[1]
    assert Path(good).exists() and load_checkpoint(Path(good))["env_steps"] > 0


def test_a_full_disk_is_one_line_naming_the_last_good_checkpoint(tmp_path, monkeypatch):
    """A checkpoint write that fails for want of space (here: every write of latest.pt after the first
    numbered checkpoint) is one line naming the run directory and its last good checkpoint, and leaves no
    temporary file behind."""
    import errno

    import failmem.runs as runs

    real = runs.torch.save

    def save(obj, f, *args, **kwargs):
        if ".latest.pt" in getattr(f, "name", ""):
            f.write(b"x" * 100)  # a partial file, as a disk that fills up leaves one
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(obj, f, *args, **kwargs)

    monkeypatch.setattr(runs.torch, "save", save)
    _full_disk_run(tmp_path / "run")


@pytest.mark.skipif(not sys.platform.startswith("linux") or os.geteuid() != 0, reason="mounting a tmpfs needs root")
def test_a_real_full_disk_is_one_line_too(tmp_path):
    """The same on a 1 MB tmpfs as the run directory (root can mount one; CI runs as root)."""
    mnt = tmp_path / "full"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1M", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("this machine does not let root mount a tmpfs")
    try:
        _full_disk_run(mnt / "run")
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def test_the_evaluations_during_training_read_the_validation_split_and_say_so(tmp_path, monkeypatch):
    """--eval-during-split val (the default): eval_during.csv's rows are of the validation tasks and say so;
    ``test`` reads the held-out tasks; an env without a validation split reads the test split and the log
    says it once; a config.json of before the split existed reads back as ``test``."""
    from failmem.config import from_dict, to_dict
    from failmem.train import Trainer as T

    seen = []
    real = T.evaluate

    def spy(self, tasks, episodes, context=None, split="test"):
        seen.append((split, int(val_tasks_of(self.env)[0]) if split == "val" else int(self.env.test_tasks[0])))
        return real(self, tasks, episodes, context, split)

    from failmem.envs.base import val_tasks_of

    monkeypatch.setattr(T, "evaluate", spy)
    cfg = smoke(tmp_path, eval_every_steps=80)
    Trainer(cfg, quiet=True).run()
    rows = list(csv.DictReader(open(cfg.run_dir / "eval_during.csv")))
    # Two evaluations during training on the validation tasks (ids from 64 + 16 on), then the final one on the test.
    assert [r["split"] for r in rows] == ["val", "val"] and seen == [("val", 80), ("val", 80), ("test", 64)]
    seen.clear()
    cfg = smoke(tmp_path, "t", eval_every_steps=80, eval_during_split="test")
    Trainer(cfg, quiet=True).run()
    assert [r["split"] for r in csv.DictReader(open(cfg.run_dir / "eval_during.csv"))] == ["test", "test"]
    assert seen == [("test", 64)] * 3
    old = to_dict(cfg)
    del old["eval_during_split"]
    assert from_dict(old).eval_during_split == "test" and from_dict(to_dict(cfg)).eval_during_split == "test"
    with pytest.raises(ConfigError, match="--eval-during-split must be one of val, test"):
        Trainer(smoke(tmp_path, "bad", eval_during_split="train"), quiet=True)
