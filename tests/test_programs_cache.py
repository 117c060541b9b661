"""The command line's persistent compilation cache: where it lives, how to switch it off, that it is used,
that it is keyed by the CPU, and that a warm cache is quiet."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tubedagger.programs.cache import ENV_VAR, LOG_LEVEL_VAR, cache_dir, cpu_fingerprint

X86 = ("processor\t: 0\nmodel name\t: Intel(R) Xeon(R) Processor\nflags\t\t: fpu sse2 avx2 avx512f\n\n"
       "processor\t: 1\nmodel name\t: Intel(R) Xeon(R) Processor\nflags\t\t: fpu sse2 avx2 avx512f\n")


def test_cache_dir_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "mine"))
    assert cache_dir() == tmp_path / "mine"
    for off in ("off", "OFF", "0", "false", "none"):
        monkeypatch.setenv(ENV_VAR, off)
        assert cache_dir() is None
    monkeypatch.delenv(ENV_VAR)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "tubedagger" / "jax"


def test_the_cpu_fingerprint_names_the_instruction_set():
    same = X86.replace("fpu sse2 avx2 avx512f", "avx512f avx2 fpu sse2")  # order does not matter
    without_avx512 = X86.replace(" avx512f", "")
    other_model = X86.replace("Intel(R) Xeon(R) Processor", "AMD EPYC 9V74")
    assert cpu_fingerprint(X86) == cpu_fingerprint(same)
    assert len({cpu_fingerprint(X86), cpu_fingerprint(without_avx512), cpu_fingerprint(other_model)}) == 3
    assert cpu_fingerprint() == cpu_fingerprint()  # this machine's, stable


WARM = (
    "{before}"
    "from tubedagger.programs.cache import enable_compilation_cache\n"
    "folder = enable_compilation_cache({folder!r}, min_compile_seconds=0.0)\n"
    "import jax, jax.numpy as jnp\n"
    "hits = []\n"
    "jax.monitoring.register_event_listener("
    "lambda name, **kw: hits.append(name) if name.endswith('compilation_cache/cache_hits') else None)\n"
    "f = jax.jit(lambda x: jnp.sin(x) @ jnp.cos(x).T + 1.0)\n"
    "print(float(f(jnp.ones((8, 8))).sum()), 'hits', len(hits), folder)\n"
)


def _clean_env(**extra):
    env = {k: v for k, v in os.environ.items() if k not in (ENV_VAR, LOG_LEVEL_VAR)}
    return {**env, **extra}


@pytest.mark.parametrize("jax_first", [False, True], ids=["cache-then-jax", "jax-then-cache"])
def test_compiled_programs_land_in_the_cpu_folder_are_reused_and_a_warm_cache_is_quiet(tmp_path, jax_first):
    """Two fresh processes compile the same function: the first writes an entry, the second only reads, and
    neither prints XLA's loader messages (on an AVX-512 host the second printed ~1.8 KB per entry before),
    whether jax was imported before the cache was switched on (as `tubedagger tube compute` does) or not."""
    script = WARM.format(folder=str(tmp_path / "cache"), before="import jax\n" if jax_first else "")
    results = []
    for _ in range(2):
        result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=_clean_env(),
                                timeout=120)
        assert result.returncode == 0, result.stderr
        results.append(result)
        if len(results) == 1:
            first = sorted(p.name for p in (tmp_path / "cache").rglob("*") if p.is_file())
    assert first, "the first run wrote no cache entry"
    second = sorted(p.name for p in (tmp_path / "cache").rglob("*") if p.is_file())
    value, _, first_hits, folder = results[0].stdout.split()
    second_value, _, second_hits, _ = results[1].stdout.split()
    assert Path(folder) == tmp_path / "cache" / f"cpu-{cpu_fingerprint()}"
    assert [p.parent for p in (tmp_path / "cache").rglob("*") if p.is_file()][0].is_relative_to(folder)
    # min_compile_seconds 0 caches the eager ops too: the second run reads f and them.
    assert first_hits == "0" and second_value == value and int(second_hits) >= 1
    assert [n for n in second if n not in first and not n.endswith("-atime")] == []
    for result in results:
        assert "cpu_aot_loader" not in result.stderr and "SIGILL" not in result.stderr, result.stderr[:500]


def test_a_log_level_the_user_set_is_kept(tmp_path):
    code = ("import os\nfrom tubedagger.programs.cache import enable_compilation_cache\n"
            f"enable_compilation_cache({str(tmp_path / 'c')!r})\nprint(os.environ['{LOG_LEVEL_VAR}'])\n")
    for given, expected in ((None, "3"), ("0", "0")):
        env = _clean_env(**({LOG_LEVEL_VAR: given} if given else {}))
        result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
        assert result.returncode == 0 and result.stdout.split()[-1] == expected, result.stderr


def test_an_unwritable_cache_folder_turns_the_cache_off_with_one_line(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code = ("from tubedagger.programs.cache import enable_compilation_cache\n"
            f"print('FOLDER', enable_compilation_cache({str(blocker / 'cache')!r}))\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=_clean_env(),
                            timeout=120)
    assert result.returncode == 0 and "FOLDER None" in result.stdout
    assert result.stderr.count("\n") == 1 and "compilation cache off" in result.stderr and str(blocker) in result.stderr

# That a command (not --help) switches the cache on is tests/test_cli.py::test_a_command_turns_the_compilation_cache_on_after_parsing.


LOOP = (
    "from tubedagger.programs.cache import enable_compilation_cache\n"
    "enable_compilation_cache({folder!r}, min_compile_seconds=0.0)\n"
    "import jax\n"
    "from tubedagger.experiments.config import SweepConfig\n"
    "from tubedagger.experiments.expert_tube import resolve_expert\n"
    "from tubedagger.experiments.sweep import compile_group, plan\n"
    "import tubedagger.loop.run as loop_run\n"
    "traces, original = [], loop_run._iteration\n"
    "loop_run._iteration = lambda *a, **k: traces.append(1) or original(*a, **k)\n"
    "misses = []\n"
    "config = SweepConfig(name='c', env='nav2d', seeds=(0, 1), algorithms=('distance',),\n"
    "                     loop={{'iterations': 2, 'eval_episodes': 2, 'train_steps': 20, 'expert_episodes': 1,\n"
    "                           'episode_length': 40}})\n"
    "resolved = resolve_expert(config.env, config.expert)\n"
    "expert, sha = resolved.expert, resolved.sha256\n"
    "cells = plan(config, sha)\n"
    "jax.monitoring.register_event_listener(\n"
    "    lambda name, **kw: misses.append(name) if name.endswith('compilation_cache/cache_misses') else None)\n"
    "group = compile_group(config, cells, None, expert=expert)\n"
    "metrics = group.batch.run(group.keys, group.params, lambda i, out: None)\n"
    "print('traces', len(traces), 'misses', len(misses), 'reward', float(metrics['eval/reward'].sum()))\n"
)


def test_a_second_process_traces_and_compiles_no_loop_program(tmp_path):
    """The loop's programs (start, iterate, finish of `loop.drive`) carry no host callback, progress
    included, so the persistent cache keeps them, and their traced form is kept beside it
    (`tubedagger.programs.export`): a second process traces no iteration and finds every program in the cache."""
    script = LOOP.format(folder=str(tmp_path / "cache"))
    runs = [subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=_clean_env(),
                           timeout=600) for _ in range(2)]
    for run in runs:
        assert run.returncode == 0, run.stderr[-2000:]
    first, second = (run.stdout.split() for run in runs)
    assert int(first[first.index("traces") + 1]) >= 1 and int(second[second.index("traces") + 1]) == 0
    assert int(first[first.index("misses") + 1]) >= 3  # start, iterate, finish compiled and written
    assert int(second[second.index("misses") + 1]) == 0
    assert first[-1] == second[-1]  # the same metrics from the cached programs


def test_program_seconds_keep_the_first_and_the_again_reading_and_estimate_by_them(tmp_path, monkeypatch):
    """The first reading is the compile, every later one a read-back from the cache: a warm estimate is the
    "again" reading, or the first scaled by the other programs' again/first ratio; none without a record."""
    import json

    from tubedagger.programs import cache

    record = tmp_path / cache.PROGRAM_SECONDS_FILE
    monkeypatch.setattr(cache, "_seconds_file", lambda: record)
    assert cache.program_seconds("lazy") == {} and cache.expected_seconds("lazy") is None
    cache.record_program_seconds("lazy", 40.0)
    assert cache.program_seconds("lazy") == {"first": 40.0}
    assert cache.expected_seconds("lazy") is None  # no program here was ever read back: no ratio
    cache.record_program_seconds("lazy", 4.0)
    cache.record_program_seconds("lazy", 5.0)
    assert cache.program_seconds("lazy") == {"first": 40.0, "again": 5.0}
    assert cache.expected_seconds("lazy") == 5.0
    cache.record_program_seconds("tube", 20.0)
    assert cache.expected_seconds("tube") == 20.0 * 5.0 / 40.0
    # The one-number record of earlier versions reads as a first reading.
    record.write_text(json.dumps({"old": 30.0, "torn": "x"}))
    assert cache.program_seconds("old") == {"first": 30.0} and cache.program_seconds("torn") == {}


def test_the_command_compiles_at_llvm_level_1_unless_xla_flags_name_a_level(monkeypatch):
    """`tubedagger` sets XLA_FLAGS before jax loads (XLA reads them once, then); a user's level is kept."""
    script = ("import os, sys\n"
              "from tubedagger import cli\n"
              "cli.main(['--version'])\n"
              "print(os.environ.get('XLA_FLAGS'), 'jaxlib._jax' in sys.modules)\n")
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    plain = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120)
    assert plain.returncode == 0, plain.stderr
    assert plain.stdout.split()[-2:] == ["--xla_backend_optimization_level=1", "False"], plain.stdout
    mine = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                          env={**env, "XLA_FLAGS": "--xla_backend_optimization_level=2 --xla_cpu_enable_fast_math=false"})
    assert mine.stdout.split()[-3:-1] == ["--xla_backend_optimization_level=2", "--xla_cpu_enable_fast_math=false"]
    from tubedagger.programs.cache import use_fast_compile

    monkeypatch.delenv("XLA_FLAGS")
    assert not use_fast_compile() and "XLA_FLAGS" not in os.environ  # jax is loaded here: too late, and it says so
