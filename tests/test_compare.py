"""``failmem compare``: runs, resumes and aggregates a comparison end to end (smoke size)."""

import csv
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from conftest import run_cli

from failmem.errors import ConfigError
from failmem.eval.metrics import mean_ci
from failmem.experiments.compare import aggregate, oversubscription, select
from failmem.experiments.specs import SPECS


def cli(*args, check=True):
    proc = run_cli(*args, check=False)
    if check:
        assert proc.returncode == 0, proc.stderr[-2000:] + proc.stdout[-2000:]
    return proc


def write_eval(run, success_by_episode, modes, env_steps=240):
    """A finished run's eval.json on 16 tasks (the intervals do not matter here)."""
    ev = {"env_steps": env_steps, "n_tasks": 16, "success_by_episode": success_by_episode}
    ev["success_by_episode_ci95"] = [[0.0, 1.0]] * len(success_by_episode)
    ev.update(error_modes=modes, error_modes_ci95={m: [0.0, 1.0] for m in modes})
    (run / "eval.json").write_text(json.dumps(ev))


def test_compare_trains_resumes_and_aggregates(tmp_path):
    out = tmp_path / "cmp"
    args = ("compare", "--spec", "smoke", "--out", str(out), "--variants", "memory,memory-L20", "--seeds", "0")
    first = cli(*args, "--total-steps", "80")
    # The tables cover the folder's whole spec (3 variants x 2 seeds), not only the runs this call trained.
    assert "2 to train" in first.stdout and "2 of 6 runs finished" in first.stdout
    # A larger budget extends the finished runs from their checkpoints instead of starting over.
    second = cli(*args, "--total-steps", "160")
    assert "0 runs finished, 2 to train" in second.stdout
    for name in ("memory-s0", "memory-L20-s0"):
        rows = list(csv.DictReader(open(out / "runs" / name / "progress.csv")))
        assert [int(r["env_steps"]) for r in rows] == [80, 160]
        assert "resuming" in (out / "runs" / name / "train.log").read_text()
    config = json.loads((out / "runs" / "memory-L20-s0" / "config.json").read_text())
    assert config["memory"]["length"] == 20 and config["threads"] == 1
    third = cli(*args, "--total-steps", "160")
    assert "2 runs finished, 0 to train" in third.stdout
    runs = list(csv.DictReader(open(out / "runs.csv")))
    assert sorted(r["variant"] for r in runs) == ["memory", "memory-L20"] and all(r["env_steps"] == "160" for r in runs)
    summary = list(csv.DictReader(open(out / "summary.csv")))
    assert {"success_ep1", "success_ep1_lo", "NoHit"} <= set(summary[0])
    table = (out / "summary.md").read_text().splitlines()
    assert table[0].startswith("| variant | seeds | ep 1 |") and len(table) == 2 + len(summary)
    first = next(r for r in summary if r["variant"] == "memory")
    assert f"{float(first['success_ep1']):.3f} [{float(first['success_ep1_lo']):.3f}," in "".join(table)
    # The final evaluation, held-out Success over training, and the end of training.
    assert (out / "runs.md").read_text().count("memory-L20-s0 |") == 3
    curves = list(csv.DictReader(open(out / "learning_curves.csv")))
    assert {r["variant"] for r in curves} == {"memory", "memory-L20"}
    during = list(csv.DictReader(open(out / "error_modes_during.csv")))
    assert sorted({int(r["env_steps"]) for r in during}) == [80, 160]
    for png in ("learning_curves.png", "success_by_episode.png", "error_modes.png"):
        assert (out / png).stat().st_size > 10_000, png


def test_compare_bad_input_is_one_line():
    bad = cli("compare", "--spec", "fig9", check=False)
    assert bad.returncode == 2 and f"--spec must be one of {', '.join(SPECS)} (got" in bad.stderr
    with pytest.raises(ConfigError, match="--variants: unknown dqn"):
        select(SPECS["smoke"], "memory,dqn", None, None)
    with pytest.raises(ConfigError, match="--seeds must be comma-separated integers"):
        select(SPECS["smoke"], None, "a,b", None)


