"""Where ``failmem compare`` trains its runs: this machine's subprocess queue, or a Ray cluster.

Every run is the same plain ``failmem train`` subprocess whichever backend starts it, with the same
arguments and its own run directory, so the results folder, the resumption rule (finished runs are
skipped, the others resumed from their last checkpoint by ``--resume auto``) and the aggregation do not
depend on the backend.

- ``local`` (the default): ``parallel`` subprocesses at a time on this machine.
- ``ray``: each run is a Ray task holding ``cpus_per_run`` CPUs and ``gpus_per_run`` GPUs, on a local Ray
  instance with ``parallel * cpus_per_run`` CPUs, or on the cluster at ``address``. The run directories
  must be on storage that every node reads and writes (``--out`` on a shared file system), as Ray
  clusters are used; failmem must be installed on every node, in the same version.

A run that exits non-zero, or whose Ray worker dies, is reported with its name and the last lines of its
log, and the others go on; running the comparison again trains only what did not finish. A training
subprocess dies with whoever started it (a killed worker leaves no orphan that would hold the run's lock).
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from failmem.errors import ConfigError

#: The names of ``failmem compare --backend``.
BACKENDS = ("local", "ray")


@dataclass
class Job:
    """One run to train: its name, ``failmem train`` arguments and log file."""

    name: str
    args: list[str]
    log: Path


@dataclass
class Failure:
    name: str
    why: str
    """``exit N``, the signal that stopped it (``exit_reason``) or the worker's death."""
    tail: str
    """The last lines of the run's log."""

    @property
    def stopped(self) -> bool:
        """Stopped by a signal from outside the comparison (SIGTERM, Ctrl-C): it resumes, nothing is wrong."""
        return self.why.startswith("stopped by")

    def report(self) -> str:
        body = "\n".join("    " + line for line in self.tail.splitlines()) or "    (the log is empty)"
        return f"{'STOPPED' if self.stopped else 'FAILED'} {self.name} ({self.why}); the end of its log:\n{body}"


def exit_reason(code: int) -> str | None:
    """Why a ``failmem train`` process with exit status ``code`` ended: None where it finished. A run sent
    SIGTERM or Ctrl-C stops at the end of its iteration with a checkpoint and exits 128 + the signal; one
    killed by a signal (status -N from Popen) resumes from its last checkpoint, and is a failure unless the
    signal was SIGTERM or SIGINT (SIGKILL: the kernel's out-of-memory killer, most often)."""
    if code == 0:
        return None
    for sig in (signal.SIGTERM, signal.SIGINT):
        if code == 128 + sig:
            return f"stopped by {sig.name} at a checkpoint; the same command resumes it"
        if code == -sig:
            return f"stopped by {sig.name}; the same command resumes it from its last checkpoint"
    if code < 0 and -code in signal.valid_signals():
        return f"killed by {signal.Signals(-code).name}; the same command resumes it from its last checkpoint"
    return f"exit {code}"


def log_tail(path: Path, lines: int = 10) -> str:
    """The last ``lines`` lines of a log ('' if it does not exist)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, 2)
            f.seek(max(0, f.tell() - 16_384))
            text = f.read().decode(errors="replace")
    except OSError:
        return ""
    return "\n".join(text.splitlines()[-lines:])


def _child_setup(niceness: int | None) -> Callable[[], None]:
    """What the child runs before exec: SIGKILL when the process that started it dies (Linux; elsewhere
    nothing), and the scheduling priority ``niceness`` where given and permitted."""

    def setup() -> None:
        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
        if niceness is not None:
            try:
                os.setpriority(os.PRIO_PROCESS, 0, niceness)
            except OSError:  # raising one's priority needs privileges: the run keeps its worker's
                pass

    return setup


def start_training(args: Sequence[str], log: Path, niceness: int | None = None) -> subprocess.Popen:
    """``failmem train ARGS`` with this interpreter, appending to ``log`` (``niceness``: the priority to run
    at, where permitted; default: this process's)."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as out:
        cmd = [sys.executable, "-m", "failmem.cli", "train", *args]
        return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, preexec_fn=_child_setup(niceness))


def _ended(job: Job, began: float, why: str | None, failed: list[Failure], say) -> None:
    """Report a job that ended: finished (``why`` None), or failed or stopped from outside, with the end of its
    log."""
    if why is None:
        say(f"finished {job.name} in {time.monotonic() - began:.0f} s")
    else:
        failed.append(Failure(job.name, why, log_tail(job.log)))
        say(failed[-1].report(), error=True)


