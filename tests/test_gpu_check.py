"""bench/gpu_check.sh, the prepared GPU check, in its dry run on the CPU: every step's command runs (the tests
only collected, the demo and the sweep asked for --help) and the record names each step with its exit status."""

import os
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "bench" / "gpu_check.sh"


def test_the_dry_run_checks_every_step_and_writes_the_record(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "OUT"}
    done = subprocess.run(["bash", str(SCRIPT), "--dry-run", "--out", str(tmp_path)], capture_output=True,
                          text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    record = (tmp_path / "gpu-check.md").read_text()
    assert "dry run" in record.splitlines()[0]
    rows = dict(re.findall(r"^\| ([a-z-]+) \| [0-9.]+ \| (\d+) \|$", record, flags=re.M))
    assert rows == {"device": "0", "tests": "0", "demo-cold": "0", "demo-warm": "0", "ant-sweep": "0"}, record
    assert re.search(r"Tests: \d+(/\d+)? tests collected", record), record
    assert "jax 0.9.2" in (tmp_path / "device.log").read_text()
    assert "--out" in (tmp_path / "demo-cold.log").read_text()  # the demo's --help was printed


def test_an_unknown_option_is_refused_by_name(tmp_path):
    done = subprocess.run(["bash", str(SCRIPT), "--fast"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "unknown option '--fast'" in done.stderr
