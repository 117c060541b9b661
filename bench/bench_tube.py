"""Benchmark: reach-tube construction (wall time, against GoTube) and what tubes hold on fresh starts.

Usage:  python bench/bench_tube.py [--cases vdp2 vdp40 vdp2-cli vdp2-phases vdp2-options vdp2-starts vdp40-starts
                                            imports ip-before ip-after halfcheetah ant
                                            inverted_pendulum-cost ant-cost halfcheetah-cost growth]
                                   [--fresh 1000] [--vdp-batch 100] [--brax-horizon 100] [--rounds 2]
                                   [--gotube ../shared/anchor-gotube] [--gotube-work /tmp/bench-gotube]
                                   [--anchor-dir ../shared/anchor-experts]

Cases:

* vdp2, vdp40: Van der Pol at GoTube's settings (gamma 0.1, mu 1.1, r0 0.01,
  dt 0.01, T = 2 s / 40 s, batch `--vdp-batch`), with GoTube's own bound
  (Lipschitz caps, per step, sphere starts) and with the new default (order
  bound, joint, sphere). Wall time is `compute_tube` in-process, compilation
  included, no compilation cache; "inside" is measured on `--fresh` new
  sphere samples.
* vdp2-cli: GoTube side by side. `--rounds` rounds, each: GoTube's whole
  process (an unmodified copy from `--gotube`, run from a writable copy with
  its own venv, `main.py --benchmark vdp ... --score`), then the whole
  `tubedagger tube compute --system van_der_pol ...` process at the same
  settings with the compilation cache off, then with a warm cache. Both
  whole-process times and both computation times (GoTube's from its
  `--score` row: after its imports to its end, compilation included; ours
  the seconds inside `compute_tube` the command prints, compilation
  included) and their ratios. Without GoTube: our times alone, no ratio.
* vdp2-phases: where our whole command's seconds go (start-up, imports,
  the command with jax's trace / lower / compile durations, exit), cache
  off and warm, medians of 3.
* imports: seconds to import ml_dtypes, jax, jax + diffrax and the CLI,
  each in a fresh process (median of 3).
* vdp2-options: `compute_tube` at the vdp2 GoTube settings with the ODE
  system's `compiler_options` (`tube.systems.FAST_COMPILE`) and with XLA's
  defaults, alternated in one process after a warm-up, 3 runs each: the
  ratio of the medians.
* vdp2-starts, vdp40-starts: the same for the system's starts rolled out as
  it does by default (`ClosedLoop.sequential`: one after another on a CPU)
  and the other way (vmapped), at T = 2 s / 40 s.
* ip-before / ip-after: the shipped inverted_pendulum expert over 1000 steps,
  batch 512: before = the sweeps' old setting (sphere r0 0.1, order bound,
  per step), after = the new default (reset starts, order bound, joint).
  Measured on `--fresh` new starts from the ball's interior (r0 0.1) and
  from the env's reset distribution: the fraction of trajectories inside
  every slice, and the worst step's fraction.
* halfcheetah, ant: the paper authors' experts (`--anchor-dir`; skipped when
  absent), tubes over `--brax-horizon` steps: the fraction of `--fresh` env
  reset states inside slice 0, before (sphere r0 0.1, per step) and after
  (reset starts, joint). Slice 0 of a per-step tube does not depend on the
  horizon; a joint tube's slice 0 only grows with it, so the "after" figure
  is a lower bound for the full 1000-step tube.

* inverted_pendulum-cost, ant-cost, halfcheetah-cost: the demo's tube
  construction (`TubeSettings()`, the loop's sigma 0.1; ant and halfcheetah
  with the authors' experts over `--brax-horizon` steps) next to the raw
  cost of the same rollouts (as many batches of 512 noisy expert episodes,
  env + expert + noise in one jitted vmapped scan) in the same process,
  cold (compilation included) and warm (called again): the ratio is the
  figure.

* growth: how a build's time and memory grow with the horizon, the sample
  count and the state dimension, one measured point per fresh process
  (compilation included, cache off; peak RSS from the process's own
  rusage, and its RSS after the imports, before the build). Horizon: the
  demo's tube construction of the shipped inverted_pendulum expert (σ 0.1)
  over 100-800 steps, batch 512; samples: the same over 200 steps with
  batches of 128-2048; dimension: a linear map x' = 0.99 Q x (Q a random
  rotation) of n = 4-256 from a sphere of radius 0.1, 200 steps, batch 512
  (the tube's statistics alone: no env, no policy).

Every figure against GoTube comes from `vdp2-cli`: GoTube run in the same
bench run on the same machine, alternated with ours; never a stored constant.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

GOTUBE_SETTING = dict(bound="lipschitz", statement="per-step", initial_set="sphere")


def fresh_flags(system, tube, kind, radius, fresh, key, chunk=250):
    """(fresh, T) bool: new trajectories from the initial set `kind` inside each slice."""
    from tubedagger.tube import ratio
    from tubedagger.tube.gotube import initial_trajectories

    steps = jnp.arange(system.horizon)

    @jax.jit
    def inside(k):
        ys = initial_trajectories(system, kind, radius, k, chunk)
        return jax.vmap(lambda y: jax.vmap(lambda t, yt: ratio(tube, t, yt))(steps, y))(ys) <= 1.0

    return np.concatenate([np.asarray(inside(k)) for k in jax.random.split(key, max(1, fresh // chunk))])


def build(system, config):
    from tubedagger.tube.gotube import CoverageWarning, compute_tube

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", CoverageWarning)
        start = time.perf_counter()
        tube, report = compute_tube(system, config, key=jax.random.PRNGKey(0))
        seconds = time.perf_counter() - start
    return tube, report, seconds, [str(w.message) for w in caught]


def vdp_case(name, args):
    from tubedagger.tube.gotube import GoTubeConfig
    from tubedagger.tube.plot import normalised_volume
    from tubedagger.tube.systems import van_der_pol

    system = van_der_pol(duration=2.0 if name == "vdp2" else 40.0, dt=0.01)
    base = dict(gamma=0.1, mu=1.1, radius=0.01, batch_size=args.vdp_batch)
    for label, extra in (("GoTube's (lipschitz, per-step, sphere)", GOTUBE_SETTING),
                         ("default (order, joint, sphere)", dict(initial_set="sphere"))):
        config = GoTubeConfig(**base, **extra)
        tube, report, seconds, caught = build(system, config)
        flags = fresh_flags(system, tube, "sphere", config.radius, args.fresh, jax.random.PRNGKey(1))
        print(f"| Van der Pol {name[3:]} s, {label} | {system.horizon} | {seconds:.2f} | {report.samples} | "
              f"{report.compilations} | {report.min_coverage:.4f} ({report.target:.4g}) | "
              f"{normalised_volume(tube).mean():.4g} | {flags.mean(axis=0).min():.3f} | {flags.all(axis=1).mean():.3f} |",
              flush=True)
        for message in caught:
            print(f"  warning: {message}")


def vdp_variants_case(name, args):
    """compute_tube at GoTube's settings for two builds of the same ODE system, alternated in one process."""
    import dataclasses

    from tubedagger.tube.gotube import GoTubeConfig
    from tubedagger.tube.systems import van_der_pol

    current = van_der_pol(duration=40.0 if name.startswith("vdp40") else 2.0, dt=0.01)
    if name.endswith("-options"):
        other_label, other = "XLA defaults", dataclasses.replace(current, compiler_options=None)
        label = f"compute_tube with {current.compiler_options}"
    else:
        other_label = "vmapped starts"
        other = dataclasses.replace(current, sequential=not current.sequential)
        label = f"compute_tube with sequential={current.sequential}"
    config = GoTubeConfig(gamma=0.1, mu=1.1, radius=0.01, batch_size=args.vdp_batch, **GOTUBE_SETTING)
    build(current, config)  # warm-up: jax's own first-use costs fall on neither side
    times = {"current": [], "other": []}
    for _ in range(3):
        for key, system in (("current", current), ("other", other)):
            times[key].append(build(system, config)[2])
    current_s, other_s = (float(np.median(times[k])) for k in ("current", "other"))
    print(f"{name}: {label}: {', '.join(f'{t:.2f}' for t in times['current'])} s; "
          f"{other_label}: {', '.join(f'{t:.2f}' for t in times['other'])} s; median ratio "
          f"{current_s / other_s:.2f}", flush=True)


