"""The claims' marks: Welch's interval against a hand computation, and held / not held / not decided."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from failmem.eval.metrics import evaluations, f_quantile, t975
from failmem.experiments.compare import aggregate
from failmem.experiments.specs import SPECS, Variant
from failmem.report.claims import (
    HELD,
    NOT_DECIDED,
    NOT_HELD,
    claim_marks,
    judge,
    mean_part,
    seed_numbers,
    variance_part,
    welch_interval,
)


def test_welch_interval_is_the_hand_computed_one():
    a, b = [0.50, 0.52, 0.54], [0.40, 0.45, 0.38, 0.41]
    va, vb = np.var(a, ddof=1) / 3, np.var(b, ddof=1) / 4
    df = (va + vb) ** 2 / (va**2 / 2 + vb**2 / 3)  # 4.1...: rounded down to 4, t = 2.776
    assert 4 < df < 5
    d, lo, hi = welch_interval(a, b)
    assert d == pytest.approx(np.mean(a) - np.mean(b))
    assert (hi - lo) / 2 == pytest.approx(2.7764 * math.sqrt(va + vb), rel=1e-4)


@pytest.mark.parametrize(
    "ours, base, better, mark",
    [
        ([0.60, 0.62, 0.61], [0.40, 0.42, 0.41], "higher", HELD),
        ([0.60, 0.62, 0.61], [0.40, 0.42, 0.41], "lower", NOT_HELD),
        ([0.40, 0.42, 0.41], [0.60, 0.62, 0.61], "lower", HELD),
        ([0.50, 0.70, 0.30], [0.45, 0.55, 0.50], "higher", NOT_DECIDED),  # the interval holds 0
        ([0.60], [0.40, 0.42, 0.41], "higher", NOT_DECIDED),  # one seed decides nothing
    ],
)
def test_a_mean_part_is_held_only_when_its_interval_is_on_the_claimed_side(ours, base, better, mark):
    assert mean_part("C", "p", better, ours, base).mark == mark


def test_a_variance_part_needs_the_ratio_beyond_the_f_quantile():
    steady, noisy = [0.50, 0.51, 0.52], [0.30, 0.50, 0.70]  # variance ratio 1/400, F(2, 2) quantile 39
    assert variance_part("C3", "v", steady, noisy).mark == HELD
    assert variance_part("C3", "v", noisy, steady).mark == NOT_HELD
    assert variance_part("C3", "v", [0.5, 0.6, 0.7], [0.3, 0.5, 0.6]).mark == NOT_DECIDED  # ratio near 1
    unequal = variance_part("C3", "v", steady, noisy[:2])  # 3 seeds against 2: F(2, 1) and F(1, 2)
    assert unequal.diff == pytest.approx(1e-4 / 0.02)
    assert unequal.lo == pytest.approx(unequal.diff / 799.50, rel=1e-4)
    assert unequal.hi == pytest.approx(unequal.diff * 38.506, rel=1e-4) and unequal.mark == HELD
    assert variance_part("C3", "v", steady, noisy[:1]).mark == NOT_DECIDED  # one seed has no spread


# Published 97.5% points of F(d1, d2) (e.g. the NIST/SEMATECH e-Handbook's F table) and 97.5% points of t.
@pytest.mark.parametrize(
    "d1, d2, q",
    [(1, 1, 647.79), (2, 1, 799.50), (1, 2, 38.506), (2, 2, 39.000), (3, 2, 39.165), (2, 3, 16.044),
     (3, 3, 15.439), (4, 4, 9.6045), (9, 9, 4.0260), (5, 10, 4.2361), (10, 5, 6.6192)],
)  # fmt: skip
def test_f_quantile_is_the_published_one(d1, d2, q):
    assert f_quantile(0.975, d1, d2) == pytest.approx(q, rel=2e-4)


@pytest.mark.parametrize("df, q", [(1, 12.706), (2, 4.303), (4, 2.776), (10, 2.228), (11, 2.201), (30, 2.042)])
def test_t975_is_the_published_one_beyond_the_old_table_too(df, q):
    assert t975(df) == pytest.approx(q, abs=1e-3)
    assert t975(df + 0.7) == t975(df)  # rounded down


def test_a_claim_is_held_only_when_every_part_is():
    parts = judge(
        [{"train_success_mean": 0.6 + e, "test_success_later": 0.8 + e, "Success": 0.8 + e,
          "EndDiff_during": 0.1 + e, "EndSame_during": 0.05 + e} for e in (0.0, 0.01, 0.02)],
        [{"train_success_mean": 0.2 + e, "test_success_later": 0.4 + e, "Success": 0.5 + e,
          "EndDiff_during": 0.1 + e, "EndSame_during": 0.30 + e} for e in (0.0, 0.08, 0.16)],
    )  # fmt: skip
    marks = claim_marks(parts)
    assert marks["C1"] == HELD and marks["C3"] == HELD
    assert [p.mark for p in parts if p.claim == "C4"] == [NOT_DECIDED, HELD]
    assert marks["C4"] == NOT_DECIDED


def test_seed_numbers_stop_at_the_horizon_and_count_the_final_evaluation_once():
    progress = [{"env_steps": s, "train_success": x} for s, x in [(100, 0.2), (200, 0.4), (300, 0.9)]]
    during = [{"env_steps": 100, "EndDiff": 0.4, "EndSame": 0.2}]
    final = {"env_steps": 200, "success_by_episode": [0.3, 0.5, 0.7], "error_modes": {"Success": 0.7,
             "EndDiff": 0.2, "EndSame": 0.0, "NoHit": 0.1}}  # fmt: skip
    n = seed_numbers(progress, during, final, horizon=200)
    assert n["train_success_mean"] == pytest.approx(0.3)  # the 300-step row is past the horizon
    assert n["test_success_later"] == pytest.approx(0.6)  # episodes 2 and 3
    assert n["EndDiff_during"] == pytest.approx(0.3) and n["EndSame_during"] == pytest.approx(0.1)
    assert n["final_env_steps"] == 200


def test_a_final_evaluation_past_the_horizon_still_counts_in_c4():
    """Runs cross the spec's budget at different steps (6,000,036 and 6,000,640 on the grid, trials of 5
    episodes pad their rollouts): the shortest run's end cuts the progress rows and evaluations during
    training of the others, not their final evaluations."""
    during = [{"env_steps": 100, "EndDiff": 0.4, "EndSame": 0.2}, {"env_steps": 210, "EndDiff": 0.0, "EndSame": 0.0}]
    final = {"env_steps": 210, "success_by_episode": [0.3, 0.5], "error_modes": {"Success": 0.7, "EndDiff": 0.2,
             "EndSame": 0.0, "NoHit": 0.1}}  # fmt: skip
    n = seed_numbers([{"env_steps": 100, "train_success": 0.5}], during, final, horizon=200)
    assert n["EndDiff_during"] == pytest.approx(0.3) and n["EndSame_during"] == pytest.approx(0.1)


def test_evaluations_add_the_final_one_only_past_the_last_during_training_one():
    final = {"env_steps": 200, "error_modes": {"Success": 0.7, "EndDiff": 0.2, "EndSame": 0.0, "NoHit": 0.1}}
    during = [{"env_steps": 100, "EndSame": 0.2}]
    rows = evaluations(during, final)
    assert [int(r["env_steps"]) for r in rows] == [100, 200] and rows[-1]["Success"] == 0.7
    at_the_end = during + [{"env_steps": 200, "EndSame": 0.5}]  # evaluated at the last step during training too
    assert evaluations(at_the_end, final) == at_the_end
    assert evaluations([], final) == [dict(final["error_modes"], env_steps=200)]


def _finished_run(run_dir, success_later, end_same):
    run_dir.mkdir(parents=True)
    (run_dir / "progress.csv").write_text("env_steps,train_success\n100,0.2\n200,0.4\n")
    (run_dir / "eval_during.csv").write_text(
        f"env_steps,success_ep1,success_ep2,Success,EndDiff,EndSame,NoHit\n100,0.1,0.1,0.2,0.3,{end_same},0.1\n"
    )
    modes = {"Success": success_later, "EndDiff": 0.1, "EndSame": end_same, "NoHit": 0.0}
    ev = {"env_steps": 200, "n_tasks": 10, "success_by_episode": [0.3, success_later], "error_modes": modes,
          "success_by_episode_ci95": [[0, 1]] * 2, "error_modes_ci95": {m: [0, 1] for m in modes}}  # fmt: skip
    (run_dir / "eval.json").write_text(json.dumps(ev))


def test_aggregate_writes_the_claims_of_the_spec(tmp_path):
    spec = replace(
        SPECS["smoke"],
        variants=(Variant("memory", "memory"), Variant("snail", "snail")),
        total_steps=200,
        seeds=(0, 1, 2),
    )
    for seed, (mine, theirs) in enumerate([(0.80, 0.30), (0.82, 0.50), (0.81, 0.40)]):
        _finished_run(tmp_path / "runs" / f"memory-s{seed}", mine, 0.05)
        _finished_run(tmp_path / "runs" / f"snail-s{seed}", theirs, 0.30 + 0.01 * seed)
    aggregate(spec, tmp_path)
    claims = json.loads((tmp_path / "claims.json").read_text())
    assert claims["horizon_env_steps"] == 200 and list(claims["parts"]) == ["snail"]  # rl2 has no runs
    marks = {p["part"]: p["mark"] for p in claims["parts"]["snail"]}
    assert marks["test success, mean of episodes 2..K"] == HELD
    assert marks["EndSame during training"] == HELD
    assert marks["training success, mean over the run"] == NOT_DECIDED  # equal curves
    assert "| C3 | held |" in (tmp_path / "claims.md").read_text()
