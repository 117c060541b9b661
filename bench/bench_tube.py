"""Benchmark: GoTube tube construction, wall time against the reference tool.

Usage:  python bench/bench_tube.py [--cases vdp2 vdp40 ip ip-order halfcheetah ant] [--fresh 1000]
                                   [--max-samples 16384] [--anchor-dir ../shared/anchor-experts]

Per case: wall time of `compute_tube` (compilation included, as a user waits
for it), samples used, compilations (traces), the coverage bound reached,
the mean tube volume (as (V_t/V_0)^(1/n) averaged over steps, and the mean
log-volume), and the measured coverage: the fraction of `--fresh` new
uniform samples whose trajectory lies inside each slice (worst step) and
inside every slice at once.

Settings are the issue's: Van der Pol gamma 0.1, mu 1.1, r0 0.01, dt 0.01
over 2 s and 40 s; inverted_pendulum with the shipped expert, gamma 0.2,
mu 1.1, r0 0.1, batch 512, 1000 steps (ip-order: the same under the
distribution-free order-statistics bound); halfcheetah and ant with the paper
authors' experts from the anchor folder (skipped with a message when it is
absent). The reference figure for GoTube on this 2-core CPU: Van der Pol at
these settings, 2 s horizon, 366 s (85 samples); 40 s about 75 minutes.
"""

from __future__ import annotations

import argparse
import platform
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

GOTUBE_SECONDS = {"vdp2": 366.0, "vdp40": 75 * 60.0}


def measured_coverage(system, tube, radius, fresh, key):
    """(worst per-step fraction inside, fraction inside at every step) over `fresh` new samples."""
    from tubedagger.tube import ratio
    from tubedagger.tube.gotube import sample_sphere

    steps = jnp.arange(system.horizon)

    @jax.jit
    def inside(x0):
        ys = jax.vmap(system.trajectory)(x0)
        return jax.vmap(lambda y: jax.vmap(lambda t, yt: ratio(tube, t, yt))(steps, y))(ys) <= 1.0

    chunks = [np.asarray(inside(jnp.asarray(system.center0) + radius * sample_sphere(k, 250, system.state_dim)))
              for k in jax.random.split(key, max(1, fresh // 250))]
    flags = np.concatenate(chunks)
    return float(flags.mean(axis=0).min()), float(flags.all(axis=1).mean())


def _batch_line(name, start):
    """A line per batch (long cases run for minutes): samples, coverage bound so far, seconds."""
    def report(samples, info):
        print(f"  {name}: {samples} samples, coverage bound {info['coverage']:.4f} (worst step "
              f"{info['worst_step']}), {time.perf_counter() - start:.0f} s", flush=True)

    return report


def run_case(name, system, config, fresh):
    from tubedagger.tube import log_volume
    from tubedagger.tube.gotube import CoverageWarning, compute_tube
    from tubedagger.tube.plot import normalised_volume

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", CoverageWarning)
        start = time.perf_counter()
        tube, report = compute_tube(system, config, key=jax.random.PRNGKey(0), progress_fn=_batch_line(name, start))
        seconds = time.perf_counter() - start
    per_step, whole = measured_coverage(system, tube, config.radius, fresh, jax.random.PRNGKey(1))
    row = {
        "case": name, "steps": system.horizon, "dim": tube.dim, "seconds": seconds, "samples": report.samples,
        "compilations": report.compilations, "bound": report.min_coverage, "converged": report.converged,
        "mean_norm_volume": float(normalised_volume(tube).mean()),
        "mean_log_volume": float(np.asarray(log_volume(tube)).mean()),
        "inside_worst_step": per_step, "inside_all_steps": whole,
    }
    if caught:
        row["warning"] = str(caught[0].message)
    return row


def cases(names, anchor_dir: Path, max_samples: int):
    from tubedagger.experts import load_expert, load_shipped_expert, shipped_expert_path
    from tubedagger.tube.gotube import GoTubeConfig
    from tubedagger.tube.systems import expert_closed_loop, van_der_pol

    vdp = dict(gamma=0.1, mu=1.1, radius=0.01, batch_size=512, max_samples=max_samples)
    brax = dict(gamma=0.2, mu=1.1, radius=0.1, batch_size=512, max_samples=max_samples)
    for name in names:
        if name in ("vdp2", "vdp40"):
            yield name, van_der_pol(duration=2.0 if name == "vdp2" else 40.0, dt=0.01), GoTubeConfig(**vdp)
        elif name in ("ip", "ip-order"):
            system = expert_closed_loop(load_shipped_expert("inverted_pendulum"), horizon=1000,
                                        checkpoint=shipped_expert_path("inverted_pendulum"))
            yield name, system, GoTubeConfig(**brax, bound="order" if name == "ip-order" else "lipschitz")
        else:
            path = anchor_dir / "generalized" / f"{name}.ckpt"
            if not path.is_file():
                print(f"{name}: skipped, no anchor expert at {path}")
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                expert = load_expert(path, env_name=name)
            yield name, expert_closed_loop(expert, horizon=1000), GoTubeConfig(**brax)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", nargs="+", default=["vdp2", "vdp40", "ip-order", "ip"])
    parser.add_argument("--fresh", type=int, default=1000)
    parser.add_argument("--max-samples", type=int, default=16384)
    parser.add_argument("--anchor-dir", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "anchor-experts")
    args = parser.parse_args()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {platform.processor() or platform.machine()}")
    for name, system, config in cases(args.cases, args.anchor_dir, args.max_samples):
        row = run_case(name, system, config, args.fresh)
        speedup = f", {GOTUBE_SECONDS[name] / row['seconds']:.0f}x faster than GoTube" if name in GOTUBE_SECONDS else ""
        print(f"{name}: {row['steps']} steps, dim {row['dim']}: {row['seconds']:.1f} s{speedup}; "
              f"{row['samples']} samples, {row['compilations']} compilations, bound {row['bound']:.4f} "
              f"(converged {row['converged']}); mean (V_t/V_0)^(1/n) {row['mean_norm_volume']:.4g}, "
              f"mean log V {row['mean_log_volume']:.4g}; fresh samples inside: worst step "
              f"{row['inside_worst_step']:.4f}, all steps {row['inside_all_steps']:.4f}", flush=True)
        if "warning" in row:
            print(f"  warning: {row['warning']}", flush=True)


if __name__ == "__main__":
    main()
