"""LICENSE, CITATION.cff, the README's citation and the extras agree with each other and with pyproject."""

import tomllib
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
TITLE = "TubeDAgger: Reducing the Number of Expert Interventions with Stochastic Reach-Tubes"
AUTHORS = ["Lemmel", "Kranzl", "Lamine", "Neubauer", "Grosu", "Neubauer"]


def test_license_is_the_mit_license_pyproject_names():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == {"text": "MIT"}
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "the tubedagger authors" in text


def test_citation_cff_cites_the_paper_and_gotube():
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["license"] == "MIT"
    paper = cff["preferred-citation"]
    assert paper["title"] == TITLE and [a["family-names"] for a in paper["authors"]] == AUTHORS
    (gotube,) = cff["references"]
    assert gotube["title"].startswith("GoTube") and gotube["year"] == 2022
    assert gotube["authors"][0]["family-names"] == "Gruenbacher" and "AAAI" in gotube["collection-title"]
    readme = (ROOT / "README.md").read_text()
    assert "## Citing" in readme and "{TubeDAgger}: Reducing the Number of Expert Interventions" in readme
    assert "{GoTube}: Scalable Statistical Verification of Continuous-Depth Models" in readme


def test_the_tensorboard_viewer_the_readme_names_is_a_pinned_extra():
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert extras["tensorboard"] == ["tensorboard==2.21.0"]
    guide = (ROOT / "docs" / "development.md").read_text()
    assert 'pip install -e ".[tensorboard]" && tensorboard --logdir runs/demo/tensorboard' in guide
