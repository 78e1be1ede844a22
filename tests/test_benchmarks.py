"""The diagnostics the results documents quote run on a real run directory."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
#: The benchmarks that train a smoke run or time something (20-60 s each on 2 cores): outside CI's 10
#: minutes, run with ``pytest -m slow``; the CLI commands they also call have their own tests in CI.
slow = pytest.mark.slow


def run(*args):
    proc = subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


@slow
def test_bank_ablation_runs_every_condition_on_a_two_bank_agent(tmp_path):
    run_dir = tmp_path / "sf"
    run("-m", "failmem.cli", "train", "--preset", "smoke", "--agent", "memory-sf", "--run-dir", str(run_dir))
    out = json.loads(run("benchmarks/bank_ablation.py", str(run_dir), "--tasks", "8").splitlines()[-1])
    conditions = ["own", "empty", "shuffled", "empty_failures_bank", "empty_successes_bank"]
    assert [k for k in out if k in conditions] == conditions
    for name in conditions:
        assert set(out[name]) == {"trial_return", "success", "first_episode_success"}
        assert 0 <= out[name]["success"] <= 1 and 0 <= out[name]["first_episode_success"] <= 1
    # Frozen weights, banks not written, seeded trials: a second run reports the same figures.
    again = json.loads(run("benchmarks/bank_ablation.py", str(run_dir), "--tasks", "8").splitlines()[-1])
    assert again == out


@slow
def test_profile_eval_splits_a_finetune_evaluation_into_fine_tuning_and_acting(tmp_path):
    run_dir = tmp_path / "ft"
    run("-m", "failmem.cli", "train", "--preset", "smoke", "--agent", "ppo-finetune", "--run-dir", str(run_dir))
    out = json.loads(run("benchmarks/profile_eval.py", str(run_dir), "--tasks", "4", "--top", "40").splitlines()[-1])
    assert out["agent"] == "ppo-finetune" and out["tasks"] == 4
    fine_tune, act = out["top"]["finetune:_finetune"]["share"], out["top"]["finetune:act"]["share"]
    assert 0 < fine_tune < 1 and 0 < act < 1 and fine_tune + act <= 1.01


@slow
def test_speedup_times_another_commit_beside_this_tree():
    out = json.loads(
        run("benchmarks/speedup.py", "--base", "HEAD", "--configs", "memory:smoke", "--repeats", "1", "--rollouts", "1")
        .strip()
        .splitlines()[-1]
    )
    (row,) = out["results"]
    assert row["agent"] == "memory" and row["preset"] == "smoke"
    assert len(row["base_runs"]) == len(row["new_runs"]) == 1 and row["speedup"] > 0


@slow
def test_resume_speed_times_a_trained_runs_loop_of_another_commit_beside_this_tree(tmp_path):
    run_dir = tmp_path / "k"
    opts = ("--preset", "smoke", "--agent", "snail", "--ppo.trial-episodes", "2", "--run-dir", str(run_dir))
    run("-m", "failmem.cli", "train", *opts)
    before = {p: p.read_bytes() for p in (run_dir / "checkpoints").iterdir()}
    args = ("benchmarks/resume_speed.py", str(run_dir), "--base", "HEAD", "--rollouts", "1", "--repeats", "1")
    out = json.loads(run(*args).strip().splitlines()[-1])
    assert len(out["base_runs"]) == len(out["new_runs"]) == 1 and out["speedup"] > 0 and out["speedup_cpu"] > 0
    for side in ("base", "new"):
        (row,) = out[f"{side}_runs"]
        assert row["env_steps"] > 0 and row["rollout_s"] > 0 and row["update_s"] > 0
    # It trains a copy: the run's own checkpoints are left as they were.
    assert {p: p.read_bytes() for p in (run_dir / "checkpoints").iterdir()} == before


@slow
def test_minibatch_fill_compares_random_and_by_length_minibatches_on_one_rollout(tmp_path):
    run_dir = tmp_path / "k"
    opts = ("--preset", "smoke", "--agent", "snail", "--ppo.trial-episodes", "2", "--run-dir", str(run_dir))
    run("-m", "failmem.cli", "train", *opts)
    out = json.loads(run("benchmarks/minibatch_fill.py", str(run_dir), "--repeats", "1").strip().splitlines()[-1])
    assert out["valid_steps"] > 0 and out["trials"] == 4
    for way in ("random", "by_length"):
        assert 0 < out[way]["fill"] <= 1 and len(out[way]["update_s"]) == 1
    assert out["by_length"]["fill"] >= out["random"]["fill"] and out["update_speedup"] > 0


@slow
def test_contention_trains_alone_and_beside_a_busy_process():
    out = json.loads(
        run("benchmarks/contention.py", "--threads", "1", "--steps", "320", "--extra", "--preset smoke")
        .strip()
        .splitlines()[-1]
    )
    (row,) = out["results"]
    assert row["threads"] == 1 and row["alone"]["threads_used"] == [1] and row["kept"] > 0


def test_update_parts_splits_a_minibatch():
    out = json.loads(run("benchmarks/update_parts.py", "--preset", "smoke", "--repeats", "1").strip().splitlines()[-1])
    assert 0 < out["distinct_frames_in_minibatch"] <= out["frames_in_minibatch"]
    assert out["loss_forward_backward_ms"] > 0 and out["loss_forward_ms"] > 0  # timings: no order asserted
    assert out["memory_embedding_forward_backward_ms"] > 0


def test_learning_check_reads_two_comparison_folders(tmp_path):
    folder = ROOT / "docs" / "results" / "gridworld-cpu-3m"
    md = tmp_path / "check.md"
    out = json.loads(run("benchmarks/learning_check.py", str(folder), str(folder), "--md", str(md)).splitlines()[-1])
    memory = out["variants"]["memory"]
    assert memory["before"] == memory["after"] and memory["before"]["seeds"] == 3
    assert abs(memory["before"]["mean_success"] - 0.311) < 0.001  # docs/results/gridworld-cpu-3m/summary.md
    assert md.read_text().count("| memory |") == 6


@slow
def test_device_check_runs_its_checks_on_the_cpu():
    out = json.loads(
        run("benchmarks/device_check.py", "--device", "cpu", "--configs", "memory:smoke", "--rollouts", "1",
            "--check-preset", "smoke").strip().splitlines()[-1]
    )  # fmt: skip
    check = out["correctness"]
    assert check["first_ratio_dev"] < 1e-5 and check["grad_rel_diff"] < 1e-3 and len(out["speed"]) == 1


@slow
def test_failure_probe_and_episode_breakdown_run_on_a_trained_memory_agent(tmp_path):
    run_dir = tmp_path / "mem"
    heads = ("--ppo.hit-coef", "0.5", "--ppo.goal-coef", "0.5", "--ppo.path-coef", "0.5")
    run("-m", "failmem.cli", "train", "--preset", "smoke", "--run-dir", str(run_dir), *heads)
    probe = tmp_path / "probe.json"
    printed = run("benchmarks/failure_probe.py", str(run_dir), "--tasks", "4", "--out", str(probe))
    out = json.loads(printed.splitlines()[-1])
    assert json.loads(probe.read_text()) == out
    pairs = 8 - out["walks_missed"]  # the smoke preset's episodes end after 20 steps: longer walks are left out
    assert out["agent"] == "memory" and out["shown"]["episodes"] == out["empty"]["episodes"] == pairs > 0
    for cond in ("shown", "all", "empty"):
        shares = out[cond]
        assert abs(shares["on_shown"] + shares["on_goal"] + shares["on_other"] + shares["no_hit"] - 1) < 1e-3
    # The same probe as a failmem command: the same figures, and a table without --json.
    command = json.loads(run("-m", "failmem.cli", "probe", str(run_dir), "--tasks", "4", "--json").splitlines()[-1])
    assert {k: command[k] for k in ("shown", "all", "empty")} == {k: out[k] for k in ("shown", "all", "empty")}
    assert "one failure, on trap k" in run("-m", "failmem.cli", "probe", str(run_dir), "--tasks", "4")
    trace = tmp_path / "t.npz"
    run("-m", "failmem.cli", "eval", str(run_dir), "--tasks", "6", "--trace", str(trace), "--threads", "1")
    assert np.load(trace)["goal_probs"].shape[1:] == (6, 3)
    breakdown = tmp_path / "breakdown.json"
    run("benchmarks/episode_breakdown.py", str(run_dir), str(trace), "--out", str(breakdown))
    out = json.loads(breakdown.read_text())
    assert out["tasks"] == 6 and len(out["per_episode"]) == 5
    for e in out["per_episode"]:
        assert abs(e["success"] + e["trap"] + e["no_hit"] - 1) < 1e-3
    # Every kept checkpoint, the last of them the run's latest: the same figures as `failmem eval`.
    table = tmp_path / "checkpoints.json"
    run("benchmarks/eval_checkpoints.py", str(run_dir), "--tasks", "4", "--out", str(table))
    by_step = json.loads(table.read_text())
    steps = [int(s) for s in by_step]
    assert steps == sorted(steps) and len(steps) == len(set(steps))
    final = run("-m", "failmem.cli", "eval", str(run_dir), "--tasks", "4", "--json")
    final = json.loads(final.strip().splitlines()[-1])
    assert steps[-1] == final["env_steps"]
    assert by_step[str(steps[-1])]["success_by_episode"] == final["success_by_episode"]
    assert by_step[str(steps[-1])]["error_modes"] == final["error_modes"]
    # Acting by the policy's logits is the evaluation; by the path head or both, another valid one.
    by_head = json.loads(run("benchmarks/act_by_head.py", str(run_dir), "--tasks", "4").splitlines()[-1])
    assert by_head["policy"]["success_by_episode"] == final["success_by_episode"]
    assert by_head["policy"]["error_modes"] == final["error_modes"]
    for mode in ("path", "both"):
        assert len(by_head[mode]["success_by_episode"]) == 5
        assert abs(sum(by_head[mode]["error_modes"].values()) - 1) < 1e-6


def test_episode_breakdown_separates_knowing_the_goal_from_walking_there():
    """A hand-built trace of 3 tasks x 3 episodes of 2 steps (2 traps, goal 2): task 0 fails on both traps
    and then succeeds, its goal head right; task 1 fails on both and walks onto the last trap again, its
    head wrong; task 2 succeeds every time."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from episode_breakdown import breakdown

    hit = np.array([[0, 1, 2], [0, 1, 1], [2, 2, 2]])
    goal = np.array([2, 2, 2])
    episode = np.repeat(np.arange(3), 2)[:, None].repeat(3, 1)  # [S=6, n=3]
    probs = np.full((6, 3, 3), 0.1, np.float32)
    probs[:, 0, 2] = probs[:, 1, 0] = probs[:, 2, 2] = 0.8
    trace = {
        "hit": hit,
        "success": hit == goal[:, None],
        "valid": np.ones((6, 3), bool),
        "episode": episode,
        "goal_probs": probs,
        "probs": np.full((6, 3, 4), 0.25, np.float32),
    }
    out = breakdown(trace, goal, shortest=np.array([2, 2, 1]), traps=2)
    assert [e["success"] for e in out["per_episode"]] == [round(1 / 3, 4), round(1 / 3, 4), round(2 / 3, 4)]
    assert out["per_episode"][0]["success_length"] == 2 and out["per_episode"][0]["success_optimal"] == 0
    assert {(g["distinct_traps"], g["succeeded"]): g["episode3_success"] for g in out["episode3_by_history"]} == {
        (0, True): 1.0,
        (2, False): 0.5,
    }
    assert "no_hit_wall" not in out["per_episode"][0]  # no actions in this trace
    # after a failure on a trap: episode 2 never the same trap (tasks 0, 1); episode 3 task 1 does it again
    assert [(e.get("after_a_trap"), e.get("same_trap_again")) for e in out["per_episode"]] == [
        (None, None),
        (2, 0.0),
        (2, 0.5),
    ]
    known = out["every_trap_known"]
    assert known["episodes"] == 2 and known["success"] == 0.5 and known["on_the_last_failure"] == 0.5
    assert known["goal_head_right"] == 0.5 and known["success_if_head_right"] == 1.0
    assert known["success_if_head_wrong"] == 0.0 and known["first_move_max_prob"] == 0.25


