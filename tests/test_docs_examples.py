"""Every code block of the README and the docs runs as written: collected here, page by page.

A block is run by this file unless the line before its fence says otherwise:

* `<!-- docs-test: by tests/FILE.py::TEST -->`: a named test runs it (and checks what it prints); this
  file checks that the test exists.
* `<!-- docs-test: slow -->`: it needs minutes; it runs here under `-m slow`.
* `<!-- docs-test: needs MODULE -->`: it needs an optional extra; it runs here under `-m slow` where MODULE
  imports.
* `<!-- docs-test: skip: REASON -->`: it cannot run on a test machine; REASON is one of `SKIP_REASONS`.

How a page runs: its blocks in order, in one fresh folder (with `docs/` of this repository in it, as the pages
name the files they ship), sharing one Python namespace. A Python block whose
first line is `# NAME.py` is written to that folder as the file NAME.py (later blocks import it); other Python
blocks are executed; a bash block runs with `bash -e` there, the venv's commands first on PATH; a TOML block
is a sweep file (or a table of one, checked inside a minimal sweep on nav2d) and must validate. `text` and
`bibtex` blocks are output and data, not code. `pip install -e ".[EXTRA]"` lines are not run: each EXTRA must
be an extra of pyproject.toml whose packages this test venv has.
"""

from __future__ import annotations

import importlib.metadata
import os
import re
import subprocess
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = ["README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md")
                              if p.name != "cli-reference.md")]  # the CLI reference is the commands' --help
FENCE = re.compile(r"^(?P<indent> *)```(?P<lang>\w+)\n(?P<body>.*?)^(?P=indent)```", re.S | re.M)
MARK = re.compile(r"<!-- docs-test: (?P<mark>.+?) -->\s*$")
OUTPUT = {"text", "bibtex"}
SKIP_REASONS = {
    "network": "fetches from the internet, which test machines cannot reach",
    "server": "starts a server that runs until it is stopped",
    "gpu": "sized for a GPU",
}
PIP_EXTRA = re.compile(r"""^pip install -e "\.\[(?P<extras>[\w,-]+)\]"$""")


@dataclass(frozen=True)
class Block:
    page: str
    line: int
    lang: str
    body: str
    mark: str
    """'' (run here), 'slow', 'by ...', 'needs MODULE' or 'skip: REASON'."""

    @property
    def where(self) -> str:
        return f"{self.page}:{self.line} ({self.lang})"


def blocks(page: str) -> list[Block]:
    """The page's fenced code blocks (indented ones included), with the mark on the line before each."""
    text = (ROOT / page).read_text()
    found = []
    for match in FENCE.finditer(text):
        before = text[:match.start()].rstrip("\n").rsplit("\n", 1)[-1]
        mark = MARK.search(before)
        indent = len(match.group("indent"))
        body = "\n".join(line[indent:] for line in match.group("body").splitlines())
        found.append(Block(page, text[:match.start()].count("\n") + 1, match.group("lang"), body + "\n",
                           mark.group("mark") if mark else ""))
    return found


def every_block() -> list[Block]:
    return [block for page in PAGES for block in blocks(page)]


def test_every_block_has_a_known_language_and_mark():
    for block in every_block():
        assert block.lang in OUTPUT | {"python", "bash", "toml"}, f"{block.where}: a {block.lang!r} block"
        mark = block.mark
        if mark.startswith("skip: "):
            assert mark[len("skip: "):] in SKIP_REASONS, f"{block.where}: skip reason {mark!r}; allowed: " \
                                                           f"{', '.join(SKIP_REASONS)}"
        elif mark.startswith("by "):
            path, _, name = mark[3:].partition("::")
            assert (ROOT / path).is_file(), f"{block.where}: {path} does not exist"
            assert re.search(rf"^def {re.escape(name)}\(", (ROOT / path).read_text(), flags=re.M), \
                f"{block.where}: {path} has no test {name}"
        else:
            assert mark in ("", "slow") or mark.startswith("needs "), f"{block.where}: unknown mark {mark!r}"


def test_what_is_skipped_is_only_what_cannot_run_here():
    """A skip is for the network, a server or a GPU; anything else runs (here, under slow, or by its test)."""
    skipped = [block for block in every_block() if block.mark.startswith("skip: ")]
    assert len(skipped) <= 3, [block.where for block in skipped]


