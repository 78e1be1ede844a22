"""The ``failmem`` command: train, eval, bench.

Each command is a typed function parsed by tyro (``failmem COMMAND --help`` lists its options). Bad input
ends with one line on stderr that names the option and the allowed values, and exit status 2.
"""

from __future__ import annotations

import contextlib
import json
import sys
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Annotated

import tyro

from failmem.console import emit_json, json_stdout
from failmem.envs import registry
from failmem.errors import CheckpointNotWritten, ConfigError, RunsFailed, RunStopped, TrainingDiverged, check_choice

USAGE = """usage: failmem COMMAND [OPTIONS]

commands:
  train         train an agent with PPO over trials (default: the memory agent, CPU preset, gridworld)
  eval          evaluate a trained run (failmem eval RUN_DIR) or a scripted agent (--agent oracle|teacher|random)
  bench env     measure environment steps per second
  bench train   measure the whole training loop (env, rollout, update)
  compare       train agents x seeds side by side into one results folder (the paper's comparisons)
  video         videos of a trained agent's test episodes with its memory bank and attention
  probe         the failure probe: does a trained agent avoid the object its stored failure ended on?
  export        a trained run's weights and config as a shipped agent (pretrained/)

failmem COMMAND --help lists the options of a command."""


def check_output_path(path: Path, suffixes: tuple[str, ...], option: str) -> Path:
    """``path`` if it ends in one of ``suffixes`` and its folder exists and is writable (ConfigError else)."""
    import os

    path = Path(path)
    if path.suffix.lower() not in suffixes:
        raise ConfigError(f"{option} must end in {' or '.join(suffixes)} (got {str(path)!r})")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir() or not os.access(folder, os.W_OK):
        raise ConfigError(f"{option}: cannot write to {folder} (not a writable directory)")
    return path


# -- train -------------------------------------------------------------------------------------------
def train_command(argv: list[str], prog: str = "failmem train") -> dict:
    from failmem.config import parse_train_config
    from failmem.eval.report import print_table
    from failmem.train import Trainer

    cfg = parse_train_config(argv, prog)
    trainer = Trainer(cfg)
    summary = trainer.run()
    print_table(
        summary,
        title=f"{cfg.agent} on {summary['n_tasks']} held-out tasks after {trainer.env_steps:,} env steps",
    )
    print(f"run directory: {trainer.run_dir}")
    return summary


def bench_train_command(argv: list[str], prog: str = "failmem bench train") -> dict:
    """Time the whole training loop: ``failmem bench train [--preset P] [--rollouts N] [--json] [train options]``."""
    from failmem.bench import bench_train

    json_out = "--json" in argv
    argv = [a for a in argv if a != "--json"]
    rollouts = 5
    if "--rollouts" in argv:
        i = argv.index("--rollouts")
        try:
            rollouts = int(argv[i + 1])
        except (IndexError, ValueError) as err:
            raise ConfigError("--rollouts needs a positive integer") from err
        argv = argv[:i] + argv[i + 2 :]
        if rollouts < 1:
            raise ConfigError(f"--rollouts must be positive (got {rollouts})")
    from failmem.config import parse_train_config

    cfg = parse_train_config(argv, prog)
    result = bench_train(cfg, rollouts)
    if json_out:
        from failmem.console import emit_json

        emit_json(result)
    else:
        print(
            f"{cfg.agent} / {cfg.preset}: {result['env_steps_per_s']:,.0f} env-steps/s "
            f"(rollout {result['rollout_share']:.0%}, update {result['update_share']:.0%} of the time)"
        )
    return result


def set_threads(threads: int) -> None:
    """--threads of eval and video: torch's CPU threads (0: leave torch's default, every core)."""
    from failmem.errors import check_non_negative

    check_non_negative({"--threads": threads})
    if threads:
        import torch

        torch.set_num_threads(threads)


