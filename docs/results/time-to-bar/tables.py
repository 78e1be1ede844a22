"""The screening table of docs/results/time-to-bar.md from the files beside it (each lever's result.json, or
evaluations.jsonl for a run stopped by hand), its table of agents under the change (``--agents``), its
table of the room's runs to the room's bar (``--room``) and its table of the levers tried on the default
since (``--levers``):

    python docs/results/time-to-bar/tables.py
    python docs/results/time-to-bar/tables.py --agents
    python docs/results/time-to-bar/tables.py --room
    python docs/results/time-to-bar/tables.py --levers
"""

import json
import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
BAR, END_SAME = [0.3, 0.6, 0.85, 0.9, 0.9], 0.05
ROWS = {
    "base-s0": ("the default before 2026-12-25 (minibatches of 16 of 64 trials, 3 epochs)", ""),
    "mb8-s0": ("minibatches of 8", "--ppo.minibatch-trials 8"),
    "mb4-s0": ("minibatches of 4, the default since", "--ppo.minibatch-trials 4"),
    "mb2-s0": ("minibatches of 2", "--ppo.minibatch-trials 2"),
    "mb4-e2-s0": ("minibatches of 4, 2 epochs", "--ppo.minibatch-trials 4 --ppo.epochs 2"),
    "mb4-lr1e3-s0": ("minibatches of 4, Adam 1e-3", "--ppo.minibatch-trials 4 --ppo.lr 1e-3"),
    "n32-mb4-s0": ("32 trials a rollout, minibatches of 4", "--ppo.num-trials 32 --ppo.minibatch-trials 4"),
    "n128-mb4-s0": ("128 trials a rollout, minibatches of 4", "--ppo.num-trials 128 --ppo.minibatch-trials 4"),
    "n256-mb4-s0": ("256 trials a rollout, minibatches of 4", "--ppo.num-trials 256 --ppo.minibatch-trials 4"),
}


#: issue 55 part 5: the agents on minibatches of 4, each as its folder under HERE and its label
K5 = "--ppo.trial-episodes 5 --ppo.trial-steps 400"
AGENTS = {
    "screen/mb4-s0": "the memory agent (the default: 80-step trials)",
    "agents/snail-k5-mb4-s0": f"SNAIL on 5-episode trials (`--agent snail {K5}`)",
    "agents/rl2-k5-mb4-s0": f"RL² on 5-episode trials (`--agent rl2 {K5}`)",
}


def load(folder: str) -> tuple[list[dict], dict | None]:
    """A run's evaluations, and its result (None: stopped by hand); ``folder`` under HERE."""
    d = HERE / folder
    if (d / "result.json").exists():
        result = json.loads((d / "result.json").read_text())
        return result["evaluations"], result
    lines = (d / "evaluations.jsonl").read_text().splitlines()
    return [json.loads(line) for line in lines if line.startswith('{"env_steps"')], None


def flag(flags: str, name: str, default: int) -> int:
    found = re.search(rf"--ppo\.{name} (\d+)", flags)
    return int(found.group(1)) if found else default


def third_episode(evals: list[dict], every: int = 250_000, points=(2, 4, 6, 8), digits: int = 3) -> str:
    """Success by the third episode at the given multiples of ``every`` env steps (the grid's: 0.5M / 1M /
    1.5M / 2M), each evaluation rounded to its nearest multiple; "-" where none was made."""
    at = {round(e["env_steps"] / every): e for e in evals}
    return " / ".join(f"{at[k]['success_by_episode'][2]:.{digits}f}" if k in at else "-" for k in points)


def met_at(evals: list[dict], bar: list[float] = BAR, end_same: float = END_SAME) -> dict | None:
    """The first evaluation that meets the bar (the grid's unless given)."""
    return next(
        (e for e in evals if all(a >= b for a, b in zip(e["success_by_episode"], bar)) and e["EndSame"] <= end_same),
        None,
    )


def minutes_per_million(evals: list[dict]) -> float:
    """Training minutes per 1M env steps, up to the last evaluation."""
    last = evals[-1]
    return last["train_minutes"] / (last["env_steps"] / 1e6)


