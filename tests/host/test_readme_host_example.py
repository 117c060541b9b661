"""The Gymnasium worked example of docs/gymnasium.md, run as printed in a fresh folder."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_the_readme_gymnasium_example_runs_as_printed(tmp_path):
    text = (ROOT / "docs" / "gymnasium.md").read_text().split("Worked example on Gymnasium's `InvertedPendulum-v5`")[1]
    block = re.search(r"```bash\n(.*?)```", text, flags=re.S).group(1)
    lines = [line for line in block.splitlines() if not line.startswith("pip install")]  # installed already
    script = "set -e\n" + "\n".join(lines)
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    done = subprocess.run(["bash", "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=3000)
    assert done.returncode == 0, done.stderr[-3000:]
    out = done.stdout
    assert "12 runs in runs/pendulum/results" in out and "report runs/pendulum/report/report.md" in out
    assert "expert calls: demonstrations, the tube, and the loop until solved" in out
    assert re.search(r"InvertedPendulum-v5: return \S+ ± \S+ over 5 episodes", out)
    assert (tmp_path / "runs" / "pendulum" / "novices" / "tube-obs_seed0").is_dir()