def _installed(requirement: str) -> bool:
    """Whether this venv has `requirement` ("name[extras]==version") at that version."""
    name, _, version = requirement.partition("==")
    try:
        return importlib.metadata.version(name.split("[")[0]).split("+")[0] == version or not version
    except importlib.metadata.PackageNotFoundError:
        return False


def _check_pip_line(line: str, block: Block) -> None:
    match = PIP_EXTRA.match(line)
    assert match, f"{block.where}: {line!r}; allowed as an install line: pip install -e \".[EXTRA]\""
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    for extra in match.group("extras").split(","):
        assert extra in extras, f"{block.where}: no extra {extra!r} in pyproject.toml; extras: {', '.join(extras)}"
        missing = [r for r in extras[extra] if not _installed(r)]
        if missing:
            pytest.skip(f"{block.where}: the extra {extra!r} is not installed here ({', '.join(missing)})")


def _run_bash(block: Block, folder: Path) -> None:
    lines, kept = block.body.splitlines(), []
    for line in lines:
        head, sep, rest = line.partition(" && ")
        if head.startswith("pip install"):
            _check_pip_line(head.split("#", 1)[0].strip(), block)
            line = rest if sep else ""
        kept.append(line)
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
           "PYTHONPATH": os.pathsep.join([str(folder), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    done = subprocess.run(["bash", "-e", "-c", "\n".join(kept)], cwd=folder, env=env, capture_output=True,
                          text=True, timeout=1800)
    assert done.returncode == 0, f"{block.where} exited {done.returncode}:\n{done.stdout[-3000:]}\n" \
                                 f"{done.stderr[-3000:]}"


def _check_toml(block: Block) -> None:
    from tubedagger.experiments import sweep_from_dict

    table = tomllib.loads(block.body)
    base = {} if "env" in table else {"name": "docs-example", "env": "nav2d"}
    sweep_from_dict({**base, **table})


def run_page(page: str, folder: Path, *, slow: bool, monkeypatch) -> int:
    """Run the page's blocks in order in `folder`; returns how many ran."""
    from tubedagger.envs import registry

    monkeypatch.chdir(folder)
    monkeypatch.syspath_prepend(str(folder))
    (folder / "docs").symlink_to(ROOT / "docs")  # pages name the shipped files as from the repository's root
    # A page may register envs and import its own files: both undone after it (the registry is per process).
    monkeypatch.setattr(registry, "ENV_SPECS", dict(registry.ENV_SPECS))
    modules = set(sys.modules)
    try:
        return _run_blocks(page, folder, slow=slow)
    finally:
        for name in set(sys.modules) - modules:
            if getattr(sys.modules[name], "__file__", None) and Path(sys.modules[name].__file__).parent == folder:
                del sys.modules[name]


def _run_blocks(page: str, folder: Path, *, slow: bool) -> int:
    namespace: dict = {"__name__": "__docs__"}
    ran = 0
    for block in blocks(page):
        mark = block.mark
        if block.lang in OUTPUT or mark.startswith(("by ", "skip: ")):
            continue
        if mark.startswith("needs "):
            if not slow:
                continue
            pytest.importorskip(mark[len("needs "):])
        if mark == "slow" and not slow:
            continue
        first = block.body.splitlines()[0] if block.body.strip() else ""
        if block.lang in ("python", "toml") and re.fullmatch(r"# [\w.-]+\.(py|toml)", first):
            (folder / first[2:]).write_text(block.body)
            if block.lang == "toml":
                _check_toml(block)
        elif block.lang == "python":
            exec(compile(block.body, block.where, "exec"), namespace)
        elif block.lang == "bash":
            _run_bash(block, folder)
        else:
            _check_toml(block)
        ran += 1
    return ran


def runnable(page: str) -> bool:
    """Whether the page has a block this file runs in the default suite."""
    return any(b.lang not in OUTPUT and b.mark == "" for b in blocks(page))


@pytest.mark.parametrize("page", [p for p in PAGES if runnable(p)])
def test_the_page_runs_as_written(page, tmp_path, monkeypatch):
    assert run_page(page, tmp_path, slow=False, monkeypatch=monkeypatch) > 0


@pytest.mark.slow
@pytest.mark.parametrize("page", [p for p in PAGES
                                  if any(b.mark == "slow" or b.mark.startswith("needs ") for b in blocks(p))])
def test_the_page_runs_as_written_with_its_slow_blocks(page, tmp_path, monkeypatch):
    assert run_page(page, tmp_path, slow=True, monkeypatch=monkeypatch) > 0
