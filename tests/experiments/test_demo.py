"""`tubedagger demo --quick` end to end, and the sweep/report commands' errors."""

import dataclasses
import re

import pytest

from tubedagger.cli import main


def test_quick_demo_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    for name in ("TubeDAgger (obs)", "LazyDAgger", "EnsembleDAgger", "DAgger", "BC", "report",
                 "What this run shows:", "nav2d: TubeDAgger (obs)"):
        assert name in printed, name
    report = (out / "report" / "report.md").read_text()
    assert "Context switches" in report and "Expert actions until solved" in report
    assert "## What this run shows" in report and "vs LazyDAgger" in report
    assert (out / "report" / "figures" / "tube-obs-nav2d.png").is_file()
    assert (out / "tubes" / "obs.npz").is_file() and any((out / "tensorboard").iterdir())
    assert "Expert calls" in report and "expert calls (demonstrations + tube + loop): until solved" in " ".join(printed.split())
    # The tube's diagnosis, printed and in the report; the configuration and the conventions in words.
    assert "Tube obs (joint, from the reset set): " in printed and "Tube obs (joint, from the reset set): " in report
    flat = " ".join(printed.split())
    # Each rate with its count: how many episodes it is of.
    assert re.search(r"As a gate at β\+ 0\.8: a false alarm in \d+% \(\d+ of \d+\) of the noisy expert's episodes;",
                     flat)
    assert "These checks asked the expert " in flat
    assert "## Configuration" in report and "- env: nav2d" in report and "## The tube" in report
    assert "## Conventions" in report and "Context switches are novice → expert hand-overs." in report
    # The best novice of each single-novice gate is kept, and plays like an expert.
    kept = sorted((out / "novices").iterdir())
    assert any(p.name.startswith("tube") for p in kept) and not any(p.name.startswith("ensemble") for p in kept)
    assert main(["play", str(kept[0]), "--episodes", "2"]) == 0
    assert "nav2d: return " in capsys.readouterr().out
    # Rerunning into the same folder is refused without --overwrite; the report regenerates from the store.
    assert main(["demo", "--quick", "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["report", str(out)]) == 0


def test_report_and_sweep_errors(tmp_path, capsys):
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert "no run folder" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nenv = "nav2d"\nalgorithms = ["tube", "magic"]\n')
    assert main(["sweep", str(bad), str(tmp_path / "run")]) == 2
    assert "unknown algorithm 'magic'" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_an_interrupted_overwrite_keeps_the_previous_run(tmp_path, monkeypatch):
    from tubedagger.experiments import demo, sweep

    out = tmp_path / "demo"
    out.mkdir()
    (out / "store.json").write_text("{}")
    (out / "mine.txt").write_text("the previous run")

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep, "run_sweep", killed)
    try:
        demo.run_demo(out, quick=True, overwrite=True)
    except KeyboardInterrupt:
        pass
    else:
        raise AssertionError("the interruption did not propagate")
    assert (out / "mine.txt").read_text() == "the previous run"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]  # no half-made run left beside it


def test_a_user_out_with_a_missing_parent_is_refused(tmp_path, capsys):
    assert main(["demo", "--quick", "--out", str(tmp_path / "typo" / "demo")]) == 2
    assert "does not exist" in capsys.readouterr().err and not (tmp_path / "typo").exists()


def test_the_newer_baselines_sweep_file_is_the_demo_with_two_more_algorithms():
    """docs/demo-newer-baselines.toml (the README's command that adds HG-DAgger and ThriftyDAgger to the demo)
    stays the demo's sweep in everything but its name and algorithm list."""
    import dataclasses
    from pathlib import Path

    from tubedagger.experiments.config import load_sweep_config
    from tubedagger.experiments.demo import demo_config

    path = Path(__file__).resolve().parents[2] / "docs" / "demo-newer-baselines.toml"
    newer, demo = load_sweep_config(path), demo_config()
    assert newer.algorithms == (*demo.algorithms, "hg", "thrifty")
    assert dataclasses.replace(newer, name=demo.name, algorithms=demo.algorithms) == demo


def test_the_demo_takes_seeds_iterations_and_which_novice_to_keep():
    from tubedagger.experiments.demo import demo_config

    demo = demo_config()
    assert demo.novice == "best" and demo.seeds == (0, 1, 2, 3, 4) and demo.loop.iterations == 8
    short = demo_config(seeds=(7,), iterations=3, novice=None)
    assert short.seeds == (7,) and short.loop == dataclasses.replace(demo.loop, iterations=3) and short.novice is None
    with pytest.raises(ValueError, match="iterations"):
        demo_config(iterations=0)


def test_sweep_plan_says_what_would_run_and_writes_nothing(tmp_path, capsys):
    import pandas as pd

    from tubedagger.experiments import ResultsStore, load_sweep_config
    from tubedagger.experiments.expert_tube import resolve_expert
    from tubedagger.experiments.sweep import plan

    out = tmp_path / "run"
    assert main(["sweep", "nav2d", str(out), "--plan"]) == 0
    printed = capsys.readouterr().out
    config = load_sweep_config("nav2d")
    cells = plan(config, resolve_expert(config.env, config.expert).sha256)
    assert f"{len(cells)} cells in " in printed and f"0 stored, {len(cells)} to run" in printed
    batches = 3 if config.tube.statement == "joint" else 2
    assert f"at least {batches * config.tube.batch_size:,} rollouts of 200 steps" in printed
    assert not out.exists()
    store = ResultsStore(out, create=True)  # one cell stored: the plan skips it
    store.write(cells[0].cell_id, pd.DataFrame({"iteration": [0], "eval/reward": [1.0]}))
    assert main(["sweep", "nav2d", str(out), "--plan"]) == 0
    assert f"1 stored, {len(cells) - 1} to run" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["results", "store.json"]  # the plan wrote nothing