def test_line(result: dict) -> str:
    """The test split's success by episode and EndSame."""
    t = result["test"]
    return "/".join(f"{x:.3f}" for x in t["success_by_episode"]) + f", EndSame {t['error_modes']['EndSame']:.3f}"


def main() -> None:
    print(
        "| change (flags over the default) | Adam steps per 5,120 env steps | val by the third episode at 0.5M / 1M "
        "/ 1.5M / 2M | first meets the bar (val) | training minutes per 1M steps (one thread beside one other run) "
        "| test at the end (500 tasks) |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for name, (label, flags) in ROWS.items():
        evals, result = load(f"screen/{name}")
        met = met_at(evals)
        first = f"{met['env_steps'] / 1e6:.2f}M, {met['train_minutes']:.1f} min" if met else "no"
        trials, mb, epochs = (
            flag(flags, "num-trials", 64),
            flag(flags, "minibatch-trials", 16),
            flag(flags, "epochs", 3),
        )
        adam = epochs * (trials // mb) * 5120 / (trials * 80)
        test = test_line(result) if result else f"stopped at {evals[-1]['env_steps'] / 1e6:.2f}M"
        shown = f"`{flags}`" if flags else "-"
        print(
            f"| {label} ({shown}) | {adam:g} | {third_episode(evals)} | {first} | {minutes_per_million(evals):.1f} "
            f"| {test} |"
        )


def agents() -> None:
    print(
        "| agent (recovery recipe, minibatches of 4 trials, seed 0) "
        "| val by the third episode at 0.5M / 1M / 1.5M / 2M "
        "| first meets the bar (val): env steps, Adam steps, training minutes | rollouts / Adam steps by 2M "
        "| training minutes per 1M steps (one thread beside one other run) | test at 2M (500 tasks) |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for folder, label in AGENTS.items():
        evals, result = load(folder)
        met = met_at(evals)
        # 64 trials a rollout in minibatches of 4, 3 epochs: 48 Adam steps a rollout (older rows lack the field)
        adam = met.get("gradient_steps", met["rollouts"] * 48) if met else 0
        first = f"{met['env_steps'] / 1e6:.2f}M, {adam:,}, {met['train_minutes']:.1f} min" if met else "not by 2M"
        print(
            f"| {label} | {third_episode(evals)} | {first} | {result['rollouts']} / {result['gradient_steps']:,} "
            f"| {minutes_per_million(evals):.1f} | {test_line(result)} |"
        )


#: issue 55 part 3: the room's runs (``room/NAME``), each with its label
ROOM_BAR, ROOM_END_SAME = [0.3, 0.55, 0.75, 0.8, 0.8], 0.10
ROOM = {
    **{f"room/label-free-s{s}": f"memory, `--recipe label-free` (5-episode trials), seed {s}" for s in range(3)},
    "room/recovery-k5-s0": f"memory, the recovery recipe on 5-episode trials (`{K5}`), seed 0",
    "room/recovery-k5-nodistil-s0": f"the same without the distillation (`{K5} --ppo.distil-coef 0`), seed 0",
    "room/label-free-noreach-s0": "memory, `--recipe label-free` without the reach head "
    "(`--ppo.reach-coef 0 --ppo.reach-distil-coef 0`), seed 0",
}


def room() -> None:
    print(
        "| agent (the room, the cpu preset) | val by the third episode at 125k / 250k / 375k / 500k / 625k "
        "| first meets the bar (val): env steps, Adam steps, minutes (training + evaluations) | test (500 rooms) "
        "| test meets the bar |"
    )
    print("| --- | --- | --- | --- | --- |")
    for folder, label in ROOM.items():
        if not (HERE / folder).exists():
            continue
        evals, result = load(folder)
        curve = third_episode(evals, every=125_000, points=range(1, 6), digits=2)
        met = met_at(evals, ROOM_BAR, ROOM_END_SAME)
        first = (
            f"{met['env_steps'] / 1e6:.3f}M, {met['gradient_steps']:,}, {met['train_minutes']:.1f} + "
            f"{met['eval_minutes']:.1f} min"
            if met
            else f"not by {evals[-1]['env_steps'] / 1e6:.2f}M (stopped)"
        )
        test, meets = (test_line(result), "yes" if result["test"]["meets_bar"] else "no") if result else ("-", "-")
        print(f"| {label} | {curve} | {first} | {test} | {meets} |")


#: issue 55 part 2: levers over the default since 2026-12-25 (minibatches of 4), each as its folder under
#: HERE, its label and how it ran (the default's own rows are the alone runs of the per-seed table)
DAGGER = "--ppo.distil-from label"
ANNEAL = "Adam's rate decayed to 0 at 1.5M (`--ppo.anneal-lr --total-steps 1500000`)"
GAMMA = "a shorter horizon, gamma 0.99 (`--ppo.gamma 0.99`; 0.999 the default)"
EARLIER = "three runs 04:06-05:12 (an earlier machine)"
LEVERS = {
    "alone-s0": ("the default since 2026-12-25 (-), seed 0", f"alone, the first of {EARLIER}"),
    "screen/dagger-alone-s0": (f"DAgger, the distillation from the label (`{DAGGER}`), seed 0", "alone, 12:10-12:27"),
    "screen/dagger-c1.0-s0": (
        f"DAgger at weight 1 (`{DAGGER} --ppo.distil-coef 1.0`), seed 0",
        "beside the next, 12:32-47",
    ),
    "screen/dagger-c2.0-s0": (
        f"DAgger at weight 2 (`{DAGGER} --ppo.distil-coef 2.0`), seed 0",
        "beside the last, 12:32-47",
    ),
    "screen/anneal-s0": (f"{ANNEAL}, seed 0", "beside the next, 12:47-13:08"),
    "screen/gamma99-s0": (f"{GAMMA}, seed 0", "beside the next, 13:08-13:28"),
    "screen/gamma99-budget-s0": (
        f"{GAMMA}, seed 0, to 1.5M",
        "beside the next, 13:31-14:02, the test suite beside 13:41-53",
    ),
    "screen/gamma99-alone-s0": (f"{GAMMA}, seed 0, alone (two threads)", "alone, 14:02-14:25"),
    "alone-s1": ("the default since 2026-12-25 (-), seed 1", f"alone, the second of {EARLIER}"),
    "screen/gamma99-budget-s1": (
        f"{GAMMA}, seed 1, to 1.5M",
        "beside the last, 13:31-14:02, the test suite beside 13:41-53",
    ),
    "alone-s2": ("the default since 2026-12-25 (-), seed 2", f"alone, the last of {EARLIER}"),
    "screen/dagger-s2": (f"DAgger (`{DAGGER}`), seed 2", "beside one run of issue 53, 11:45-12:07"),
    "screen/anneal-s2": (f"{ANNEAL}, seed 2", "beside the last, 12:47-13:08"),
    "screen/gamma99-s2": (f"{GAMMA}, seed 2", "beside the last, 13:08-13:31"),
}


def levers() -> None:
    print(
        "| change over the default (seed) | val by the third episode at 0.25M / 0.5M / 0.75M / 1M / 1.25M / 1.5M "
        "| first meets the bar (val): env steps, training minutes | test at the end (500 tasks) | how it ran (UTC) |"
    )
    print("| --- | --- | --- | --- | --- |")
    for folder, (label, how) in LEVERS.items():
        if not (HERE / folder).exists():
            continue
        evals, result = load(folder)
        met = met_at(evals)
        last = evals[-1]["env_steps"] / 1e6
        first = f"{met['env_steps'] / 1e6:.2f}M, {met['train_minutes']:.1f} min" if met else f"not by {last:.2f}M"
        test = f"{test_line(result)} (at {last:.2f}M)" if result else f"stopped at {last:.2f}M"
        print(f"| {label} | {third_episode(evals, points=range(1, 7))} | {first} | {test} | {how} |")


if __name__ == "__main__":
    args = sys.argv[1:]
    if "--agents" in args:
        agents()
    elif "--room" in args:
        room()
    elif "--levers" in args:
        levers()
    else:
        main()
