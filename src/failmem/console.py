"""Machine-readable output: a ``--json`` command prints one JSON document on stdout and nothing else.

(Its own module, so that ``python -m failmem.cli`` and the library share one state.)"""

from __future__ import annotations

import contextlib
import json
import os
import sys

_JSON_OUT = None  # the real stdout while a --json command runs (see json_stdout)


@contextlib.contextmanager
def json_stdout():
    """While a ``--json`` command runs, whatever is written to stdout, by Python or by a library's C code
    (MiniWorld's and PyBullet's messages), goes to stderr, and :func:`emit_json` writes its one JSON
    document to the real stdout: the output parses with ``json.loads``."""
    global _JSON_OUT
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # stdout is no file (captured in-process): Python level only
        real = sys.stdout
        with contextlib.redirect_stdout(sys.stderr):
            _JSON_OUT = real
            try:
                yield
            finally:
                _JSON_OUT = None
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    os.dup2(sys.stderr.fileno(), fd)
    _JSON_OUT = os.fdopen(os.dup(saved), "w")
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, fd)
        os.close(saved)
        _JSON_OUT.close()
        _JSON_OUT = None


def emit_json(obj) -> None:
    """Print the command's JSON document (on the real stdout while :func:`json_stdout` holds)."""
    out = _JSON_OUT if _JSON_OUT is not None else sys.stdout
    out.write(json.dumps(obj, indent=2 if out.isatty() else None) + "\n")
    out.flush()
