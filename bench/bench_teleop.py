"""Benchmark: the gates compared in a simulated person's seconds of attention, on nav2d (and inverted_pendulum).

Usage:  python bench/bench_teleop.py [--envs nav2d inverted_pendulum] [--seeds 0 1 2] [--rate 100] [--record FILE]

For each env, one `host-run ENV OUT --expert browser` (`host.teleop.run.run_teleop`, the page not served) of
TubeDAgger, HG-DAgger, LazyDAgger and the ensemble over the seeds, with the simulated person of
`--teleop-simulate` (`host.teleop.person.SimulatedPerson`, its policy the shipped expert,
`host.experts:shipped_expert`) as the expert: a reaction delay of 0.25 s, a take-over latency of 0.3 s and
action noise 0.1 (in [-1, 1] units), at the page's rate `--person-rate` (10 Hz: nav2d at half its real-time
speed, 1 / dt = 20 Hz, so that the delayed person still reaches the goal).

The loop runs at `--rate` Hz, faster, so that a bench of many runs fits on a shared machine: the person's delay
and latency are given in the ticks they span at the person's rate (0.25 s at 10 Hz: 2 ticks), so the person
acts on the same steps at any rate, and every second of attention measured at `--rate` is person-rate / rate
of what it is at the person's rate (a tick lasts 1 / rate). The record holds the seconds as measured and both
rates; `bench/render.py` shows both.

Before the runs, the person alone: the returns of the person's policy with 0 to 5 ticks of delay and its
noise, 4 episodes each, on every env of `--check` (default nav2d and inverted_pendulum): whether such a person
can do the task at all. inverted_pendulum is not benched by default: one tick of delay drops its pole (the
record's check says so).

The tube of TubeDAgger is recorded from the shipped expert on the same host env (what `host-collect` and
`host-tube` make: `--tube-episodes` episodes with action noise 0.1): its expert steps are a program's, not the
person's, and the table names them.

Written to FILE (JSON, through a temporary file): `tubedagger.provenance` (this command, the revision, the
machine), the settings, the wall seconds and load average, and per env one row per run (algorithm, seed,
solved, the person's seconds until solved and in all, the expert actions and switches until solved, the
tube's expert steps).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
import time
from pathlib import Path

ALGORITHMS = ("tube", "hg", "lazy", "ensemble")
PERSON = {"delay": 0.25, "latency": 0.3, "noise": 0.1}
"""The simulated person at the env's real-time rate: reaction delay and take-over latency in seconds, action
noise (std in [-1, 1] units)."""
LOOP = dict(iterations=10, stop_after_solved=2, expert_episodes=2, collect_episodes=1, eval_episodes=4,
            train_steps=300, obs_normalizer="demos")
"""The loop's budget: small (two demonstrations, one collection episode an iteration), the stop rule of two
solved evaluations in a row."""
EPISODE_LENGTH = {"nav2d": 200, "inverted_pendulum": 200}
"""Steps per episode (inverted_pendulum's 1000 shortened to 200, its solved reward with it)."""
SOLVED_REWARD = {"nav2d": 150.0, "inverted_pendulum": 200.0}


def recorded_tube(env_name: str, path: Path, *, episodes: int, horizon: int) -> int:
    """Record the shipped expert (action noise 0.1) on the host env and save its tube at `path`; returns the
    tube's expert steps."""
    from tubedagger.host.callable_expert import load_expert_callable
    from tubedagger.host.collect import collect_recordings
    from tubedagger.host.experts import shipped_expert
    from tubedagger.host.spaces import make_gym_env
    from tubedagger.tube.io import save_tube
    from tubedagger.tube.recorded import RecordedTubeConfig
    from tubedagger.tube.recorded import recorded_tube as build

    env = make_gym_env(env_name)
    rec = collect_recordings(env, load_expert_callable(shipped_expert, env), episodes=episodes, seed=1,
                             horizon=horizon, action_noise=0.1)
    tube, meta = build(rec, RecordedTubeConfig())
    save_tube(tube, path, meta)
    return int(meta.get("expert_calls", int(rec.alive.sum())))


def person_alone(env_name: str, *, delays=range(6), episodes: int = 4) -> dict:
    """{delay ticks: the mean return} of the shipped expert seeing the state that many ticks late, with the
    person's noise, over `episodes` episodes of the bench's length."""
    import collections

    import numpy as np

    from tubedagger.host.callable_expert import load_expert_callable
    from tubedagger.host.experts import shipped_expert
    from tubedagger.host.spaces import make_gym_env

    env = make_gym_env(env_name)
    expert = load_expert_callable(shipped_expert, env)
    rng = np.random.default_rng(0)
    out = {}
    for delay in delays:
        returns = []
        for seed in range(episodes):
            obs, _ = env.reset(seed=seed)
            seen, total = collections.deque(maxlen=delay + 1), 0.0
            for _ in range(EPISODE_LENGTH[env_name]):
                seen.append(obs)
                noise = PERSON["noise"] * rng.standard_normal(env.action_space.shape)
                obs, reward, terminated, truncated, _ = env.step(np.clip(expert(seen[0]) + noise, -1.0, 1.0))
                total += reward
                if terminated or truncated:
                    break
            returns.append(total)
        out[str(delay)] = round(float(np.mean(returns)), 1)
    return {"env": env_name, "solved_reward": SOLVED_REWARD[env_name], "episodes": episodes, "returns": out}


def bench_env(env_name: str, *, algorithms: tuple[str, ...], seeds: tuple[int, ...], rate: float,
              person_rate: float, tube_episodes: int, folder: Path, loop_changes: dict | None = None) -> dict:
    """One teleop host run of every algorithm and seed on `env_name`; its rows (see the module docstring)."""
    from tubedagger.envs.registry import env_spec
    from tubedagger.experiments.report import final_rows
    from tubedagger.host.experiment import HostRunSpec
    from tubedagger.host.teleop.config import TeleopConfig
    from tubedagger.host.teleop.run import run_teleop
    from tubedagger.loop import LoopConfig

    scale = person_rate / rate  # seconds at `rate` of what spans the same ticks at the person's rate
    horizon = EPISODE_LENGTH[env_name]
    tube = folder / f"{env_name}-tube.npz"
    began = time.perf_counter()
    tube_steps = recorded_tube(env_name, tube, episodes=tube_episodes, horizon=horizon)
    tube_seconds = time.perf_counter() - began
    loop = LoopConfig(**{**LOOP, **(loop_changes or {})}, episode_length=horizon,
                      solved_reward=SOLVED_REWARD[env_name])
    spec = HostRunSpec(env_id=env_name, expert="browser", algorithms=algorithms, seeds=seeds, tube=str(tube),
                       loop=loop, name=f"teleop-{env_name}")
    teleop = TeleopConfig(teleop_rate=rate, teleop_simulate="tubedagger.host.experts:shipped_expert",
                          teleop_delay=PERSON["delay"] * scale, teleop_latency=PERSON["latency"] * scale,
                          teleop_noise=PERSON["noise"])
    began = time.perf_counter()
    store = run_teleop(spec, folder / env_name, teleop, serve=False, announce=print,
                       progress_fn=lambda event, info: print(f"  {event} {info.get('label', '')}", flush=True)
                       if event in ("cell", "stored") else None)
    seconds = time.perf_counter() - began
    runs = final_rows(store.read())
    rows = []
    for _, run in runs.sort_values(["algorithm", "seed"]).iterrows():
        solved = bool(run["run/solved"] > 0)
        rows.append({
            "algorithm": run["algorithm"], "entry": run["entry"], "seed": int(run["seed"]), "solved": solved,
            "seconds_until_solved": float(run["run/expert_seconds_until_solved"]) if solved else None,
            "seconds": float(run["run/expert_seconds"]),
            "demo_steps": int(run["data/demo_queries"]),
            "actions_until_solved": int(run["data/demo_queries"] + run["run/expert_actions_until_solved"])
            if solved else None,
            "switches_until_solved": int(run["run/switches_until_solved"]) if solved else None,
            "iterations": int(run["iteration"]) + 1, "best_reward": float(run["best_eval_reward"]),
            "tube_steps": tube_steps if run["algorithm"] == "tube" else 0})
    return {"env": env_name, "rate": rate, "person_rate": person_rate, "real_time_rate": 1.0 / env_spec(env_name).dt,
            "person": {**PERSON, "delay_ticks": round(PERSON["delay"] * person_rate),
                       "latency_ticks": round(PERSON["latency"] * person_rate)},
            "loop": {k: v for k, v in dataclasses.asdict(loop).items() if k in {*LOOP, "episode_length",
                                                                              "solved_reward"}},
            "tube_episodes": tube_episodes, "tube_seconds": round(tube_seconds, 1), "seconds": round(seconds, 1),
            "rows": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--envs", nargs="+", default=["nav2d"], choices=sorted(EPISODE_LENGTH))
    parser.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--rate", type=float, default=100.0, help="the loop's control rate in Hz (--teleop-rate)")
    parser.add_argument("--person-rate", type=float, default=10.0,
                        help="the page's rate the person's delay and latency and the seconds are stated at")
    parser.add_argument("--check", nargs="*", default=["nav2d", "inverted_pendulum"], choices=sorted(EPISODE_LENGTH))
    parser.add_argument("--tube-episodes", type=int, default=80)
    parser.add_argument("--expert-episodes", type=int, default=LOOP["expert_episodes"],
                        help="the person's demonstrations that seed the dataset")
    parser.add_argument("--train-steps", type=int, default=LOOP["train_steps"], help="the novice's steps an iteration")
    parser.add_argument("--record", type=Path, default=None)
    args = parser.parse_args()
    from tubedagger.programs.cache import use_fast_compile

    use_fast_compile()  # as the command line compiles
    from tubedagger.io_utils import atomic_output
    from tubedagger.provenance import provenance

    load_before = os.getloadavg()
    began = time.perf_counter()
    alone = [person_alone(name) for name in args.check]
    for check in alone:
        print(f"the person alone on {check['env']} (mean return by ticks of delay): {check['returns']}")
    with tempfile.TemporaryDirectory(prefix="bench-teleop-") as tmp:
        envs = [bench_env(name, algorithms=tuple(args.algorithms), seeds=tuple(args.seeds), rate=args.rate,
                          person_rate=args.person_rate, tube_episodes=args.tube_episodes, folder=Path(tmp),
                          loop_changes={"expert_episodes": args.expert_episodes, "train_steps": args.train_steps})
                for name in args.envs]
    record = {"provenance": provenance(), "seconds": round(time.perf_counter() - began, 1),
              "load_average": {"before": [round(x, 2) for x in load_before],
                               "after": [round(x, 2) for x in os.getloadavg()]},
              "person_alone": alone, "envs": envs}
    for env in envs:
        print(f"{env['env']} at {env['rate']:g} Hz ({env['seconds']:.0f} s):")
        for row in env["rows"]:
            print(f"  {row['entry']:12s} seed {row['seed']}: solved {row['solved']}, seconds until solved "
                  f"{row['seconds_until_solved']}, actions {row['actions_until_solved']}, switches "
                  f"{row['switches_until_solved']}, iterations {row['iterations']}, best reward "
                  f"{row['best_reward']:.1f}, seconds {row['seconds']:.1f}")
    if args.record is not None:
        with atomic_output(args.record) as tmp:
            Path(tmp).write_text(json.dumps(record, indent=1) + "\n")
        print(f"wrote {args.record}")


if __name__ == "__main__":
    main()