# -- eval --------------------------------------------------------------------------------------------
SCRIPTED_AGENTS = ("oracle", "teacher", "random")
#: A scripted agent's env settings by default: each built-in env's class defaults.
DEFAULT_ENV_SETTINGS = registry.EnvSettings()


def eval_command(
    run_dir: tyro.conf.Positional[Path | None] = None,
    agent: str = "oracle",
    env: str = "gridworld",
    tasks: int | None = None,
    episodes: int = 5,
    seed: int = 0,
    context: str | None = None,
    json_out: Annotated[bool, tyro.conf.arg(name="json")] = False,
    device: str = "auto",
    sample: bool = False,
    split: str = "test",
    workers: int = 0,
    threads: int = 0,
    offset: int = 0,
    trace: Path | None = None,
    bf16: str = "saved",
    settings: Annotated[registry.EnvSettings, tyro.conf.arg(name="")] = DEFAULT_ENV_SETTINGS,
) -> dict:
    """Evaluate on held-out tasks: K episodes each, the memory bank empty at the start.

    Args:
        run_dir: a training run directory (its latest checkpoint) or one checkpoint file of it
            (``RUN/checkpoints/step_*.pt``); when given, its agent is evaluated and --agent/--env are ignored.
        agent: scripted agent when no run_dir is given: oracle, teacher (acts by the env's teacher) or random.
        env: environment of a scripted agent.
        tasks: number of tasks (default: a run's whole split from --offset on, which is 500 held-out tasks at
            the cpu preset and 16 at smoke; 500 for a scripted agent).
        episodes: test episodes per task (K).
        seed: seed of the agent's randomness.
        context: episode (context resets each test episode) or trial (spans them); default: the agent's rule.
        json_out: print one JSON object instead of a table.
        device: auto, cpu or cuda (trained runs).
        sample: trained runs sample their actions (seeded by --seed) instead of taking the most probable one.
        split: test (the held-out tasks), val (the validation tasks: choose between variants on these) or train
            (training tasks, to measure the generalisation gap; trained runs).
        workers: subprocesses stepping a scripted agent's envs (miniworld, reacher); 0: this process.
        threads: torch CPU threads (0: all cores; 1 beside a training run), as for failmem train.
        offset: start at this task of the split (trained runs).
        trace: save every step to this .npz file: actions, action probabilities, the memory readers'
            attention over the bank's slots and which slots were filled (trained runs;
            ``failmem.eval.trace`` describes the arrays).
        bf16: how the run's convolutions compute here (as --device says where): saved (the run's own
            --model.bf16), auto (bf16 where this device computes it natively, fp32 elsewhere), on or off.
        settings: a scripted agent's env settings (``--gridworld.num-blocks 8``; a run evaluates on its own).
    """

    from failmem.eval.report import print_table
    from failmem.eval.runner import evaluate_scripted
    from failmem.report.trained import evaluate_checkpoint

    set_threads(threads)
    if trace is not None and run_dir is None:
        raise ConfigError("--trace needs a RUN_DIR (the scripted agents have no probabilities or attention)")
    tracer = None
    if trace is not None:
        from failmem.eval.trace import Tracer

        trace = check_output_path(trace, (".npz",), "--trace")
        tracer = Tracer(episodes)
    if run_dir is not None and settings != DEFAULT_ENV_SETTINGS:
        raise ConfigError(
            f"{run_dir} is evaluated on its own env settings (its config.json); the env flags are for "
            "a scripted agent (--agent oracle, teacher or random without a RUN_DIR)"
        )
    if run_dir is not None:
        summary = evaluate_checkpoint(
            run_dir,
            tasks=tasks,
            episodes=episodes,
            context=context,
            device=device,
            seed=seed,
            greedy=not sample,
            split=split,
            offset=offset,
            tracer=tracer,
            bf16=bf16,
        )
        if tracer is not None:
            tracer.save(trace, tracer.result)
            summary["trace"] = str(trace)
    else:
        if agent not in SCRIPTED_AGENTS:
            raise ConfigError(f"--agent must be one of {', '.join(SCRIPTED_AGENTS)} without a RUN_DIR (got {agent!r})")
        if split != "test":
            raise ConfigError(
                f"--split {split} chooses a run's tasks; a scripted agent (no RUN_DIR) is evaluated on the env's "
                "held-out tasks: use --split test"
            )
        summary = evaluate_scripted(
            agent,
            env,
            tasks=500 if tasks is None else tasks,
            episodes=episodes,
            seed=seed,
            context=context or "episode",
            workers=workers,
            settings=settings,
        )
    if json_out:
        emit_json(summary)
    else:
        which = {"test": "held-out (test)", "val": "validation", "train": "training"}.get(split, split)
        print_table(summary, title=f"evaluation on {summary['n_tasks']} {which} tasks")
    return summary


