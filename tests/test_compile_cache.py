"""The command line's persistent compilation cache: where it lives, how to switch it off, that it is used."""

import os
import subprocess
import sys
from pathlib import Path

from tubedagger.compile_cache import ENV_VAR, cache_dir


def test_cache_dir_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "mine"))
    assert cache_dir() == tmp_path / "mine"
    for off in ("off", "OFF", "0", "false", "none"):
        monkeypatch.setenv(ENV_VAR, off)
        assert cache_dir() is None
    monkeypatch.delenv(ENV_VAR)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "tubedagger" / "jax"


def test_compiled_programs_land_in_the_folder_and_are_reused(tmp_path):
    """Two fresh processes compile the same function: the first writes an entry, the second only reads."""
    script = (
        "import jax, jax.numpy as jnp\n"
        "from tubedagger.compile_cache import enable_compilation_cache\n"
        "hits = []\n"
        "jax.monitoring.register_event_listener("
        "lambda name, **kw: hits.append(name) if name.endswith('compilation_cache/cache_hits') else None)\n"
        f"enable_compilation_cache({str(tmp_path / 'cache')!r}, min_compile_seconds=0.0)\n"
        "f = jax.jit(lambda x: jnp.sin(x) @ jnp.cos(x).T + 1.0)\n"
        "print(float(f(jnp.ones((8, 8))).sum()), 'hits', len(hits))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != ENV_VAR}
    outputs = []
    for _ in range(2):
        result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120)
        assert result.returncode == 0, result.stderr
        outputs.append(result.stdout)
        if len(outputs) == 1:
            first = sorted(p.name for p in (tmp_path / "cache").rglob("*") if p.is_file())
    assert first, "the first run wrote no cache entry"
    second = sorted(p.name for p in (tmp_path / "cache").rglob("*") if p.is_file())
    value, _, first_hits = outputs[0].split()
    second_value, _, second_hits = outputs[1].split()
    # min_compile_seconds 0 caches the eager ops too: the second run reads f and them.
    assert first_hits == "0" and second_value == value and int(second_hits) >= 1
    assert [n for n in second if n not in first and not n.endswith("-atime")] == []


def test_cli_turns_it_on(tmp_path):
    """`tubedagger` (here: `tubedagger --help`) points jax's cache at the folder the environment names."""
    folder = tmp_path / "cli-cache"
    code = ("import jax\n"
            "from tubedagger.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print('CACHE', jax.config.jax_compilation_cache_dir)\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            env={**os.environ, ENV_VAR: str(folder)}, timeout=120)
    assert result.returncode == 0, result.stderr
    assert f"CACHE {folder}" in result.stdout and folder.is_dir()