VDP_CLI = ["tube", "compute", "--system", "van_der_pol", "--radius", "0.01", "--gamma", "0.1", "--mu", "1.1",
           "--dt", "0.01", "--duration", "2", "--bound", "lipschitz", "--statement", "per-step",
           "--initial-set", "sphere", "--overwrite"]
"""Our command at GoTube's Van der Pol settings (`--batch-size` and `--out` are added per run)."""
GOTUBE_CLI = ["main.py", "--benchmark", "vdp", "--radius", "0.01", "--mu", "1.1", "--gamma", "0.1",
              "--time_step", "0.01", "--time_horizon", "2", "--score"]
"""GoTube's own command at the same settings (`--batch_size` added per run). `--score` appends a CSV row
whose sixth field is its computation time: from after its imports to the end, compilation included."""


def _our_command():
    executable = shutil.which("tubedagger")
    return [executable] if executable else [sys.executable, "-m", "tubedagger.cli"]


def _run_ours(args, out: Path, cache: str) -> tuple[float, float]:
    """(whole-process seconds, seconds inside compute_tube as the command prints them)."""
    import re

    env = {**os.environ, "TUBEDAGGER_COMPILATION_CACHE": cache}
    command = _our_command() + VDP_CLI + ["--batch-size", str(args.vdp_batch), "--out", str(out)]
    start = time.perf_counter()
    done = subprocess.run(command, check=True, env=env, capture_output=True, text=True)
    whole = time.perf_counter() - start
    return whole, float(re.search(r"\), ([0-9.]+) s\n", done.stdout).group(1))


