"""The shipped agent (pretrained/): it loads with today's code, and it recovers."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "pretrained" / "memory-gridworld16"


def failmem(*args) -> str:
    proc = subprocess.run([sys.executable, "-m", "failmem.cli", *args], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


@pytest.mark.skipif(not SHIPPED.is_dir(), reason="no shipped agent in this checkout")
def test_the_shipped_agent_recovers_on_held_out_tasks():
    """On 100 of its held-out tasks (greedy, the bank empty at the start) the shipped agent's first episode is
    a guess among the three blocks (the oracle's 1/3) and by the third it has found the goal in most tasks,
    having stored its failures: recovery, not a lucky first guess."""
    out = json.loads(failmem("eval", str(SHIPPED), "--tasks", "100", "--threads", "1", "--json"))
    first, _, third, *_ = out["success_by_episode"]
    assert out["n_tasks"] == 100 and out["agent"] == "memory"
    assert first < 0.45 and third > 0.7 and third > 2 * first
    assert out["error_modes"]["EndSame"] < 0.15
    shipped = json.loads((SHIPPED / "shipped.json").read_text())
    assert shipped["env_steps"] == out["env_steps"]