def test_more_torch_threads_than_cores_is_warned_about():
    assert oversubscription("local", 2, 1, 1.0, cpus=2) is None
    warning = oversubscription("local", 2, 2, 1.0, cpus=2)
    assert "--parallel 2 x --threads 2 = 4 torch threads on 2 cores" in warning
    assert oversubscription("ray", 8, 2, 2.0) is None  # Ray places the tasks on the CPUs they hold
    assert "set --cpus-per-run 4" in oversubscription("ray", 1, 4, 1.0)


def test_mean_ci_is_the_t_interval():
    m, lo, hi = mean_ci([0.2, 0.4, 0.6])
    assert m == pytest.approx(0.4) and hi - m == pytest.approx(4.302653 * 0.2 / 3**0.5, rel=1e-6)
    assert mean_ci([0.5]) == (0.5, 0.5, 0.5)


def test_the_paper_comparison_has_every_agent():
    names = {v.agent for v in SPECS["gridworld-cpu"].variants}
    assert names == {
        "memory",
        "snail",
        "snail-cat",
        "ppo-finetune",
        "ppo-finetune-attn",
        "memory-sf",
        "memory-sf-mix",
        "rl2",
    }
    assert any(v.args == ("--memory.length", "80") for v in SPECS["gridworld-cpu"].variants)


def test_a_run_still_training_enters_the_curve_as_far_as_it_got(tmp_path):
    spec = select(SPECS["smoke"], "memory", "0,1", None)
    for seed, values in ((0, [0.1, 0.3, 0.5]), (1, [0.3, 0.5])):
        run = tmp_path / "runs" / f"memory-s{seed}"
        run.mkdir(parents=True)
        rows = "".join(f"{80 * (i + 1)},{v}\n" for i, v in enumerate(values))
        (run / "progress.csv").write_text("env_steps,train_success\n" + rows)
    aggregate(spec, tmp_path, window=1)
    curve = list(csv.DictReader(open(tmp_path / "learning_curves.csv")))
    assert [(int(r["env_steps"]), int(r["seeds"])) for r in curve] == [(80, 2), (160, 2), (240, 1)]
    assert [float(r["train_success"]) for r in curve] == pytest.approx([0.2, 0.4, 0.5])


def test_the_final_evaluation_ends_the_error_mode_curve(tmp_path):
    spec = select(SPECS["smoke"], "memory", "0", 240)
    run = tmp_path / "runs" / "memory-s0"
    run.mkdir(parents=True)
    (run / "eval_during.csv").write_text("env_steps,Success,EndDiff,EndSame,NoHit\n80,0.1,0.2,0.3,0.4\n")
    write_eval(run, [0.5], {"Success": 0.5, "EndDiff": 0.1, "EndSame": 0.2, "NoHit": 0.2})
    aggregate(spec, tmp_path)
    during = list(csv.DictReader(open(tmp_path / "error_modes_during.csv")))
    assert [(int(r["env_steps"]), float(r["Success"])) for r in during] == [(80, 0.1), (240, 0.5)]


def test_runs_md_has_each_run_and_its_later_success(tmp_path):
    spec = select(SPECS["smoke"], "memory", "0", 240)
    run = tmp_path / "runs" / "memory-s0"
    run.mkdir(parents=True)
    (run / "eval_during.csv").write_text("env_steps,Success,EndDiff,EndSame,NoHit\n80,0.1,0.2,0.3,0.4\n")
    write_eval(run, [0.25, 0.5], {"Success": 0.625, "EndDiff": 0.125, "EndSame": 0.125, "NoHit": 0.125})
    aggregate(spec, tmp_path)
    lines = (tmp_path / "runs.md").read_text().splitlines()
    assert lines[0].endswith("| later success after a failed ep 1 |")
    # (Success - ep 1) / (1 - ep 1) = (0.625 - 0.25) / 0.75
    assert lines[2] == "| memory-s0 | 0.250 | 0.500 | 0.625 | 0.125 | 0.125 | 0.125 | 0.500 |"
    assert "| run | 80 | 240 |" in lines and lines[-1] == "| memory-s0 | 0.100 | 0.625 |"