def _gotube_folder(args) -> Path | None:
    """A writable copy of GoTube (`--gotube`, read-only, never part of the project) with its own venv, or None
    when it is absent. GoTube writes into its working folder and needs plain jax, not our pins."""
    source = args.gotube / "src"
    if not (source / "main.py").exists():
        return None
    work = Path(args.gotube_work)
    if not (work / ".venv" / "bin" / "python").exists():
        shutil.copytree(source, work, dirs_exist_ok=True)
        subprocess.run(["chmod", "-R", "u+w", str(work)], check=True)
        subprocess.run([sys.executable, "-m", "venv", str(work / ".venv")], check=True)
        subprocess.run([str(work / ".venv" / "bin" / "pip"), "install", "-q", "jax", "jaxlib", "scipy", "matplotlib"],
                       check=True, capture_output=True)
    for folder in ("saved_outputs", "logged"):  # GoTube writes there and does not create them
        (work / folder).mkdir(exist_ok=True)
    return work


def _run_gotube(work: Path, batch: int) -> tuple[float, float]:
    """(whole-process seconds, GoTube's own computation time from its --score row)."""
    scores = work / "all_prob_scores.csv"
    scores.unlink(missing_ok=True)
    start = time.perf_counter()
    subprocess.run([str(work / ".venv" / "bin" / "python")] + GOTUBE_CLI + ["--batch_size", str(batch)], cwd=work,
                   check=True, capture_output=True)
    whole = time.perf_counter() - start
    return whole, float(scores.read_text().strip().splitlines()[-1].split(",")[5])


def vdp_cli_case(args):
    """GoTube and `tubedagger tube compute` at GoTube's settings, whole processes, alternated in one run.

    Each round runs GoTube, then ours with the compilation cache off, then ours with a warm cache (a
    temp folder warmed by one run first). Without GoTube (`--gotube` absent) our times alone, no ratio.
    """
    import tempfile

    work = _gotube_folder(args)
    with tempfile.TemporaryDirectory() as tmp:
        out, cache = Path(tmp) / "vdp.npz", str(Path(tmp) / "cache")
        _run_ours(args, out, cache)  # warms the cache: traced and compiled programs
        rows = []
        for _ in range(args.rounds):
            gotube = _run_gotube(work, args.vdp_batch) if work is not None else None
            cold, warm = _run_ours(args, out, "off"), _run_ours(args, out, cache)
            rows.append((gotube, cold, warm))
    print("| round | GoTube whole / compute [s] | ours, cache off: whole / compute [s] | ours, cache warm: whole / "
          "compute [s] | ratio whole off / warm | ratio compute off / warm |")
    print("|---|---|---|---|---|---|")
    for i, (gotube, cold, warm) in enumerate(rows, 1):
        if gotube is None:
            ratios = "no GoTube | no GoTube"
            gotube_cell = f"absent ({args.gotube})"
        else:
            ratios = (f"{gotube[0] / cold[0]:.0f}x / {gotube[0] / warm[0]:.0f}x | "
                      f"{gotube[1] / cold[1]:.0f}x / {gotube[1] / warm[1]:.0f}x")
            gotube_cell = f"{gotube[0]:.1f} / {gotube[1]:.1f}"
        print(f"| {i} | {gotube_cell} | {cold[0]:.2f} / {cold[1]:.2f} | {warm[0]:.2f} / {warm[1]:.2f} | {ratios} |",
              flush=True)


