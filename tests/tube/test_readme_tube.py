"""The README's reach-tube example runs as printed and prints the claim it shows."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[2] / "README.md"


def test_reach_tube_example_runs(capsys):
    section = README.read_text().split("## Reach-tubes")[1].split("\n## ")[0]
    code = re.search(r"```python\n(.*?)```", section, flags=re.S).group(1)
    namespace = {}
    exec(compile(code, "README.md (reach-tubes)", "exec"), namespace)
    printed = capsys.readouterr().out
    assert printed.startswith("P(a fresh trajectory from the reset distribution lies inside every slice) >= 0.8")
    assert float(namespace["r"]) <= 1.0  # the nominal trajectory lies inside its own tube
