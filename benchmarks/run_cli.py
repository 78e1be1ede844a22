"""What the benchmarks that read one training run share: their command line and how they report.

Each takes the run directory first, ``--threads`` (torch threads: 1 beside a training run) and ``--out``
(also write the JSON there), and prints its result as one JSON object on its last line, which is what the
tests and the post-processing scripts read.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def run_parser(doc: str, tasks: int | None = None, threads: bool = True) -> argparse.ArgumentParser:
    """The parser of a benchmark over one run: ``run_dir``, ``--out``, ``--threads`` and, with a default
    given, ``--tasks``. The benchmark adds its own arguments after these."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("run_dir", type=Path)
    if tasks is not None:
        p.add_argument("--tasks", type=int, default=tasks)
    if threads:
        p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    return p


def parse(p: argparse.ArgumentParser) -> argparse.Namespace:
    """Parse the command line and set torch's threads from ``--threads``."""
    args = p.parse_args()
    if hasattr(args, "threads"):
        import torch

        torch.set_num_threads(args.threads)
    return args


def emit(result: dict, out: Path | None, indent: int | None = None) -> None:
    """Print the result as one JSON line, and write it (indented as asked) to ``out`` when given."""
    print(json.dumps(result))
    if out is not None:
        out.write_text(json.dumps(result, indent=indent) + "\n")
