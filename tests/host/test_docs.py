"""docs/host.md's Python example runs as printed."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_the_python_api_example_runs(capsys):
    text = (ROOT / "docs" / "host.md").read_text().split("## The Python API")[1]
    code = re.search(r"```python\n(.*?)```", text, flags=re.S).group(1)
    exec(compile(code, "docs/host.md (Python API)", "exec"), {})
    assert capsys.readouterr().out.strip() == "(2,) True joint"
