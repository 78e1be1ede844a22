"""Run directories: checkpoints written atomically, the lock, the resume check, and the run's logs.

A run directory holds::

    config.json          the full config
    progress.csv         one row per rollout (env steps, wall time, success, returns, losses, speed)
    tb/                  TensorBoard events
    checkpoints/latest.pt, checkpoints/step_*.pt   written atomically
    eval.json, success_by_episode.png, learning_curve.png   the held-out evaluation at the end
    eval_during.csv      evaluations during training (with --eval-every-steps)
"""

from __future__ import annotations

import csv
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import torch

from failmem.config import TrainConfig, to_dict
from failmem.errors import CheckpointNotWritten, ConfigError, check_choice
from failmem.eval.metrics import ERROR_MODES
from failmem.models.policy import BF16_MODES
from failmem.recovery import NO_TEACHER, env_offers_teacher, field_of, with_fields

PROGRESS_FIELDS = [
    "env_steps",
    "rollouts",
    "wall_s",
    "train_success",
    "train_success_all",
    "trial_return",
    "episodes_per_trial",
    "bank_episodes",
    "policy_loss",
    "value_loss",
    "entropy",
    "approx_kl",
    "clipfrac",
    "grad_norm",
    "explained_variance",
    "first_ratio_dev",
    "goal_loss",
    "goal_acc",
    "shown_loss",
    "shown_acc",
    "hit_loss",
    "hit_acc",
    "path_loss",
    "path_acc",
    "distil_loss",
    "reach_loss",
    "reach_acc",
    "reach_distil_loss",
    "reach_steps_loss",
    "novelty_return",
    "lr",
    "rollout_s",
    "update_s",
    "env_steps_per_s",
    "threads",
]


def atomic_save(obj, path: Path) -> None:
    """torch.save to a temporary file beside ``path``, fsync, then rename over it. Where the write fails (a
    full disk: torch says so in a traceback of its own) the temporary file is removed and
    :class:`CheckpointNotWritten` names the file, the reason and the newest checkpoint left beside it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except (OSError, RuntimeError) as err:  # torch reports a failed write as RuntimeError
        tmp.unlink(missing_ok=True)
        why = _write_failure(err)
        good = sorted((p for p in path.parent.glob("*.pt") if p.is_file()), key=lambda p: p.stat().st_mtime)
        last = f"keeps its last good checkpoint, {good[-1]}" if good else "holds no checkpoint yet"
        raise CheckpointNotWritten(
            f"could not write {path} ({why}); the run directory {path.parent.parent} {last}"
        ) from None


def _write_failure(err: BaseException) -> str:
    """One line for why a write failed: the OS's words where an errno is known (torch wraps them)."""
    code = getattr(err, "errno", None)
    if code is None:  # torch: "PytorchStreamWriter failed writing file data/0: file write failed"
        cause = err.__cause__ or err.__context__
        code = getattr(cause, "errno", None)
    if code:
        return os.strerror(code)
    return (str(err).strip().splitlines() or [type(err).__name__])[0][:160]


class DamagedCheckpoint(ConfigError):
    """A checkpoint file that cannot be loaded (a truncated or otherwise damaged file)."""


def load_checkpoint(path: Path) -> dict:
    """The state a checkpoint file holds; DamagedCheckpoint, one line, where it cannot be read."""
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # torch raises RuntimeError, EOFError, UnpicklingError ... for a damaged file
        why = (str(err).strip().splitlines() or [""])[0][:160]
        raise DamagedCheckpoint(f"{path} is damaged and cannot be loaded ({type(err).__name__}: {why})") from None


def load_run_checkpoint(target: Path) -> tuple[Path, dict]:
    """A run directory's latest checkpoint, or one checkpoint file: (its path, its state). ConfigError for
    neither; DamagedCheckpoint, one line, for a file that cannot be read, naming the run's newest numbered
    checkpoint to use instead where its ``latest.pt`` is the damaged one."""
    path = find_checkpoint(target)
    try:
        return path, load_checkpoint(path)
    except DamagedCheckpoint as err:
        older = numbered_checkpoints(path.parent.parent) if path.name == "latest.pt" else []
        hint = f"; give a numbered checkpoint of the run instead, e.g. {older[0]}" if older else ""
        raise DamagedCheckpoint(f"{err}{hint}") from None