# -- video -------------------------------------------------------------------------------------------
def default_video_path(run: Path, split: str) -> Path:
    """RUN/videos/SPLIT.mp4; for a shipped agent (``shipped.json``, written by ``failmem export``: the
    folder may be part of a checkout, like pretrained/), runs/videos/NAME-SPLIT.mp4 under the working
    directory, where runs go."""
    if (run / "shipped.json").exists():
        return Path("runs") / "videos" / f"{run.resolve().name}-{split}.mp4"
    return run / "videos" / f"{split}.mp4"


def video_command(
    run_dir: tyro.conf.Positional[Path],
    tasks: int = 4,
    episodes: int = 5,
    split: str = "test",
    offset: int = 0,
    out: Path | None = None,
    fps: int = 4,
    context: str | None = None,
    sample: bool = False,
    seed: int = 0,
    device: str = "auto",
    threads: int = 0,
    bf16: str = "saved",
) -> dict:
    """Videos of a trained agent's test episodes: its view, its memory bank and its attention on it.

    Args:
        run_dir: a training run directory (its latest checkpoint) or one checkpoint file of it.
        tasks: tasks to film (one video each).
        episodes: test episodes per task (K).
        split: test (the held-out tasks), val (the validation tasks) or train.
        offset: start at this task of the split.
        out: the video, .mp4 or .gif (default RUN_DIR/videos/SPLIT.mp4; for a shipped agent, a folder of
            ``failmem export``, runs/videos/NAME-SPLIT.mp4, so that a checkout stays clean); with several tasks
            each gets ``-task{ID}`` before the suffix.
        fps: frames (env steps) per second.
        context: episode or trial; default: the agent's rule.
        sample: sample the actions (seeded by --seed) instead of taking the most probable one.
        seed: seed of the agent's randomness.
        device: auto, cpu or cuda.
        threads: torch CPU threads (0: all cores).
        bf16: how the run's convolutions compute here (as --device says where): saved (the run's own
            --model.bf16), auto (bf16 where this device computes it natively, fp32 elsewhere), on or off.
    """
    from failmem.algos.agents import agent_spec
    from failmem.eval.trace import Tracer
    from failmem.report.trained import evaluate_checkpoint
    from failmem.report.video import FrameComposer, task_video, write_video
    from failmem.runs import find_checkpoint, run_dir_of

    set_threads(threads)
    if fps < 1:
        raise ConfigError(f"--fps must be positive (got {fps})")
    find_checkpoint(run_dir)  # a bad run directory is one line before anything is written into it
    if out is None:
        out = default_video_path(run_dir_of(run_dir), split)
        out.parent.mkdir(parents=True, exist_ok=True)
    out = check_output_path(out, (".mp4", ".gif"), "--out")
    tracer = Tracer(episodes, frames=True)
    summary = evaluate_checkpoint(
        run_dir, tasks=tasks, episodes=episodes, context=context, device=device, seed=seed, greedy=not sample,
        split=split, offset=offset, tracer=tracer, bf16=bf16,
    )  # fmt: skip
    # Each bank's name, N and L, from the snapshots the trace recorded (the first is the start's).
    reads = tracer.segments[0].banks[0][2]
    banks = [
        (admit, read.slot_mask.shape[1], read.step_mask.shape[0])
        for (admit, _), read in zip(agent_spec(summary["agent"]).banks, reads)
    ]
    action_names = object_names = None
    if summary["env"] == "gridworld":
        from failmem.envs.gridworld import ACTION_NAMES, PALETTE_NAMES

        action_names, object_names = ACTION_NAMES, (lambda k: PALETTE_NAMES[k])
    first = tracer.segments[0].rows[0]
    num_actions = first["probs"].shape[-1] if "probs" in first else 0
    composer = FrameComposer(num_actions, banks, action_names, object_names)
    task_ids = tracer.task_ids
    written = []
    for i, task in enumerate(task_ids):
        path = out if len(task_ids) == 1 else out.with_name(f"{out.stem}-task{task}{out.suffix}")
        write_video(task_video(tracer, i, composer, tracer.result), path, fps)
        written.append(str(path))
    for path in written:
        print(path)
    return summary | {"videos": written}