def test_episode_breakdown_tells_a_walk_into_a_wall_from_walking_back_and_forth():
    """3 tasks, 1 episode of 24 steps each, all timeouts: task 0 repeats one action, task 1 alternates two,
    task 2 walks a square (four actions in turn)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from episode_breakdown import episode_rows, timeout_kinds

    action = np.stack([np.full(24, 2), np.tile([0, 1], 12), np.tile([0, 2, 1, 3], 6)], 1)  # [S, n]
    trace = {
        "hit": np.full((3, 1), -1),
        "action": action,
        "valid": np.ones((24, 3), bool),
        "episode": np.zeros((24, 3), np.int64),
    }
    assert timeout_kinds(trace, episode_rows(trace)).tolist() == [[1], [2], [3]]
    from episode_breakdown import breakdown

    probs = np.full((24, 3, 4), 0.1, np.float32)
    probs[:, 0, 2] = 0.7  # task 0's wall move
    trace.update(success=np.zeros((3, 1), bool), probs=probs)
    (ep1,) = breakdown(trace, np.zeros(3, np.int64), np.ones(3, np.int64), traps=2)["per_episode"]
    assert ep1["no_hit"] == 1 and ep1["no_hit_back_and_forth"] == ep1["no_hit_wall"] == round(1 / 3, 4)
    assert ep1["no_hit_wall_p_action"] == 0.7
    trace["hit"] = np.array([[0], [-1], [-1]])  # an episode that hit a block is not a timeout
    assert timeout_kinds(trace, episode_rows(trace)).tolist() == [[0], [2], [3]]


def test_episode_breakdown_groups_the_repeat_by_the_failed_traps_distance():
    """4 tasks, 2 episodes of 2 steps (goal 2): tasks 0 and 1 fail on trap 0 at distance 1, task 0 walks
    onto it again and task 1 turns away; task 2 fails on trap 1 at distance 4 and repeats it; task 3 succeeds
    first and is left out."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from episode_breakdown import breakdown

    hit = np.array([[0, 0], [0, 2], [1, 1], [2, 2]])
    goal = np.full(4, 2)
    dist = np.array([[1, 5, 6], [1, 3, 3], [2, 4, 5], [3, 3, 1]])
    goal_probs = np.full((4, 4, 3), 1 / 3, np.float32)
    goal_probs[2:, 0] = [0.1, 0.3, 0.6]  # episode 2's first step: task 0 gives trap 0 p 0.1
    goal_probs[2:, 1] = [0.3, 0.1, 0.6]
    goal_probs[2:, 2] = [0.2, 0.3, 0.5]
    probs = np.full((4, 4, 4), 0.2, np.float32)
    probs[:, :, 0] = 0.4
    probs[3, 0, 0] = 0.7  # task 0's episode 2: its least confident step has top probability 0.4
    trace = {
        "hit": hit,
        "success": hit == goal[:, None],
        "valid": np.ones((4, 4), bool),
        "episode": np.repeat(np.arange(2), 2)[:, None].repeat(4, 1),
        "goal_probs": goal_probs,
        "probs": probs,
    }
    out = breakdown(trace, goal, shortest=dist[:, 2], traps=2, block_distance=dist)
    rows = {r["distance"]: r for r in out["repeat_by_trap_distance"]}
    assert [r["tasks"] for r in out["repeat_by_trap_distance"]] == [2, 0, 0, 1, 0]
    assert rows["1"]["same_trap_again"] == 0.5 and rows["4-5"]["same_trap_again"] == 1.0
    assert rows["2"]["same_trap_again"] is None
    assert rows["1"]["goal_head_p_trap_again"] == 0.1 and rows["1"]["goal_head_p_trap_turned"] == 0.3
    assert rows["4-5"]["goal_head_p_trap_again"] == 0.3 and rows["4-5"]["goal_head_p_trap_turned"] is None
    assert rows["1"]["lowest_top_prob_again"] == 0.4
    assert "repeat_by_trap_distance" not in breakdown(trace, goal, dist[:, 2], traps=2)


