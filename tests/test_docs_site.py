"""The docs site builds without a warning, its API reference documents the public API, and its pages are the
README's guides (no page is left out of the navigation)."""

import os
import re
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def test_the_docs_site_builds_strictly_with_the_api_reference(tmp_path):
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                          cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert done.returncode == 0, done.stderr[-3000:]
    assert "WARNING" not in done.stderr, done.stderr[-3000:]
    loop = (tmp_path / "site" / "api" / "loop" / "index.html").read_text()
    for name in ("make_run", "LoopConfig", "TubeGate", "register", "IterationCore"):
        assert re.search(rf'id="tubedagger\.loop\.[a-z_]+\.{name}"', loop), name
    sources = (tmp_path / "site" / "api" / "experiments" / "index.html").read_text()
    assert 'id="tubedagger.experiments.tube_sources.TubeSource"' in sources


def test_the_cli_reference_is_the_commands_own_help():
    sys.path.insert(0, str(ROOT / "docs"))
    from render_cli import PAGE, page

    assert PAGE.read_text() == page(), "docs/cli-reference.md is stale: python docs/render_cli.py"


def test_every_guide_is_in_the_navigation_and_the_readme_links_it():
    def pages(entries):
        for entry in entries:
            value = next(iter(entry.values())) if isinstance(entry, dict) else entry
            yield from pages(value) if isinstance(value, list) else [value]

    nav = set(pages(yaml.safe_load((ROOT / "mkdocs.yml").read_text())["nav"]))
    guides = {str(p.relative_to(ROOT / "docs")) for p in (ROOT / "docs").rglob("*.md")}
    assert guides == nav, f"not in mkdocs.yml's nav: {sorted(guides - nav)}; missing: {sorted(nav - guides)}"
    readme = (ROOT / "README.md").read_text()
    linked = set(re.findall(r"\]\(docs/([\w/.-]+\.md)\)", readme))
    assert {p for p in guides if not p.startswith("api/") and p != "index.md"} <= linked
    assert len(readme.splitlines()) <= 250
