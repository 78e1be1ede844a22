"""How many torch CPU threads a training run uses, adapted to what else runs on the machine.

torch's intra-op threads wait for each other at the end of every parallel operation. When another process
keeps one of two cores busy, those waits can last a scheduler time slice: a 2-thread run measured 2,367
env-steps/s alone and 682 beside one CPU-bound process, where a 1-thread run kept all of its speed
(``benchmarks/contention.py``, docs/performance.md). With ``--threads 0`` (the default) a run starts on every core and a
:class:`ThreadTuner` watches the speed of each rollout: a rollout far slower than the recent ones at the
same setting, or a periodic probe, tries the other thread counts for one rollout each, and the run keeps
the fastest. ``--threads N`` fixes the count (and the run's arithmetic, which can differ in the last bits
between thread counts).
"""

from __future__ import annotations

import os
import statistics

import torch


def cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


class ThreadTuner:
    """Picks torch's thread count rollout by rollout from measured env-steps/s.

    Args:
        max_threads: the largest count tried (the cores).
        probe_every: also re-measure the other counts every this many rollouts (the machine's load can
            change both ways).
        slow: a rollout below this fraction of the median of the last ones at its count starts a probe.
        window: rollouts kept per count for the medians.
        first_probe: the first probe comes after this many rollouts (a run started beside a busy process
            is slow from its first rollout, with nothing faster to compare with).
    """

    def __init__(
        self,
        max_threads: int | None = None,
        probe_every: int = 25,
        slow: float = 0.6,
        window: int = 5,
        first_probe: int = 2,
    ):
        self.max_threads = max(1, max_threads or cores())
        self.candidates = sorted({1, self.max_threads})
        self.probe_every, self.slow, self.window = probe_every, slow, window
        self.current = self.max_threads
        self.speeds: dict[int, list[float]] = {n: [] for n in self.candidates}
        self.since_probe = probe_every - first_probe
        self.probing: list[int] = []  # counts still to measure in the running probe
        self.switches = 0
        torch.set_num_threads(self.current)

    @property
    def active(self) -> bool:
        return len(self.candidates) > 1

    def _median(self, n: int) -> float | None:
        return statistics.median(self.speeds[n]) if self.speeds[n] else None

    def observe(self, env_steps_per_s: float) -> int:
        """Record the speed of the rollout just run at the current count; returns the count for the next."""
        if not self.active:
            return self.current
        n = self.current
        recent = self._median(n)
        self.speeds[n] = (self.speeds[n] + [env_steps_per_s])[-self.window :]
        self.since_probe += 1
        if self.probing:
            self._set(self.probing.pop(0))
            return self.current
        if self.since_probe >= self.probe_every or (recent is not None and env_steps_per_s < self.slow * recent):
            # measure the other counts afresh (one rollout each), then settle on the fastest
            others = [c for c in self.candidates if c != n]
            for c in others:
                self.speeds[c] = []
            self.probing = others[1:] + [None]
            self.since_probe = 0
            self._set(others[0])
            return self.current
        return self.current

    def _set(self, n: int | None) -> None:
        if n is None:  # the probe is over: the fastest count's latest measurements decide
            n = max(self.candidates, key=lambda c: self.speeds[c][-1] if self.speeds[c] else -1.0)
        if n != self.current:
            self.switches += 1
        self.current = n
        torch.set_num_threads(n)