# -- probe -------------------------------------------------------------------------------------------
def probe_command(
    run_dir: tyro.conf.Positional[Path],
    tasks: int | None = None,
    threads: int = 0,
    json_out: Annotated[bool, tyro.conf.arg(name="json")] = False,
    device: str = "auto",
    bf16: str = "saved",
) -> dict:
    """The failure probe: does a trained agent avoid the object its stored failure ended on?

    With the run's latest weights, frozen and greedy, for each trap k of each held-out task: one first
    episode whose bank holds a single failed walk onto k, acted by the env's teacher (``shown``), the same
    with a failure on every trap (``all``) and with an empty bank (``empty``) (:mod:`failmem.report.probe`). An
    agent that reads its bank ends ``shown`` episodes on k far less often than ``empty`` ones, and ``all``
    ones on the goal.

    Args:
        run_dir: a training run directory (its latest checkpoint) or one checkpoint file of it, on an env
            with a teacher (the gridworld, the room, the arm).
        tasks: held-out tasks to probe (default: all of the run's).
        threads: torch CPU threads (0: all cores; 1 beside a training run).
        json_out: print one JSON object instead of a table.
        device: auto, cpu or cuda (where the probe runs, not where the run trained).
        bf16: how the run's convolutions compute here (as --device says where): saved (the run's own
            --model.bf16), auto (bf16 where this device computes it natively, fp32 elsewhere), on or off.
    """
    from failmem.report.probe import probe_run

    set_threads(threads)
    result = probe_run(run_dir, tasks, bf16, device)
    if json_out:
        emit_json(result)
    else:
        print(f"{result['agent']} after {result['env_steps']:,} env steps: how its first episode ends")
        print(f"{'bank holds':<28} {'episodes':>8} {'on k':>7} {'on goal':>8} {'other':>7} {'no hit':>7}")
        names = {"shown": "one failure, on trap k", "all": "a failure on every trap", "empty": "nothing"}
        for key, label in names.items():
            r = result[key]
            print(
                f"{label:<28} {r['episodes']:>8} {r['on_shown']:>7.3f} {r['on_goal']:>8.3f} "
                f"{r['on_other']:>7.3f} {r['no_hit']:>7.3f}"
            )
        print("(on k: the trap shown, or last shown; for an empty bank the same trap k)")
        if result.get("walks_missed"):
            print(f"left out: {result['walks_missed']} (task, trap) pairs whose teacher's walk ended elsewhere")
    return result


# -- export ------------------------------------------------------------------------------------------
def export_command(run_dir: tyro.conf.Positional[Path], out: tyro.conf.Positional[Path]) -> dict:
    """A trained run as a shipped agent: its latest weights and config, its small files and its reports of
    those weights (eval*.json, failure_probe*.json), in a new run directory that failmem eval, video and
    probe take (no optimiser state or banks: it does not resume).

    Args:
        run_dir: a training run directory (or one checkpoint file of it).
        out: the new folder.
    """
    from failmem.runs import export_agent

    path = export_agent(run_dir, out)
    print(f"{path} ({path.stat().st_size / 1e6:.1f} MB)")
    return {"checkpoint": str(path)}


