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


def _tracked(*patterns: str) -> list[str]:
    proc = subprocess.run(["git", "ls-files", *patterns], capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        pytest.skip("not a git checkout")
    return proc.stdout.split()


def test_every_committed_exported_agent_has_its_weights_committed():
    """An exported agent (its shipped.json) is its weights: a results page's `failmem eval FOLDER` must run on a
    fresh clone. Three exported in December 2026 lost theirs to a .gitignore rule; they say so."""
    folders = [Path(p).parent for p in _tracked("*shipped.json")]
    assert folders, "no exported agent is tracked"
    tracked = set(_tracked(*(str(f / "checkpoints" / "latest.pt") for f in folders)))
    for folder in folders:
        if str(folder / "checkpoints" / "latest.pt") not in tracked:
            note = json.loads((ROOT / folder / "shipped.json").read_text()).get("weights", "")
            assert note.startswith("lost"), f"{folder}: checkpoints/latest.pt is not committed"