def test_runs_md_reports_the_end_of_training_from_progress_csv(tmp_path):
    spec = select(SPECS["smoke"], "memory", "0", 240)
    run = tmp_path / "runs" / "memory-s0"
    run.mkdir(parents=True)
    (run / "progress.csv").write_text(
        "env_steps,train_success,trial_return,entropy,approx_kl,explained_variance\n"
        "80,0.9,9.0,9.0,0.9,0.9\n160,0.2,1.0,1.2,0.001,0.5\n240,0.4,3.0,1.0,0.003,-0.1\n"
    )
    write_eval(run, [0.5], {"Success": 0.5, "EndDiff": 0.1, "EndSame": 0.2, "NoHit": 0.2})
    aggregate(spec, tmp_path, window=2)  # the first row is outside the window
    lines = (tmp_path / "runs.md").read_text().splitlines()
    assert "mean of the last 2 rollouts" in lines[-5]
    assert lines[-3] == "| run | train_success | trial_return | entropy | approx_kl | explained_variance |"
    assert lines[-1] == "| memory-s0 | 0.300 | 2.00 | 1.100 | 0.0020 | 0.20 |"


def test_a_subset_aggregates_the_whole_folder_and_finished_only_leaves_training_runs_out(tmp_path):
    for name, steps in (("memory-s0", 240), ("snail-s1", 80)):  # one finished run, one still training
        run = tmp_path / "runs" / name
        run.mkdir(parents=True)
        (run / "progress.csv").write_text(
            "env_steps,train_success\n" + "".join(f"{s},0.5\n" for s in range(80, steps + 1, 80))
        )
    write_eval(tmp_path / "runs" / "memory-s0", [0.5], {"Success": 0.5, "EndDiff": 0.1, "EndSame": 0.2, "NoHit": 0.2})
    args = ("compare", "--spec", "smoke", "--out", str(tmp_path), "--total-steps", "240", "--aggregate-only")
    assert "1 of 6 runs finished" in cli(*args, "--variants", "snail", "--seeds", "1").stdout
    assert {r["variant"] for r in csv.DictReader(open(tmp_path / "learning_curves.csv"))} == {"memory", "snail"}
    assert json.loads((tmp_path / "compare.json").read_text())["seeds"] == [0, 1]
    cli(*args, "--finished-only")
    assert {r["variant"] for r in csv.DictReader(open(tmp_path / "learning_curves.csv"))} == {"memory"}


def _smoke_with(monkeypatch, *variants):
    """Register a smoke-size spec named ``test-spec`` with these variants (in this process)."""
    from dataclasses import replace

    from failmem.experiments import specs

    monkeypatch.setitem(specs.SPECS, "test-spec", replace(SPECS["smoke"], variants=variants, seeds=(0,)))


def test_every_run_is_checked_before_any_starts(tmp_path, monkeypatch):
    """A bad flag, or a value out of range, in any variant of a spec is a one-line error naming the run,
    and no run has started."""
    from failmem.cli import compare_command
    from failmem.experiments.specs import Variant

    for bad, why in (
        (("--ppo.bogus", "3"), "run late-s0 of the spec: Unrecognized options: --ppo.bogus, 3"),
        (("--memory.length", "0"), "run late-s0 of the spec: --memory.length must be positive"),
    ):
        _smoke_with(monkeypatch, Variant("memory", "memory"), Variant("late", "memory", bad))
        with pytest.raises(ConfigError, match=why.replace(".", r"\.")):
            compare_command("test-spec", out=tmp_path / "cmp", quiet=True)
        assert not (tmp_path / "cmp" / "runs").exists()
    with pytest.raises(ConfigError, match="--backend must be one of local, ray"):
        compare_command("smoke", out=tmp_path / "cmp", backend="slurm", quiet=True)