@slow
def test_pixel_loop_and_profile_train_run_at_the_smoke_preset():
    out = run("benchmarks/profile_train.py", "--preset", "smoke", "--iterations", "1", "--top", "5")
    assert "rollout_s" in out and "cumulative" in out
    args = ("--repeats", "1", "--rollouts", "1", "--threads", "1", "--only", "miniworld", "--extra", "--preset smoke")
    table = run("benchmarks/pixel_loop.py", *args)
    rows = [line for line in table.splitlines() if line.startswith("| gridworld") or line.startswith("| miniworld")]
    assert len(rows) == 2 and rows[0].split("|")[4].strip() == "1.00x"


def test_room_render_times_a_frame_by_msaa_samples():
    rows = json.loads(run("benchmarks/archive/room_render.py", "--frames", "3", "--samples", "1", "--json"))
    assert [r["samples"] for r in rows] == ["MiniWorld's (8)", 1] and all(r["ms_per_frame"] > 0 for r in rows)
    assert 0 <= rows[1]["pixels_differing"] <= 1


def test_bf16_convs_times_both_precisions_and_says_whether_bf16_is_native():
    out = json.loads(run("benchmarks/archive/bf16_convs.py", "--frames", "4", "--repeats", "1", "--encoders", "nature"))
    assert set(out["nature_48px_ms"]) == {"fp32", "bf16"} and all(v > 0 for v in out["nature_48px_ms"].values())
    assert isinstance(out["native_bf16"], bool) and "impala_64px_ms" not in out