#: What a shipped agent keeps of a checkpoint: enough to act and be evaluated (no optimiser, banks, RNGs).
SHIPPED_KEYS = ("version", "config", "model", "env_steps", "rollouts", "wall_s")
#: The small files of a run directory a shipped agent keeps beside its weights; also every JSON report of
#: the run (``eval*.json``, ``failure_probe*.json``) made of the exported weights (its ``env_steps`` theirs).
SHIPPED_FILES = ("config.json", "progress.csv", "eval_during.csv", "learning_curve.png")
SHIPPED_REPORTS = ("eval*.json", "failure_probe*.json")


def export_agent(run_dir: Path, out: Path) -> Path:
    """``failmem export RUN_DIR OUT``: a run directory at ``out`` with the run's latest weights and config
    (checkpoints/latest.pt without the optimiser's state, the banks or the RNGs) and its small files, which
    ``failmem eval``, ``failmem video`` and ``failmem probe`` take as they take the run, and the run's
    reports of these weights (:data:`SHIPPED_REPORTS`). Returns the checkpoint's path."""
    import shutil

    run_dir, out = Path(run_dir), Path(out)
    _, state = load_run_checkpoint(run_dir)
    run_dir = run_dir_of(run_dir)  # a checkpoint file's: RUN/checkpoints/step_*.pt, or FOLDER/latest.pt
    if out.exists() and any(out.iterdir()):
        raise ConfigError(f"{out} exists and is not empty; export into a new folder")
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    for name in SHIPPED_FILES:
        if (run_dir / name).is_file():
            shutil.copy2(run_dir / name, out / name)
            if name.endswith(".csv"):  # a run still training has logged past its latest checkpoint
                _truncate_csv(out / name, state["env_steps"])
    for report in sorted({p for pattern in SHIPPED_REPORTS for p in run_dir.glob(pattern)}):
        if _report_steps(report) == state["env_steps"]:  # else not these weights' report
            shutil.copy2(report, out / report.name)
    path = out / "checkpoints" / "latest.pt"
    atomic_save({k: state[k] for k in SHIPPED_KEYS if k in state}, path)
    source = {
        "source": str(run_dir),
        "env_steps": state["env_steps"],
        "exported": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    (out / "shipped.json").write_text(json.dumps(source, indent=2))
    return path


def _report_steps(path: Path) -> int | None:
    """The ``env_steps`` a JSON report of a run names (None for a file that is not such a report)."""
    try:
        report = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return report.get("env_steps") if isinstance(report, dict) else None


def numbered_checkpoints(run_dir: Path) -> list[Path]:
    """The run's numbered checkpoints (``checkpoints/step_*.pt``), newest first."""
    return sorted(Path(run_dir).glob("checkpoints/step_*.pt"), reverse=True)


def find_checkpoint(target: Path) -> Path:
    """A run directory or a checkpoint file -> the checkpoint file; ConfigError if it is neither."""
    target = Path(target)
    if target.is_file():
        return target
    latest = target / "checkpoints" / "latest.pt"
    if latest.is_file():
        return latest
    raise ConfigError(f"{target} is not a run directory with checkpoints/latest.pt, nor a checkpoint file")


def run_dir_of(target: Path) -> Path:
    """The run directory of ``target``: itself, or a checkpoint file's (``RUN/checkpoints/step_*.pt``, or a
    shipped agent's ``AGENT/latest.pt``)."""
    target = Path(target)
    if not target.is_file():
        return target
    return target.parent.parent if target.parent.name == "checkpoints" else target.parent


#: Fields that may differ between a run and its resumption.
RESUMABLE_CHANGES = {
    "preset",  # labels: the fields decide (the cpu preset of before 2026-12-17 is now cpu with recipe paper)
    "recipe",
    "total_steps",
    "resume",
    "device",
    "threads",
    "run_dir",
    "log_every_s",
    "checkpoint_every_s",
    # how the convolutions compute, as ``device``: ``auto`` is bf16 where the CPU has it natively and fp32
    # elsewhere, so a run resumed on another machine kind may take the other (emulated bf16: 10.7x slower)
    "model.bf16",
    # where the envs step (in-process or in workers): the same observations either way (tests/test_envs_3d.py)
    "env_workers",
    # which split the evaluations during training read: they draw on their own generator, so training is the
    # same either way (a run of before the validation split, resumed, reads it from then on; the CSV says so)
    "eval_during_split",
}


def check_resumable(cfg: TrainConfig, saved: TrainConfig, target: Path) -> None:
    """ConfigError unless ``cfg`` differs from the checkpoint's ``saved`` config only in RESUMABLE_CHANGES or
    in the settings of envs the run does not use (the room's run resumes after the arm's preset changed)."""
    from failmem.envs.registry import BUILTIN

    allowed = with_fields(cfg, {k: field_of(saved, k) for k in RESUMABLE_CHANGES})
    # as JSON, so that a config read from config.json (lists) equals one from flags (tuples)
    mine, theirs = (json.loads(json.dumps(to_dict(c))) for c in (allowed, saved))
    for other in (name for name in BUILTIN if name != saved.env):  # another env's settings: never read by the run
        mine.pop(other, None)
        theirs.pop(other, None)
    if mine != theirs:
        diff = _differing_fields(mine, theirs)
        raise ConfigError(
            f"--resume: the run in {target} was started with other settings ({', '.join(diff)}); "
            "resume it with the same options"
        )


def _differing_fields(a: dict, b: dict, prefix: str = "") -> list[str]:
    """The dotted names of the fields where two config dicts differ (``model.hidden``, not ``model``)."""
    out = []
    for k in sorted(set(a) | set(b)):
        x, y = a.get(k), b.get(k)
        if isinstance(x, dict) and isinstance(y, dict):
            out += _differing_fields(x, y, f"{prefix}{k}.")
        elif x != y:
            out.append(prefix + k)
    return out


class StopRequests:
    """While training: SIGTERM (a cluster's preemption, ``failmem compare`` stopping its runs) or Ctrl-C asks
    the run to stop at the end of its current iteration, where it writes its checkpoint, so that nothing is
    lost; a second Ctrl-C stops it at once (KeyboardInterrupt; it then resumes from its last checkpoint).
    SIGTERM never stops at once: a scheduler that sends it again (or ``failmem compare`` after its Ctrl-C)
    still gets the checkpoint, and SIGKILL remains. Use as a context manager around the training loop; it
    restores the previous handlers on exit, leaves a signal the parent ignored ignored (as Python does for
    Ctrl-C: a job started in the background with ``&`` keeps ignoring it) and changes nothing outside the
    main thread (where Python runs signal handlers)."""

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self, say=None):
        self.signum: int | None = None
        self._say = say or (lambda line: print(line, file=sys.stderr, flush=True))
        self._previous: dict = {}

    def handle(self, signum, frame=None) -> None:
        if signum == signal.SIGINT and self.signum is not None:
            raise KeyboardInterrupt
        if self.signum is None:
            self._say(
                f"{signal.Signals(signum).name}: stopping at the end of this iteration, with a checkpoint "
                "(Ctrl-C again to stop now, losing what was trained since the last one)"
            )
        self.signum = self.signum or signum

    def __enter__(self) -> StopRequests:
        if threading.current_thread() is threading.main_thread():  # a signal the parent ignored stays ignored
            kept = [s for s in self.SIGNALS if signal.getsignal(s) is not signal.SIG_IGN]
            self._previous = {s: signal.signal(s, self.handle) for s in kept}
        return self

    def __exit__(self, *exc) -> None:
        for s, previous in self._previous.items():
            signal.signal(s, previous)
        self._previous = {}