PHASES_DRIVER = r"""
import sys, time
begin = time.perf_counter()
import collections, jax, jax.monitoring
after_jax = time.perf_counter()
phases = collections.defaultdict(float)
jax.monitoring.register_event_duration_secs_listener(lambda event, seconds, **_: phases.__setitem__(event, phases[event] + seconds))
import tubedagger.cli
after_cli = time.perf_counter()
tubedagger.cli.main(sys.argv[1:])
end = time.perf_counter()
print("PHASES", after_jax - begin, after_cli - after_jax, end - after_cli, time.time(), dict(phases))
"""


def vdp_phases_case(args):
    """Where the whole command's seconds go: start-up, `import jax`, the CLI's imports, the command (with
    jax's own trace / lower / compile durations summed over its programs, which may overlap on threads),
    and the exit. Cache off and warm, 3 runs each, medians."""
    import ast
    import tempfile

    def once(out, cache):
        env = {**os.environ, "TUBEDAGGER_COMPILATION_CACHE": cache}
        start = time.perf_counter()
        done = subprocess.run([sys.executable, "-c", PHASES_DRIVER] + VDP_CLI +
                              ["--batch-size", str(args.vdp_batch), "--out", str(out)],
                              check=True, env=env, capture_output=True, text=True)
        whole, wall_end = time.perf_counter() - start, time.time()
        fields = done.stdout.split("PHASES ")[1].split(" ", 4)
        jax_s, cli_s, command_s, ended = (float(x) for x in fields[:4])
        events = ast.literal_eval(fields[4].strip())
        short = {k.rsplit("/", 1)[-1].replace("_duration", ""): v for k, v in events.items()}
        exit_s = wall_end - ended
        startup = whole - jax_s - cli_s - command_s - exit_s
        return {"whole": whole, "start-up": startup, "import jax": jax_s, "import tubedagger.cli": cli_s,
                "command": command_s, "trace": short.get("jaxpr_trace", 0.0),
                "lower": short.get("jaxpr_to_mlir_module", 0.0), "compile": short.get("backend_compile", 0.0),
                "exit": exit_s}

    with tempfile.TemporaryDirectory() as tmp:
        out, cache = Path(tmp) / "vdp.npz", str(Path(tmp) / "cache")
        once(out, cache)
        runs = {"cache off": [once(out, "off") for _ in range(3)], "cache warm": [once(out, cache) for _ in range(3)]}
    names = list(runs["cache off"][0])
    print("| run | " + " | ".join(f"{n} [s]" for n in names) + " |")
    print("|---|" + "---|" * len(names))
    for label, measured in runs.items():
        print(f"| {label} | " + " | ".join(f"{np.median([m[n] for m in measured]):.2f}" for n in names) + " |",
              flush=True)


def imports_case(args):
    """Seconds to import what an ODE tube needs, each in a fresh process (median of 3): the floor under the
    whole command."""
    steps = {"ml_dtypes": "import ml_dtypes", "jax": "import jax", "jax + diffrax": "import jax, diffrax",
             "tubedagger.cli": "import tubedagger.cli"}
    cells = []
    for label, code in steps.items():
        times = []
        for _ in range(3):
            done = subprocess.run([sys.executable, "-c", f"import time; t = time.perf_counter(); {code}; "
                                   "print(time.perf_counter() - t)"], check=True, capture_output=True, text=True)
            times.append(float(done.stdout.split()[-1]))
        cells.append(f"{label} {np.median(times):.2f} s")
    import ml_dtypes

    print(f"imports (fresh processes, median of 3; ml_dtypes {ml_dtypes.__version__}): {', '.join(cells)}", flush=True)


def ip_case(name, args):
    from tubedagger.experiments.expert_tube import expert_closed_loop, resolve_expert
    from tubedagger.tube.gotube import GoTubeConfig

    system = expert_closed_loop(resolve_expert("inverted_pendulum", None), horizon=1000)
    if name == "ip-before":
        config = GoTubeConfig(initial_set="sphere", statement="per-step", radius=0.1)
    else:
        config = GoTubeConfig(initial_set="reset", statement="joint")
    tube, report, seconds, caught = build(system, config)
    cells = []
    for kind in ("ball", "reset"):
        flags = fresh_flags(system, tube, kind, 0.1, args.fresh, jax.random.PRNGKey(1))
        cells.append(f"{flags.all(axis=1).mean():.4f} / {flags.mean(axis=0).min():.4f}")
    print(f"| inverted_pendulum, {name[3:]} ({report.initial_set}, {report.statement}) | {seconds:.1f} | "
          f"{report.samples} | {' | '.join(cells)} |", flush=True)
    for message in caught:
        print(f"  warning: {message}")