def test_a_failed_run_is_reported_with_its_log_and_the_others_go_on(tmp_path, monkeypatch, capsys):
    """A run that fails only once it runs (no layout fits a 2x2 grid) is named with the end of its log; the
    other run of the spec finishes, and the command ends with RunsFailed."""
    from failmem.cli import compare_command
    from failmem.errors import RunsFailed
    from failmem.experiments.specs import Variant

    _smoke_with(monkeypatch, Variant("tiny", "memory", ("--gridworld.size", "2")), Variant("memory", "memory"))
    with pytest.raises(RunsFailed, match="1 runs failed: tiny-s0"):
        compare_command("test-spec", out=tmp_path / "cmp", parallel=1, quiet=True)
    err = capsys.readouterr().err
    assert "FAILED tiny-s0 (exit 2); the end of its log:" in err and "no layout where every block" in err
    assert (tmp_path / "cmp" / "runs" / "memory-s0" / "eval.json").is_file()


def test_a_stopped_comparison_says_which_runs_it_stopped(tmp_path):
    """SIGTERM to the process running the local queue: its run is stopped with it (no orphan keeps
    training), and its output names the run and how long it had trained."""
    run_dir = tmp_path / "long"
    script = (
        "from pathlib import Path\n"
        "from failmem.experiments.backends import Job, run_local, sigterm_as_interrupt\n"
        f"args = ['--preset', 'smoke', '--total-steps', '100000000', '--run-dir', {str(run_dir)!r}]\n"
        "with sigterm_as_interrupt():  # as compare.run_all calls every backend\n"
        f"    run_local([Job('long-s0', args, Path({str(tmp_path / 'long.log')!r}))], 1, lambda line, error=False: "
        "print(line, flush=True))\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    child, out, err = _sigterm_once_training(proc, run_dir)
    assert proc.returncode != 0 and "KeyboardInterrupt" in err
    assert "started long-s0" in out and "stopped long-s0 after" in out
    assert not Path(f"/proc/{child}").exists()  # run_local waited for it
    from failmem.runs import load_checkpoint  # the run ended its iteration and wrote its checkpoint there

    rows = list(csv.DictReader(open(run_dir / "progress.csv")))
    assert rows and load_checkpoint(run_dir / "checkpoints" / "latest.pt")["env_steps"] == int(rows[-1]["env_steps"])
    assert "failmem train: stopped at env step" in (tmp_path / "long.log").read_text()


def test_sigterm_as_interrupt_raises_inside_and_restores_the_handler_after():
    import os
    import signal
    import time

    from failmem.experiments.backends import sigterm_as_interrupt

    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt), sigterm_as_interrupt():
        os.kill(os.getpid(), signal.SIGTERM)  # the handler runs before the next line
        time.sleep(5)
    assert signal.getsignal(signal.SIGTERM) is before


def _sigterm_once_training(proc, run_dir, timeout: float = 180) -> tuple[int, str, str]:
    """Wait until ``proc`` (a comparison or queue, text pipes) has begun training into run_dir, send it
    SIGTERM and wait for it to end: (the training process's pid, stdout, stderr)."""
    import signal
    import time

    deadline = time.monotonic() + timeout
    progress = run_dir / "progress.csv"

    def rows() -> int:  # the header is written before the stop handler is in place; a row only after it
        return len(progress.read_text().splitlines()) - 1 if progress.is_file() else 0

    while rows() < 1:  # training has begun: its first rollout is logged
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.poll() else "timeout"
        time.sleep(0.2)
    child = _pid_of_run(run_dir)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    return child, stdout, stderr