def test_the_view_benchmarks_measure_what_each_camera_draws_and_a_one_frame_probe():
    tiny = ("--frames", "60", "--epochs", "1", "--json")
    room = json.loads(run("benchmarks/archive/room_view.py", "--heights", "1.5", "0.8", *tiny))
    assert [r["cam_height"] for r in room] == [1.5, 0.8]
    assert room[1]["pixels"] > room[0]["pixels"]  # the lower camera draws the boxes in front larger
    views = ("1.2,0,0.9@0.4,0,0@50", "0.45,0,1.25@0.45,0,0@40")
    arm = json.loads(run("benchmarks/archive/arm_view.py", "--views", *views, *tiny))
    assert [r["view"] for r in arm] == ["1.2,0,0.9@0.4,0,0@50", "0.45,0,1.25@0.45,0,0@40"]
    assert all(r["balls"] == 30 and 0 < r["pixels"] and 0 <= r["probe_accuracy"] <= r["xy_accuracy"] <= 1 for r in arm)


def test_time_to_bar_stops_at_the_first_validation_evaluation_that_meets_the_bar(tmp_path, monkeypatch):
    """A bar every agent meets stops at the first evaluation (on the validation tasks), then reads the test
    once; a bar none meets trains the whole budget. Minutes, env steps and gradient steps are reported, and
    the run directory's progress.csv has a row per rollout."""
    import importlib.util

    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))  # its run_cli, as when run as a script
    spec = importlib.util.spec_from_file_location("time_to_bar", ROOT / "benchmarks" / "time_to_bar.py")
    ttb = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ttb)
    flags = ["--preset", "smoke", "--threads", "1", "--total-steps", "240"]
    common = ["--every", "80", "--val-tasks", "8", "--test-tasks", "8"]
    easy = ttb.main([*common, "--bar", "0,0,0", "--end-same", "1", "--", *flags, "--run-dir", str(tmp_path / "a")])
    assert easy["met"] and easy["env_steps"] == 80 and len(easy["evaluations"]) == 1
    assert easy["gradient_steps"] == 1 * 2 * 2  # one rollout, 2 epochs x 2 minibatches (smoke)
    assert easy["test"]["n_tasks"] == 8
    hard = ttb.main([*common, "--bar", "1,1,1", "--end-same", "0", "--", *flags, "--run-dir", str(tmp_path / "b")])
    assert not hard["met"] and hard["env_steps"] == 240 and len(hard["evaluations"]) == 3
    whole = [*common, "--bar", "0,0,0", "--end-same", "1", "--to-budget"]
    whole = ttb.main([*whole, "--", *flags, "--run-dir", str(tmp_path / "c")])  # met at 80, trained to 240
    assert whole["met"] and whole["first_met"]["env_steps"] == 80 and whole["env_steps"] == 240
    assert whole["first_met"]["gradient_steps"] == 4 and whole["first_met"]["eval_minutes"] <= whole["eval_minutes"]
    assert len(whole["evaluations"]) == 3
    progress = (tmp_path / "c" / "progress.csv").read_text().splitlines()  # a row a rollout, as failmem train's
    assert len(progress) == 1 + whole["rollouts"] and progress[-1].startswith("240,")