def _interrupt_on_sigterm(signum, frame):
    raise KeyboardInterrupt


@contextmanager
def sigterm_as_interrupt():
    """Within the block, SIGTERM raises KeyboardInterrupt as Ctrl-C does, so that a backend stopped either
    way stops its runs and says which (signal handlers live in the main thread only: elsewhere, no change)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _interrupt_on_sigterm)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _stopped(name: str, began: float, say) -> None:
    say(f"stopped {name} after {time.monotonic() - began:.0f} s (it resumes from its last checkpoint)")


def run_local(jobs: list[Job], parallel: int, say: Callable[..., None]) -> list[Failure]:
    """Train the jobs ``parallel`` at a time on this machine; returns those that failed. Interrupted
    (Ctrl-C, or SIGTERM inside :func:`sigterm_as_interrupt`), it stops its runs, says which and how long
    each had trained, and raises KeyboardInterrupt; running the comparison again resumes them from their
    last checkpoints."""
    active: list[tuple[Job, subprocess.Popen, float]] = []
    failed: list[Failure] = []
    pending = list(jobs)
    try:
        while pending or active:
            while pending and len(active) < parallel:
                job = pending.pop(0)
                active.append((job, start_training(job.args, job.log), time.monotonic()))
                say(f"started {job.name}")
            time.sleep(0.2)
            for item in list(active):
                job, proc, began = item
                if proc.poll() is None:
                    continue
                active.remove(item)
                _ended(job, began, exit_reason(proc.returncode), failed, say)
    except KeyboardInterrupt:
        for _, proc, _ in active:
            proc.terminate()
        for job, proc, began in active:
            proc.wait()
            _stopped(job.name, began, say)
        raise
    return failed


def _train_in_worker(args: list[str], log: str, niceness: int) -> int:
    """The body of a Ray task: one ``failmem train`` subprocess, waited for; its exit status. Ray runs its
    workers at a low priority (nice 15, to keep its own daemons responsive); the training run goes back to
    the priority of the command that submitted it where it may (measured here: beside two other runs, a
    smoke run at nice 15 ran 18 env-steps/s against 400 at nice 0)."""
    proc = start_training(args, Path(log), niceness)
    try:
        return proc.wait()
    finally:
        if proc.poll() is None:  # the task was cancelled
            proc.kill()


def run_ray(
    jobs: list[Job],
    parallel: int,
    say: Callable[..., None],
    address: str | None = None,
    cpus_per_run: float = 1.0,
    gpus_per_run: float = 0.0,
) -> list[Failure]:
    """Train each job as a Ray task with its own resources; returns those that failed (exit status, or a
    worker that died: a task is never retried by Ray, running the comparison again resumes it). Stopped
    (Ctrl-C or SIGTERM), it cancels its tasks (their training processes die with their workers), says
    which runs it stopped and raises KeyboardInterrupt."""
    try:
        import ray
    except ImportError:
        raise ConfigError("--backend ray needs Ray: pip install -e '.[ray]'") from None
    init = {"address": address} if address else {"num_cpus": max(1, round(parallel * cpus_per_run))}
    ray.init(**init, include_dashboard=False, log_to_driver=False, configure_logging=False)
    pending = {}
    try:
        with sigterm_as_interrupt():  # ray.init replaced the handler with its own, which exits at once
            task = ray.remote(num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_retries=0)(_train_in_worker)
            for job in jobs:
                ref = task.remote(job.args, str(job.log.resolve()), os.getpriority(os.PRIO_PROCESS, 0))
                pending[ref] = (job, time.monotonic())
                say(f"submitted {job.name}")
            failed: list[Failure] = []
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    job, began = pending.pop(ref)
                    try:
                        code = ray.get(ref)
                        why = exit_reason(code)
                    except ray.exceptions.RayError as err:  # the worker died, or the task could not run
                        why = f"{type(err).__name__}: {str(err).strip().splitlines()[0][:200]}"
                    _ended(job, began, why, failed, say)
            return failed
    except KeyboardInterrupt:
        for ref, (job, began) in pending.items():
            ray.cancel(ref, force=True)
            _stopped(job.name, began, say)  # submitted, maybe still queued: began is when it was submitted
        raise
    finally:
        ray.shutdown()