def anchor_case(name, args):
    from tubedagger.experiments.expert_tube import expert_closed_loop, resolve_expert
    from tubedagger.experiments.tube_diagnosis import diagnose
    from tubedagger.tube.gotube import GoTubeConfig, tube_metadata
    from tubedagger.experiments.tube_diagnosis import DiagnoseSettings

    path = args.anchor_dir / "generalized" / f"{name}.ckpt"
    if not path.is_file():
        print(f"{name}: skipped, no anchor expert at {path}")
        return
    resolved = resolve_expert(name, path)
    system = expert_closed_loop(resolved, horizon=args.brax_horizon)
    for label, config in (("before (sphere r0 0.1, per-step)", GoTubeConfig(initial_set="sphere", statement="per-step")),
                          ("after (reset, joint)", GoTubeConfig(initial_set="reset", statement="joint"))):
        tube, report, seconds, _ = build(system, config)
        metadata = tube_metadata(system, config, report, seed=0)
        ratios = diagnose(tube, metadata, resolved, DiagnoseSettings(resets=args.fresh, episodes=0)).reset_ratios
        print(f"| {name}, {label} | {args.brax_horizon} | {seconds:.0f} | {np.mean(ratios <= 1.0):.3f} | "
              f"{np.mean(ratios <= 0.8):.3f} | {np.median(ratios):.3g} |", flush=True)


def rollout_cost_case(name, args):
    """The demo's tube construction (TubeSettings(): reset starts, joint, claim quantile, the loop's sigma 0.1)
    next to the raw cost of its own rollouts: the same number of noisy expert episodes of the same length,
    env + expert policy + noise in one jitted, vmapped scan per batch, in this process. Cold = first call,
    compilation included; warm = a second identical call."""
    from tubedagger.envs.rollout import rollout_from
    from tubedagger.experiments.config import TubeSettings
    from tubedagger.experiments.expert_tube import closed_loop_env, build_tube, resolve_expert

    env_name = name.removesuffix("-cost")
    path = None if env_name == "inverted_pendulum" else args.anchor_dir / "generalized" / f"{env_name}.ckpt"
    if path is not None and not path.is_file():
        print(f"{name}: skipped, no anchor expert at {path}")
        return
    resolved = resolve_expert(env_name, path)
    settings, sigma = TubeSettings(), 0.1
    horizon = args.brax_horizon if path is not None else None
    times = []
    for _ in range(2):
        begin = time.perf_counter()
        _, report, metadata = build_tube(resolved, settings, horizon=horizon, action_noise=sigma)
        times.append(time.perf_counter() - begin)
    batches = report.samples // settings.batch_size + 2  # the counted ones, the probe and the calibration batch
    steps = int(metadata["settings"]["horizon"])
    env, policy = closed_loop_env(resolved), resolved.expert.policy(deterministic=True)

    def noisy(obs, key):
        return jnp.clip(policy(obs, key) + sigma * jax.random.normal(key, (env.action_size,)), -1.0, 1.0)

    @jax.jit
    def raw(key):
        keys = jax.random.split(key, settings.batch_size)
        trajs = jax.vmap(lambda k: rollout_from(env, noisy, env.reset(k), k, steps)[1])(keys)
        return trajs.obs.sum()

    raw_times = []
    for _ in range(2):
        begin = time.perf_counter()
        for b in range(batches):
            raw(jax.random.PRNGKey(b)).block_until_ready()
        raw_times.append(time.perf_counter() - begin)
    print(f"| {env_name} | {steps} | {batches} x {settings.batch_size} | {times[0]:.1f} / {times[1]:.1f} | "
          f"{raw_times[0]:.1f} / {raw_times[1]:.1f} | {times[0] / raw_times[0]:.2f} / {times[1] / raw_times[1]:.2f} |",
          flush=True)


GROWTH_POINTS = [("horizon", h) for h in (100, 200, 400, 800)] + [("samples", b) for b in (128, 512, 2048)] + \
    [("dimension", n) for n in (4, 16, 64, 256)]
"""(what grows, its value) of the growth case: see the module docstring."""