def test_the_corridor_benchmark_trains_a_teacherless_task_by_each_rule(tmp_path):
    """In a process of its own (the user's factory it loads is registered there only)."""
    printed = run("benchmarks/corridor_rules.py", "--steps", "10", "--runs", str(tmp_path), "--", "--preset", "smoke",
                  "--eval.tasks", "8")  # fmt: skip
    runs = json.loads(printed.strip().splitlines()[-1])["runs"]
    assert [r["recipe"] for r in runs] == ["paper", "label-free"]
    for r in runs:
        assert len(r["success_by_episode"]) == len(r["optimum"]) and r["optimum"][-1] == 1.0
        assert r["gap_ep3"] == round(r["optimum"][2] - r["success_by_episode"][2], 3)


@slow
def test_the_context_cost_benchmark_measures_both_phases_per_agent_and_k():
    """Each (agent, K) in its own process: the test phase steps K episodes of every task, the train phase
    one rollout of K-episode trials."""
    printed = run("benchmarks/context_cost.py", "--agents", "memory,snail", "--episodes", "2,3", "--blocks", "3",
                  "--tasks", "4", "--trials", "4", "--repeats", "2", "--", "--preset", "smoke")  # fmt: skip
    out = json.loads(printed.strip().splitlines()[-1])
    pairs = [(r["agent"], r["episodes"]) for r in out["rows"]]
    assert pairs == [("memory", 2), ("memory", 3), ("snail", 2), ("snail", 3)]
    for r in out["rows"]:
        assert 0 < r["test"]["steps"] <= 4 * r["episodes"] * 20 and r["test"]["ms_per_step"] > 0  # smoke: 20 steps
        assert len(r["test"]["each"]) == 2 and min(r["test"]["each"]) <= r["test"]["ms_per_step"]
        assert len(r["train"]["steps"]) == 2 and r["train"]["env_steps_per_s"] > 0
        assert all(0 < s <= 4 * r["episodes"] * 80 for s in r["train"]["steps"])
        assert r["test"]["peak_mb"] > 0 and r["train"]["peak_mb"] > 0


def test_reach_quality_scores_a_head_against_the_shortest_walks():
    """benchmarks/reach_quality.py: the top move's share on a shortest walk, the probability there, what a
    head that knows nothing gets, and the confident steps' coverage and precision, by hand."""
    import torch

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from reach_quality import score

    moves = np.array([[[True, False, False, False], [True, True, False, False], [False, False, False, False]]])
    logits = torch.log(torch.tensor([[[0.7, 0.1, 0.1, 0.1], [0.1, 0.1, 0.4, 0.4], [1.0, 0.0, 0.0, 0.0]]]) + 1e-9)
    out = score(logits, moves, np.ones((1, 3), bool))  # the third step has no optimal move: left out
    assert out["steps"] == 2 and out["top_move_optimal"] == 0.5
    assert abs(out["prob_on_optimal"] - (0.7 + 0.2) / 2) < 1e-5 and abs(out["at_random"] - (0.25 + 0.5) / 2) < 1e-6
    assert out["confident"]["0.6"] == {"coverage": 0.5, "precision": 1.0}
    assert out["confident"]["0.8"] == {"coverage": 0.0, "precision": None}
