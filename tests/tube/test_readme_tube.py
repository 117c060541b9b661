"""The reach-tube guide's example (docs/tubes.md) runs as printed and prints the claim it shows."""

import re
from pathlib import Path

GUIDE = Path(__file__).resolve().parents[2] / "docs" / "tubes.md"


def test_reach_tube_example_runs(capsys):
    section = GUIDE.read_text()
    code = re.search(r"```python\n(.*?)```", section, flags=re.S).group(1)
    namespace = {}
    exec(compile(code, "docs/tubes.md", "exec"), namespace)
    printed = capsys.readouterr().out
    assert printed.startswith("P(a fresh trajectory from the reset distribution lies inside every slice) >= 0.8")
    assert float(namespace["r"]) <= 1.0  # the nominal trajectory lies inside its own tube
