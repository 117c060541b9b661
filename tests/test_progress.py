"""Progress displays off a terminal (capsys is none): plain lines, no source-file suffix, bars that end true."""

import re

import pytest

from tubedagger import progress

STAMP = re.compile(r"^\[\d\d:\d\d:\d\d\] ")


@pytest.fixture
def every_report(monkeypatch):
    monkeypatch.setattr(progress, "PLAIN_EVERY_S", 0.0)


def _lines(capsys):
    return capsys.readouterr().out.splitlines()


def test_a_tube_build_prints_plain_progress_lines(capsys, every_report):
    # The order-statistic bound's value is a confidence, not a share of trajectories: the lines say so.
    measure = "confidence of the claim P >= 0.8"
    with progress.tube_progress("tube nav2d", 16384, 0.999, measure) as report:
        report(512, {"coverage": 0.5, "worst_step": 3, "batches": 1, "measure": measure})
        report(1024, {"coverage": 0.9995, "worst_step": 7, "batches": 2, "measure": measure})
    lines = _lines(capsys)
    assert all(STAMP.match(line) for line in lines), lines
    assert [STAMP.sub("", line) for line in lines] == [
        "tube nav2d: compiling (at most 16384 samples, confidence of the claim P >= 0.8: needed 0.9990)",
        "tube nav2d: 512 samples, confidence of the claim P >= 0.8: 0.5000 (needed 0.9990) at step 3",
        "tube nav2d: 1024 samples, confidence of the claim P >= 0.8: 0.9995 (needed 0.9990) at step 7",
        "tube nav2d: done, 1024 samples, confidence of the claim P >= 0.8: 0.9995 (needed 0.9990)",
    ]
    assert not any("progress.py" in line for line in lines)


def test_plain_lines_are_throttled_but_the_end_is_always_said(capsys, monkeypatch):
    monkeypatch.setattr(progress, "PLAIN_EVERY_S", 3600.0)
    with progress.tube_progress("tube x", 4096, 0.9, "Lipschitz coverage") as report:
        for samples in range(512, 4097, 512):
            report(samples, {"coverage": samples / 4096, "worst_step": 0, "batches": 1})
    lines = [STAMP.sub("", line) for line in _lines(capsys)]
    assert lines == ["tube x: compiling (at most 4096 samples, Lipschitz coverage: needed 0.9000)",
                     "tube x: done, 4096 samples, Lipschitz coverage: 1.0000 (needed 0.9000)"]


def test_training_progress_prints_plain_lines(capsys, every_report):
    with progress.training_progress("PPO [nav2d]", 100) as report:
        report(50, {"eval/episode_reward": 12.34})
        report(100, {"eval/episode_reward": float("nan")})
    lines = [STAMP.sub("", line) for line in _lines(capsys)]
    assert lines == ["PPO [nav2d]: compiling", "PPO [nav2d]: 50/100 steps, eval reward 12.3",
                     "PPO [nav2d]: 100/100 steps, eval reward -"]


def test_a_sweep_shows_nothing_before_its_first_event(capsys, every_report):
    with pytest.raises(ValueError, match="refused"):
        with progress.sweep_progress("sweep ant"):
            raise ValueError("refused while validating")
    assert capsys.readouterr().out == ""
    with progress.sweep_progress("sweep nav2d [s]") as report:
        report("tube", {"variant": "obs", "samples": 512, "coverage": 0.5, "worst_step": 2,
                        "measure": "confidence of the claim P >= 0.8"})
        report("tube done", {"variant": "obs", "samples": 1024})
        compiling = {"label": "tube-obs", "index": 1, "count": 3, "cells": 2, "total": 2, "estimate": None}
        report("compile", {**compiling, "elapsed": None})
        report("compile", {**compiling, "elapsed": None})  # still queued: no second line in a log
        report("compile", {**compiling, "elapsed": 12.0, "estimate": 40.0})
        report("group", {"label": "tube-obs", "cells": 2, "total": 2, "compile_seconds": 30.4})
        report("iteration", {"label": "tube-obs", "done": 1, "total": 2})
        report("iteration", {"label": "tube-obs", "done": 2, "total": 2})
    lines = [STAMP.sub("", line) for line in _lines(capsys)]
    assert lines == ["sweep nav2d [s]: started", "tube (obs): 512 samples, confidence of the claim P >= 0.8: 0.500 at step 2",
                     "tube (obs): done, 1024 samples",
                     "tube-obs: 2 runs, compiling program 1 of 3: waiting for a compile thread",
                     "tube-obs: compiling program 1 of 3: 12 s (about 40 s)",
                     "tube-obs: 2 runs in one vmapped batch, compiled in 30 s, running", "tube-obs: 1/2 iterations",
                     "tube-obs: done"]