def lock_run_dir(run_dir: Path):
    """An exclusive lock on ``run_dir`` for the caller's lifetime (close the returned file to release it):
    two trainers writing one run would corrupt it. The lock dies with the process, so a killed run can be
    resumed."""
    import fcntl

    lock_file = open(Path(run_dir) / ".lock", "w")
    try:
        fcntl.flock(lock_file, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        lock_file.close()
        raise ConfigError(
            f"{run_dir} is in use by another failmem train; wait for it or pick another --run-dir"
        ) from None
    return lock_file


def _truncate_csv(path: Path, steps: int, fields: list[str] | None = None) -> None:
    """Keep the rows of a run log up to env step ``steps``, under ``fields`` (default: the file's own); with
    none left, remove the file (its header is written again with the first new row)."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        rows = [r for r in reader if int(r["env_steps"]) <= steps]
        fields = fields or reader.fieldnames
    if not rows:
        path.unlink()
        return
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


class RunLog:
    """progress.csv, TensorBoard and the console (a rich progress bar on a terminal, plain lines otherwise)."""

    def __init__(self, run_dir: Path, cfg: TrainConfig, quiet: bool, resumed: bool, start_steps: int):
        from torch.utils.tensorboard import SummaryWriter

        self.cfg, self.quiet = cfg, quiet
        self.path = run_dir / "progress.csv"
        self.eval_path = run_dir / "eval_during.csv"
        # The logs continue the checkpoint being resumed: rows a killed run wrote after it are dropped (they
        # are written again), and a run started without a checkpoint starts them over.
        for path, fields in ((self.path, PROGRESS_FIELDS), (self.eval_path, None)):
            if path.exists():
                _truncate_csv(path, start_steps if resumed else -1, fields)
        if not resumed:
            (run_dir / "eval.json").unlink(missing_ok=True)
        new = not self.path.exists()
        self.file = open(self.path, "a", newline="")
        self.csv = csv.DictWriter(self.file, PROGRESS_FIELDS, extrasaction="ignore")
        if new:
            self.csv.writeheader()
        self.tb = SummaryWriter(str(run_dir / "tb"))
        self.tty = sys.stdout.isatty() and not quiet
        self.last_line = 0.0
        self.bar = None
        self.recent: list[float] = []
        if self.tty:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self.bar = Progress(
                TextColumn("[bold]train"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[info]}"),
                TimeRemainingColumn(),
            )
            self.bar.start()
            self.task = self.bar.add_task("train", total=cfg.total_steps, completed=start_steps, info="")
        elif not quiet:
            print(
                f"{'resuming' if resumed else 'starting'} {cfg.agent} on {cfg.env} ({cfg.preset} preset, "
                f"{cfg.recipe} recipe) in {run_dir} at env step {start_steps:,}",
                flush=True,
            )
        if not quiet and cfg.recipe != "recovery" and not env_offers_teacher(cfg.env):
            print(NO_TEACHER.format(env=cfg.env, rule=cfg.recipe), flush=True)

    def progress(self, row: dict) -> None:
        self.csv.writerow(row)
        self.file.flush()
        for key, value in row.items():
            if key not in ("env_steps", "rollouts") and value is not None:
                self.tb.add_scalar(f"train/{key}", value, row["env_steps"])
        self.recent = (self.recent + [row["train_success"]])[-20:]
        info = (
            f"{row['env_steps_per_s']:,.0f} steps/s  success {np.mean(self.recent):.2f}  "
            f"return {row['trial_return']:.1f}"
        )
        if self.bar is not None:
            self.bar.update(self.task, completed=min(row["env_steps"], self.cfg.total_steps), info=info)
        elif not self.quiet and time.monotonic() - self.last_line >= self.cfg.log_every_s:
            self.last_line = time.monotonic()
            print(
                f"step {row['env_steps']:>11,}  {info}  entropy {row.get('entropy', float('nan')):.3f}",
                flush=True,
            )

    def eval_during(self, steps: int, summary: dict, split: str) -> None:
        """One row of eval_during.csv: the step, success by episode, the error modes and the split read
        (``val`` or ``test``; a file begun before the column existed keeps its columns: its rows read test)."""
        new = not self.eval_path.exists()
        fields = (
            ["env_steps"]
            + [f"success_ep{k + 1}" for k in range(len(summary["success_by_episode"]))]
            + list(ERROR_MODES)
            + ["split"]
        )
        row = [steps, *summary["success_by_episode"], *(summary["error_modes"][m] for m in ERROR_MODES), split]
        if not new:
            with open(self.eval_path, newline="") as f:
                header = next(csv.reader(f), fields)
            row = row[: len(header)]
        with open(self.eval_path, "a", newline="") as f:
            w = csv.writer(f)
            if new:
                w.writerow(fields)
            w.writerow(row)
        for k, s in enumerate(summary["success_by_episode"]):
            self.tb.add_scalar(f"eval/success_ep{k + 1}", s, steps)
        for m in ERROR_MODES:
            self.tb.add_scalar(f"eval/{m}", summary["error_modes"][m], steps)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()
        self.file.close()
        self.tb.close()


#: ``--bf16`` of eval, video and probe: how a trained run's convolutions compute here, as ``--device`` says
#: where: ``saved`` (the run's own ``--model.bf16``) or one of its modes for this evaluation only.
BF16_CHOICES = ("saved", *BF16_MODES)


def with_bf16(cfg: TrainConfig, bf16: str, device: torch.device) -> TrainConfig:
    """The checkpoint's config with ``--bf16`` applied; ConfigError for another value. Says on stderr when
    the run's own setting (``on``) would emulate bf16 on this CPU, about 10x slower than fp32
    (docs/performance.md), and how to compute in fp32 instead."""
    import sys

    from failmem.models.encoders import native_bf16

    check_choice("--bf16", bf16, BF16_CHOICES)
    if bf16 != "saved":
        return with_fields(cfg, {"model.bf16": bf16})
    if cfg.model.bf16 == "on" and device.type == "cpu" and not native_bf16(device):
        print(
            "note: this run computes its convolutions in bf16 (--model.bf16 on), which this CPU emulates "
            "(about 10x slower than fp32); --bf16 auto computes them in fp32 here",
            file=sys.stderr,
        )
    return cfg
