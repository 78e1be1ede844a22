"""Does a trained agent read which block its stored failure ended on? (issue 15's probe)

    python benchmarks/failure_probe.py RUN_DIR [--tasks 500] [--threads 1] [--out failure_probe.json]
    failmem probe RUN_DIR [--tasks N] [--json]      # the same probe, as a failmem command

With the run's latest weights, frozen, on the first ``--tasks`` held-out gridworld tasks: for each trap k of
each task, one first episode (greedy, the test-time rule) whose bank holds a single failed walk onto k, and
the same tasks with a failure on every trap (``all``, the one onto k stored last) and with an empty bank
(:mod:`failmem.report.probe`). Prints one JSON object; ``shown.on_shown`` far below ``empty.on_shown`` (and
below 1/3) means the agent avoids the trap its bank shows; ``all.on_goal`` near 1 means it reads every
stored failure, ``all.on_other`` (the older trap) near ``shown.on_other`` that it reads the latest only.
``shown_own`` is ``shown`` on the pairs whose empty-bank episode ended on k: shown the failure its own first
choice makes (its second test episode after a failed first); ``shown_own.on_shown`` near 1 means the bank
does not turn the greedy walk away from it.
"""

from __future__ import annotations

from run_cli import emit, parse, run_parser

from failmem.errors import ConfigError
from failmem.report.probe import probe_run


def main():
    args = parse(run_parser(__doc__, tasks=500))
    try:
        emit(probe_run(args.run_dir, args.tasks), args.out)
    except ConfigError as err:
        raise SystemExit(str(err)) from None


if __name__ == "__main__":
    main()