# -- compare -----------------------------------------------------------------------------------------
def compare_command(
    spec: str = "gridworld-cpu",
    out: Path | None = None,
    variants: str | None = None,
    seeds: str | None = None,
    total_steps: int | None = None,
    env: str | None = None,
    parallel: int = 2,
    threads: int = 1,
    backend: str = "local",
    address: str | None = None,
    cpus_per_run: float = 1.0,
    gpus_per_run: float = 0.0,
    aggregate_only: bool = False,
    finished_only: bool = False,
    quiet: bool = False,
) -> dict:
    """Train agents x seeds side by side and aggregate their results into one folder (resumable).

    Args:
        spec: a named comparison (``failmem.experiments.specs.SPECS``; docs/results/README.md names what
            each measured).
        out: the results folder (default: runs/compare-SPEC).
        variants: comma-separated subset of the spec's variants (default: all).
        seeds: comma-separated seeds (default: the spec's).
        total_steps: env steps per run (default: the spec's); raising it later extends finished runs.
        env: the environment of every run instead of the spec's: a built-in name, ``package.module:factory``
            or an entry point of the ``failmem.envs`` group (docs/tasks.md).
        parallel: runs trained at once (with ``--backend ray`` and no address: the local Ray instance gets
            parallel * cpus_per_run CPUs).
        threads: torch threads per run.
        backend: ``local`` (subprocesses on this machine) or ``ray`` (a Ray task per run; ``pip install -e
            '.[ray]'``; docs/scaling.md). Either trains the same runs into the same folder.
        address: the Ray cluster to join (``ray://HOST:10001`` or ``auto``); default: a local instance.
            The run directories must be on storage every node can read (``--out`` on a shared file system).
        cpus_per_run: CPUs each Ray task holds.
        gpus_per_run: GPUs each Ray task holds (with ``--device cuda`` among the spec's flags, or ``auto``).
        aggregate_only: only rebuild the tables and plots from what the runs have written.
        finished_only: leave the runs still training out of the curves too, so that the folder can be rebuilt
            from its finished runs alone (what to commit while some runs are still training).
        quiet: no progress lines.

    The tables and plots cover every run of the spec in the folder (its variants, and its seeds with
    ``seeds``), not only the ones trained by this call.
    """
    from failmem.experiments.compare import aggregate, oversubscription, run_all, select
    from failmem.experiments.specs import SPECS

    if spec not in SPECS:
        raise ConfigError(f"--spec must be one of {', '.join(SPECS)} (got {spec!r})")
    if parallel < 1 or threads < 1:
        raise ConfigError(f"--parallel and --threads must be positive (got {parallel}, {threads})")
    from failmem.experiments.backends import BACKENDS

    check_choice("--backend", backend, BACKENDS)
    if cpus_per_run <= 0 or gpus_per_run < 0:
        raise ConfigError(
            f"--cpus-per-run must be positive and --gpus-per-run not negative (got {cpus_per_run}, {gpus_per_run})"
        )
    if backend == "local" and (address is not None or gpus_per_run > 0):
        raise ConfigError("--address and --gpus-per-run are options of --backend ray")
    warning = oversubscription(backend, parallel, threads, cpus_per_run)
    if warning and not aggregate_only:
        print(f"warning: {warning}", file=sys.stderr)
    chosen = select(SPECS[spec], variants, seeds, total_steps)
    if env is not None:
        from failmem.envs.registry import check_env_name

        check_env_name(env)  # before any run starts: a bad name is one line now, not one per run later
        chosen = replace(chosen, env=env)
    whole = replace(chosen, variants=SPECS[spec].variants, seeds=tuple(sorted({*SPECS[spec].seeds, *chosen.seeds})))
    out = Path(out) if out is not None else Path("runs") / f"compare-{spec}"
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.json").write_text(json.dumps({"spec": spec, **asdict(whole)}, indent=2, default=str))
    failed = (
        []
        if aggregate_only
        else run_all(chosen, out, parallel, threads, quiet, backend, address, cpus_per_run, gpus_per_run)
    )
    result = aggregate(whole, out, finished_only=finished_only)
    result["failed"] = [r.name for r in failed]
    if not quiet:
        from failmem.eval.report import print_comparison

        print_comparison(result["summary"], result["k"])
        print(f"results: {out} ({result['runs']} of {result['planned']} runs finished)")
    if failed:
        stopped = [r.name for r in failed if r.stopped]
        broken = [r.name for r in failed if not r.stopped]
        parts = [f"{len(broken)} runs failed: {', '.join(broken)} (their train.log says why)"] if broken else []
        if stopped:
            names = ", ".join(stopped)
            parts.append(f"{len(stopped)} runs stopped from outside: {names} (the same command resumes them)")
        raise RunsFailed("; ".join(parts))
    return result