def _pid_of_run(run_dir) -> int:
    """The pid of the ``failmem train`` process training into run_dir."""
    import os

    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            cmd = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")
        except OSError:
            continue
        if b"train" in cmd and str(run_dir).encode() in cmd:
            return int(pid)
    raise AssertionError(f"no training process for {run_dir}")


def test_a_stopped_ray_comparison_says_which_runs_it_stopped(tmp_path):
    """SIGTERM to ``failmem compare --backend ray``: run_all turns it into an interrupt, the Ray backend
    cancels its task, says which run it stopped, and the run's training process goes with its worker."""
    import os
    import time

    if not os.environ.get("CI"):  # CI installs the ray extra: there, a missing Ray fails the test
        pytest.importorskip("ray")

    out = tmp_path / "ray"
    args = ["compare", "--spec", "smoke", "--variants", "memory", "--seeds", "0", "--total-steps", "100000000"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "failmem.cli", *args, "--out", str(out), "--backend", "ray", "--parallel", "1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    child, stdout, stderr = _sigterm_once_training(proc, out / "runs" / "memory-s0")
    assert proc.returncode != 0, stderr[-2000:]
    assert "submitted memory-s0" in stdout and "stopped memory-s0 after" in stdout, stdout[-2000:]
    deadline = time.monotonic() + 30
    while Path(f"/proc/{child}").exists() and time.monotonic() < deadline:  # killed with its worker
        time.sleep(0.2)
    assert not Path(f"/proc/{child}").exists()


@pytest.mark.slow
def test_ray_backend_finishes_a_run_whose_worker_was_killed(tmp_path):
    """On a local Ray instance with 2 CPUs: the Ray worker training memory-s0 is killed mid-way. The command
    reports that run (and finishes the other); run again, it resumes memory-s0 from its checkpoint, and the
    result equals an uninterrupted run's (trained by the local backend).

    Slow (about 90 s on 2 cores, the suite's longest): CI keeps the Ray backend's SIGTERM test above and the
    local SIGKILL-resume test of test_train.py; this one runs with `pytest -m slow`."""
    import os
    import signal
    import time

    if not os.environ.get("CI"):  # CI installs the ray extra: there, a missing Ray fails the test
        pytest.importorskip("ray")

    from failmem.runs import load_checkpoint

    out = tmp_path / "ray"
    args = ["compare", "--spec", "smoke", "--variants", "memory,snail", "--seeds", "0", "--total-steps", "2400"]
    ray_args = [*args, "--out", str(out), "--backend", "ray", "--parallel", "2"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "failmem.cli", *ray_args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    run_dir = out / "runs" / "memory-s0"
    latest = run_dir / "checkpoints" / "latest.pt"
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and not (latest.exists() and load_checkpoint(latest)["env_steps"] >= 320):
        time.sleep(0.1)
    worker = int(open(f"/proc/{_pid_of_run(run_dir)}/stat").read().rsplit(")", 1)[1].split()[1])  # its parent
    os.kill(worker, signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 1, stderr[-2000:]
    assert "FAILED memory-s0 (" in stderr and "the end of its log:" in stderr
    assert load_checkpoint(latest)["env_steps"] < 2400 and not (run_dir / "eval.json").exists()
    assert (out / "runs" / "snail-s0" / "eval.json").is_file()
    again = cli(*ray_args)
    assert "1 runs finished, 1 to train" in again.stdout
    assert "resuming" in (run_dir / "train.log").read_text()
    cli(*args, "--out", str(tmp_path / "local"))
    mine = json.loads((run_dir / "eval.json").read_text())
    whole = json.loads((tmp_path / "local" / "runs" / "memory-s0" / "eval.json").read_text())
    for key in ("success_by_episode", "return_by_episode", "length_by_episode", "error_modes", "env_steps"):
        assert mine[key] == whole[key], key
    losses = [
        [r["policy_loss"] for r in csv.DictReader(open(d / "runs" / "memory-s0" / "progress.csv"))]
        for d in (out, tmp_path / "local")
    ]
    assert losses[0] == losses[1] and len(losses[0]) == 30


def test_every_named_spec_passes_the_checks(tmp_path):
    """The named specs, the paper-scale one included, parse and validate run by run."""
    from failmem.experiments.compare import check_runs, plan

    for name, spec in SPECS.items():
        check_runs(spec, plan(spec, tmp_path / name), threads=1)
    assert SPECS["gridworld-paper"].preset == "paper" and SPECS["gridworld-paper"].total_steps == 100_000_000


def test_a_variant_with_its_own_budget_trains_to_it_and_finishes_there(tmp_path):
    """A variant's total_steps is the --total-steps of its runs and the budget that counts them finished;
    --total-steps on the command line sets every variant's."""
    from failmem.experiments.compare import Run, select
    from failmem.experiments.specs import Variant

    spec = replace(SPECS["smoke"], variants=(Variant("memory", "memory"), Variant("long", "memory", (), 400)))
    short, long = (Run(v, 0, tmp_path / v.name) for v in spec.variants)
    args = long.train_args(spec, 1)
    assert args[args.index("--total-steps") + 1] == "400"
    for run in (short, long):
        run.run_dir.mkdir()
        write_eval(run.run_dir, [0.5], {"Success": 0.5, "EndDiff": 0.1, "EndSame": 0.2, "NoHit": 0.2}, 160)
    assert short.done(spec) and not long.done(spec)
    overridden = select(spec, None, None, 160)
    assert Run(overridden.variants[1], 0, long.run_dir).done(overridden)


@pytest.mark.parametrize("n", [3, 12, 17, 25])
def test_every_variant_of_a_comparison_gets_its_own_colour(n):
    """gridworld-cpu-tested has 12 variants and gridworld-8x8 17: tab10's colours came round again."""
    from failmem.eval.plots import distinct_colours

    colours = distinct_colours(n)
    assert len(colours) == n and len({tuple(round(c, 3) for c in colour) for colour in colours}) == n


def test_a_run_stopped_from_outside_is_told_from_a_failed_one(tmp_path, monkeypatch, capsys):
    """A run sent SIGTERM by someone else (a scheduler, a user) exits 143 at a checkpoint: the comparison
    says it stopped and that the same command resumes it, apart from the runs that failed."""
    import signal

    from failmem.cli import compare_command
    from failmem.errors import RunsFailed
    from failmem.experiments import compare
    from failmem.experiments.backends import Failure, exit_reason

    assert exit_reason(0) is None and exit_reason(2) == "exit 2"
    assert exit_reason(128 + signal.SIGTERM) == "stopped by SIGTERM at a checkpoint; the same command resumes it"
    assert exit_reason(-signal.SIGINT).startswith("stopped by SIGINT; the same command resumes it")
    assert exit_reason(-signal.SIGKILL).startswith("killed by SIGKILL")
    runs = [Failure("a-s0", exit_reason(143), "stopped at env step 320"), Failure("b-s0", exit_reason(1), "boom")]
    assert [r.stopped for r in runs] == [True, False]
    assert runs[0].report().startswith("STOPPED a-s0 (stopped by SIGTERM")
    assert runs[1].report().startswith("FAILED b-s0 (exit 1); the end of its log:\n    boom")
    monkeypatch.setattr(compare, "run_all", lambda *a, **k: runs)
    with pytest.raises(RunsFailed) as err:
        compare_command("smoke", out=tmp_path / "cmp", quiet=True)
    assert str(err.value) == (
        "1 runs failed: b-s0 (their train.log says why); "
        "1 runs stopped from outside: a-s0 (the same command resumes them)"
    )
    monkeypatch.setattr(compare, "run_all", lambda *a, **k: runs[:1])
    with pytest.raises(RunsFailed, match=r"^1 runs stopped from outside: a-s0 \(the same command resumes them\)$"):
        compare_command("smoke", out=tmp_path / "cmp", quiet=True)
