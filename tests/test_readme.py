"""The README's set-up commands and CI stay in step."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def readme_commands() -> list[str]:
    blocks = re.findall(r"```bash\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)
    return [line for b in blocks[:2] for line in b.splitlines() if line and not line.startswith("#")]


def test_ci_runs_exactly_the_readme_test_command():
    install_and_demo, install_and_test = readme_commands()
    ci = (ROOT / ".ci" / "run").read_text()
    assert f"TEST_COMMAND='{install_and_test}'" in ci
    assert "pytest" in install_and_test and "[test]" in install_and_test
    assert install_and_demo.startswith("python3 -m venv .venv") and install_and_demo.endswith("tubedagger demo")


def test_interactive_loop_example_runs(capsys):
    """The README's loop example (nav2d, a 2-pair grid) runs as printed and prints what it says."""
    section = (ROOT / "README.md").read_text().split("## The interactive loop")[1]
    code = re.search(r"```python\n(.*?)```", section, flags=re.S).group(1)
    exec(compile(code, "README.md (interactive loop)", "exec"), {})
    printed = capsys.readouterr().out
    assert printed.startswith("(2, 3) [")


def test_sweep_toml_example_is_a_valid_config():
    """The README's sweep file parses and validates as printed."""
    import tomllib

    from tubedagger.experiments import sweep_from_dict

    section = (ROOT / "README.md").read_text().split("## Experiments")[1]
    text = re.search(r"```toml\n(.*?)```", section, flags=re.S).group(1)
    config = sweep_from_dict(tomllib.loads(text))
    assert config.options["dagger"] == {"schedule": "linear"} and config.params["lazy"] == {"tau_sup": 0.01}


def test_architecture_names_only_modules_that_exist():
    """Every `path.py` or `folder/` ARCHITECTURE.md names is in the package."""
    text = (ROOT / "ARCHITECTURE.md").read_text()
    package = ROOT / "src" / "tubedagger"
    for name in set(re.findall(r"`((?:[a-z_]+/)*[a-z_]+\.py)`", text)):
        assert (package / name).is_file() or (ROOT / name).is_file(), name
