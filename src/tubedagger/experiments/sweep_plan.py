"""`tubedagger sweep CONFIG OUT --plan`: what a sweep would run, before it runs anything.

    for line in plan_lines(load_sweep_config("docs/demo-newer-baselines.toml"), "runs/newer"):
        print(line)

For each group (one compiled program: an algorithm and its tube variant) its cells (settings × seeds), how
many a run folder already holds, the iterations at most and how long its program took to be ready the last
time on this machine (`programs.cache.program_seconds`; "never compiled here" otherwise); then the tubes still
to build with the expert calls they cost at least (probe, calibration for a joint statement, one counted
batch: `batch_size` rollouts each, of the horizon's steps; more counted batches where the bound needs them)
and the demonstrations' calls per run. Nothing is written, no program is traced.
"""

from __future__ import annotations

from pathlib import Path

from tubedagger.experiments.config import SweepConfig


def plan_lines(config: SweepConfig, run_dir: str | Path | None = None) -> list[str]:
    """The plan's lines (see the module docstring); `run_dir`: a run folder whose stored cells are skipped."""
    from tubedagger.programs.cache import program_seconds
    from tubedagger.envs.registry import env_spec
    from tubedagger.experiments.store import ResultsStore
    from tubedagger.experiments.expert_tube import resolve_expert
    from tubedagger.experiments.sweep import group_key, plan
    from tubedagger.progress import counted

    resolved = resolve_expert(config.env, config.expert)
    path, sha = resolved.path, resolved.sha256
    cells = plan(config, sha)
    stored = set()
    if run_dir is not None and (Path(run_dir) / "store.json").is_file():
        stored = set(ResultsStore(run_dir).cells())
    groups: dict[tuple, list] = {}
    for cell in cells:
        groups.setdefault(cell.group, []).append(cell)
    pending = [c for c in cells if c.cell_id not in stored]
    lines = [f"sweep {config.name}: {config.env}, expert {path} (sha256 {sha[:12]}), "
             f"{counted(len(config.seeds), 'seed')}; {counted(len(cells), 'cell')} in "
             f"{counted(len(groups), 'group')} (one compiled program each); {len(cells) - len(pending)} stored, "
             f"{len(pending)} to run"]
    known = []
    for (algorithm, variant), group in groups.items():
        done = sum(c.cell_id in stored for c in group)
        readings = program_seconds(group_key(group))
        seconds = readings.get("again", readings.get("first"))
        known.append(seconds)
        ready = f"ready in {seconds:.0f} s the last time here" if seconds is not None else "never compiled here"
        label = algorithm + (f"-{variant}" if variant else "")
        settings = len(group) // len(config.seeds)
        lines.append(f"  {label}: {counted(len(group), 'cell')} ({counted(settings, 'setting')} x "
                     f"{counted(len(config.seeds), 'seed')}), {done} stored; "
                     f"{config.loop_config(algorithm).iterations} iterations at most; program {ready}")
    horizon = config.loop.episode_length or env_spec(config.env).episode_length
    variants = sorted({c.variant for c in pending if c.variant})
    tube_dir = Path(run_dir) / "tubes" if run_dir is not None else None
    for variant in variants:
        stored_tube = None if tube_dir is None else tube_dir / f"{variant.replace('+', '-')}.npz"  # as the sweep names it
        if stored_tube is not None and stored_tube.is_file():
            lines.append(f"tube {variant}: built already ({stored_tube})")
            continue
        settings = config.tube
        steps = int(settings.horizon or horizon)
        if variant == "auto":  # `experiments.auto_tube`: one set of rollouts for every candidate, then the scoring
            from tubedagger.experiments.auto_tube import auto_source

            auto = auto_source(settings, 0.0, config.loop).auto
            calls = (3 * settings.batch_size + auto.noisy_episodes + auto.demos) * steps
            lines.append(f"tube auto: to choose, {3 * settings.batch_size:,} rollouts (probe, calibration and counted "
                         f"batches of {settings.batch_size}), {auto.noisy_episodes} noisy-expert episodes and "
                         f"{auto.demos} demonstrations of {steps} steps = {calls:,} expert calls")
            continue
        if settings.source is not None:
            lines.append(f"tube {variant}: to build with source {settings.source['name']!r} (what it costs the "
                         "expert is counted in the tube's metadata, expert_calls)")
            continue
        batches = 2 + int(settings.statement == "joint" and settings.joint_scale == "calibrated")
        calls = batches * settings.batch_size * steps
        lines.append(f"tube {variant}: to build, at least {batches * settings.batch_size:,} rollouts of {steps} "
                     f"steps = {calls:,} expert calls ({settings.statement} statement, initial set "
                     f"{settings.initial_set or 'reset'}, batch {settings.batch_size})")
    demos = max((config.loop_config(a).expert_episodes for a in config.algorithms), default=0)
    lines.append(f"demonstrations: {counted(demos, 'expert episode')} of up to {horizon} steps per run (up to "
                 f"{counted(demos * horizon, 'expert call')} each)")
    if known and all(s is not None for s in known):
        lines.append(f"compiling: about {sum(known):.0f} s of programs (measured here before; they compile on "
                     "parallel threads)")
    else:
        lines.append("compiling: some programs were never compiled here; the progress line estimates them from "
                     "the first ones")
    return lines


__all__ = ["plan_lines"]