def growth_point(kind: str, value: int) -> dict:
    """One build of the growth case in this process: its seconds, samples, slices and memory (MiB)."""
    import resource

    from tubedagger.experiments.config import TubeSettings
    from tubedagger.experiments.expert_tube import build_tube, resolve_expert
    from tubedagger.tube.gotube import GoTubeConfig, compute_tube
    from tubedagger.tube.systems import linear_closed_loop

    def rss_mib():
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    if kind == "dimension":
        rotation, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(value, value)))
        system = linear_closed_loop(0.99 * rotation, np.ones(value), horizon=200)
        config = GoTubeConfig(initial_set="sphere", radius=0.1, batch_size=512)
        before = rss_mib()
        start = time.perf_counter()
        tube, report = compute_tube(system, config, key=jax.random.PRNGKey(0))
    else:
        resolved = resolve_expert("inverted_pendulum", None)
        settings = TubeSettings(batch_size=value if kind == "samples" else 512)
        before = rss_mib()
        start = time.perf_counter()
        tube, report, _ = build_tube(resolved, settings, horizon=value if kind == "horizon" else 200,
                                     action_noise=0.1)
    jax.block_until_ready(tube)
    seconds = time.perf_counter() - start
    return {"kind": kind, "value": value, "seconds": seconds, "samples": int(report.samples),
            "steps": int(np.shape(tube.center)[0]), "state": int(np.shape(tube.center)[1]),
            "rss_before_mib": before, "rss_peak_mib": rss_mib()}


def growth_case(args):
    """Every growth point in its own process (cache off), one table row each."""
    import json

    env = {**os.environ, "TUBEDAGGER_COMPILATION_CACHE": "off"}
    print("| grows | value | steps | state size | counted samples | build [s] | build per (counted sample x step) [us] | "
          "RSS after imports [MiB] | peak RSS [MiB] | peak - after imports [MiB] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for kind, value in GROWTH_POINTS:
        done = subprocess.run([sys.executable, __file__, "--growth-point", kind, str(value)], env=env,
                              capture_output=True, text=True, check=True)
        row = json.loads(done.stdout.strip().splitlines()[-1])
        per = row["seconds"] / (row["samples"] * row["steps"]) * 1e6
        print(f"| {kind} | {value} | {row['steps']} | {row['state']} | {row['samples']} | {row['seconds']:.1f} | "
              f"{per:.2f} | {row['rss_before_mib']:.0f} | {row['rss_peak_mib']:.0f} | "
              f"{row['rss_peak_mib'] - row['rss_before_mib']:.0f} |", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", nargs="+", default=["vdp2", "vdp40", "vdp2-cli", "ip-before", "ip-after"])
    parser.add_argument("--fresh", type=int, default=1000)
    parser.add_argument("--vdp-batch", type=int, default=100)
    parser.add_argument("--brax-horizon", type=int, default=100)
    parser.add_argument("--rounds", type=int, default=2, help="vdp2-cli: rounds of GoTube, ours cold, ours warm")
    parser.add_argument("--gotube", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "anchor-gotube",
                        help="an unmodified GoTube (its src/main.py); absent: our times alone, no ratio")
    parser.add_argument("--gotube-work", default="/tmp/bench-gotube", help="GoTube's writable copy and venv")
    parser.add_argument("--anchor-dir", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "anchor-experts")
    parser.add_argument("--growth-point", nargs=2, metavar=("KIND", "VALUE"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.growth_point is not None:  # one point of the growth case, in the process growth_case started
        import json

        print(json.dumps(growth_point(args.growth_point[0], int(args.growth_point[1]))))
        return
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores")
    for name in args.cases:
        if name in ("vdp2", "vdp40"):
            vdp_case(name, args)
        elif name == "vdp2-cli":
            vdp_cli_case(args)
        elif name == "vdp2-phases":
            vdp_phases_case(args)
        elif name == "imports":
            imports_case(args)
        elif name in ("vdp2-options", "vdp2-starts", "vdp40-starts"):
            vdp_variants_case(name, args)
        elif name in ("ip-before", "ip-after"):
            ip_case(name, args)
        elif name in ("halfcheetah", "ant"):
            anchor_case(name, args)
        elif name in ("inverted_pendulum-cost", "ant-cost", "halfcheetah-cost"):
            print("| env | steps | rollouts | build cold / warm [s] | raw rollouts cold / warm [s] | ratio cold / warm |")
            rollout_cost_case(name, args)
        elif name == "growth":
            growth_case(args)
        else:
            raise SystemExit(f"unknown case {name!r}")


if __name__ == "__main__":
    main()