# -- bench -------------------------------------------------------------------------------------------
def bench_env_command(
    env: str = "gridworld",
    cell_px: int = 4,
    num_envs: int = 64,
    steps: int = 2000,
    seed: int = 0,
    json_out: Annotated[bool, tyro.conf.arg(name="json")] = False,
    workers: int = 0,
) -> dict:
    """Environment steps per second with random actions (episodes end and restart as in training).

    Args:
        env: environment name.
        cell_px: pixels per grid cell (gridworld): 4 gives 64x64x3, 1 gives 16x16x3.
        num_envs: envs stepped together (B).
        steps: batched steps to time.
        seed: seed of the actions and tasks.
        json_out: print one JSON object.
        workers: subprocesses stepping the envs (miniworld, reacher); 0: this process.
    """
    from failmem.bench import bench_env

    result = bench_env(env, cell_px=cell_px, num_envs=num_envs, steps=steps, seed=seed, workers=workers)
    if json_out:
        emit_json(result)
    else:
        rate = result["env_steps_per_s"]
        where = f", {workers} workers" if workers else ""
        print(f"{result['env']} obs {result['obs_shape']} x {num_envs} envs{where}: {rate:,.0f} env-steps/s")
    return result


def _commands() -> dict[str, Callable[[list[str], str], object]]:
    """Command name -> runner(argv, prog). train and bench train parse their own presets first."""

    def parsed(fn):
        return lambda argv, prog: tyro.cli(fn, args=argv, prog=prog)

    return {
        "train": train_command,
        "eval": parsed(eval_command),
        "bench env": parsed(bench_env_command),
        "bench train": bench_train_command,
        "compare": parsed(compare_command),
        "video": parsed(video_command),
        "probe": parsed(probe_command),
        "export": parsed(export_command),
    }


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0
    name, rest = argv[0], argv[1:]
    if name == "bench":
        if not rest or rest[0] not in ("env", "train"):
            print("failmem: error: bench needs a target: env or train", file=sys.stderr)
            return 2
        name, rest = f"bench {rest[0]}", rest[1:]
    commands = _commands()
    if name not in commands:
        print(
            f"failmem: error: unknown command {name!r}; "
            "choose from train, eval, video, probe, export, bench env, bench train, compare",
            file=sys.stderr,
        )
        return 2
    quiet = json_stdout() if "--json" in rest else contextlib.nullcontext()
    try:
        with quiet:
            commands[name](rest, f"failmem {name}")
    except ConfigError as err:
        print(f"failmem {name}: error: {err}", file=sys.stderr)
        return 2
    except (TrainingDiverged, RunsFailed, CheckpointNotWritten) as err:
        print(f"failmem {name}: {err}", file=sys.stderr)
        return 1
    except RunStopped as err:
        print(f"failmem {name}: {err}", file=sys.stderr)
        return 128 + err.signum
    except KeyboardInterrupt:
        print(f"failmem {name}: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
