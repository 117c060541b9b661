"""docs/host.md's Python example runs as printed."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_the_python_api_example_runs(capsys):
    text = (ROOT / "docs" / "host.md").read_text().split("## The Python API")[1]
    code = re.search(r"```python\n(.*?)```", text, flags=re.S).group(1)
    exec(compile(code, "docs/host.md (Python API)", "exec"), {})
    assert capsys.readouterr().out.strip() == "(2,) True joint"


def test_the_hg_dagger_keyboard_expert_runs_as_printed_with_a_scripted_person(tmp_path):
    """docs/host.md's my_human.py and its host-run command, through the console script, with stdin as the
    person: forces for the demonstration, then "let the novice act" and "push" in turn."""
    import shutil
    import subprocess
    import sys

    text = (ROOT / "docs" / "host.md").read_text().split("## A person in the loop: HG-DAgger")[1]
    (tmp_path / "my_human.py").write_text(re.search(r"```python\n(.*?)```", text, flags=re.S).group(1))
    command = re.search(r"```bash\n(.*?)```", text, flags=re.S).group(1).replace("\\\n", " ").split()
    assert command[:2] == ["tubedagger", "host-run"]
    command[0] = shutil.which("tubedagger") or str(Path(sys.executable).parent / "tubedagger")
    answers = ["0.5"] * 30 + ["", "-1.0", "", "", "1.0"] * 40  # 30 demonstration steps, then the collections
    done = subprocess.run(command, cwd=tmp_path, input="\n".join(answers) + "\n", capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "force (Enter: the novice acts)" in done.stdout

    from tubedagger.experiments import load_results

    rows = load_results(tmp_path / "runs" / "hg")
    assert set(rows["algorithm"]) == {"hg"} and rows["collect/expert_actions"].sum() > 0
    assert (rows["collect/labels"] == rows["collect/expert_actions"]).all()  # only the person's steps are labels
    assert (rows["collect/expert_queries"] == rows["collect/steps"]).all()  # shown every collection step
