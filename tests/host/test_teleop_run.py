"""A person at the teleop page as the expert, simulated (reaction delay, noise, take-over latency): a 2-iteration
TubeDAgger run on the toy point mass completes, the page (over HTTP, during the run) shows the gate's hand-overs,
a correction marked fumbled is left out of the dataset, a person who stops the run resumes it with the same
call, and the store holds the person's actions and seconds; `host-run --expert browser` runs HG-DAgger so."""

import json
import threading
import urllib.request

import gymnasium
import numpy as np
import pytest
from conftest import TOY_ID, small_config

from tubedagger.host.callable_expert import ExpertError
from tubedagger.host.collect import collect_recordings
from tubedagger.host.experiment import HOST_FOLDER, HostRunSpec
from tubedagger.host.teleop.config import TeleopConfig
from tubedagger.host.teleop.run import run_teleop
from tubedagger.host.toy import point_mass_expert
from tubedagger.tube.io import save_tube
from tubedagger.tube.recorded import RecordedTubeConfig, recorded_tube

RATE = 50.0
SIMULATED = dict(teleop_rate=RATE, teleop_simulate="tubedagger.host.toy:point_mass_expert", teleop_delay=0.1,
                 teleop_latency=0.1, teleop_noise=0.05)


@pytest.fixture(scope="module")
def tube_file(tmp_path_factory):
    rec = collect_recordings(gymnasium.make(TOY_ID), point_mass_expert, episodes=80, seed=1, action_noise=0.1)
    tube, meta = recorded_tube(rec, RecordedTubeConfig())
    path = tmp_path_factory.mktemp("tube") / "tube.npz"
    save_tube(tube, path, meta)
    return path


class Page:
    """A scripted page beside the simulated person: it long-polls /frame over HTTP during the run and keeps
    what it was shown; at the chosen frames it presses 'fumbled' or 'stop' (POST /input)."""

    def __init__(self, run, *, fumble_at=None, stop_at=None):
        self.base, self.token = run.server.url.split("?")[0], run.server.token
        self.frames, self.published, self.fumble_at, self.stop_at = [], [], fumble_at, stop_at
        self.done = threading.Event()
        run.session.hooks.append(self.on_frame)  # the presses, in step with the loop (deterministic)
        threading.Thread(target=self.poll, daemon=True).start()

    def post(self, message):
        request = urllib.request.Request(f"{self.base}input?token={self.token}", data=json.dumps(message).encode(),
                                         method="POST")
        with urllib.request.urlopen(request, timeout=5) as reply:
            assert reply.status == 204

    def on_frame(self, frame):
        self.published.append(frame)
        where = (frame.get("iteration"), frame.get("phase"), frame.get("t"))
        if self.fumble_at is not None and where == self.fumble_at:
            self.post({"fumbled": True})
        if self.stop_at is not None and where == self.stop_at:
            self.post({"stop": True})

    def poll(self):
        seq = 0
        while not self.done.is_set():
            try:
                with urllib.request.urlopen(f"{self.base}frame?after={seq}&token={self.token}", timeout=5) as reply:
                    frame = json.loads(reply.read())
            except OSError:
                return
            seq = frame["seq"]
            self.frames.append(frame)


def test_tubedagger_with_a_simulated_person_stops_resumes_and_records_the_persons_seconds(tmp_path, tube_file):
    spec = HostRunSpec(env_id=TOY_ID, expert="browser", algorithms=("tube",), tube=str(tube_file),
                       loop=small_config(iterations=2), params={"tube": {"beta_minus": 0.3, "beta_plus": 0.6}})
    pages = []

    def opened(run, **presses):
        pages.append(Page(run, **presses))

    # First try: the person presses 'fumbled' late in iteration 0's collection, and 'stop' in iteration 1's.
    with pytest.raises(ExpertError, match="stopped the run"):
        run_teleop(spec, tmp_path / "run", TeleopConfig(**SIMULATED), announce=lambda line: None,
                   opened=lambda run: opened(run, fumble_at=(0, "collect", 28), stop_at=(1, "collect", 5)))
    pages[-1].done.set()
    (progress,) = (tmp_path / "run" / HOST_FOLDER).glob("*.progress.npz")  # iteration 0 kept, to resume from
    polled, shown = pages[-1].frames, pages[-1].published
    assert any(f.get("phase") == "collect" for f in polled) and any(f.get("status") == "training" for f in polled)
    assert polled[-1]["status"] == "stopped" and "stopped the run" in polled[-1]["reason"]
    collect = [f for f in shown if f.get("phase") == "collect" and f.get("status") == "running"]
    assert any(f["expert_acts"] for f in collect) and any(not f["expert_acts"] for f in collect)
    assert any(f["switched"] for f in collect)  # a hand-over was on screen
    assert all(f["thresholds"] == pytest.approx({"take_over": 0.6, "hand_back": 0.3}) for f in collect)
    assert all(isinstance(f["score"], float) for f in collect)  # the tube ratio, for the gauge
    # The press after step 28 is read at step 29, the episode's last: the last run of expert steps up to it is
    # the fumbled correction.
    acts = [f["expert_acts"] for f in collect if f["iteration"] == 0]
    assert len(acts) == 30
    end = 30
    while end > 0 and not acts[end - 1]:
        end -= 1
    start = end
    while start > 0 and acts[start - 1]:
        start -= 1
    fumbled = end - start
    assert fumbled > 0
    # Second try, the same call: it resumes from the progress file and completes.
    store = run_teleop(spec, tmp_path / "run", TeleopConfig(**SIMULATED), announce=lambda line: None,
                       opened=opened)
    pages[-1].done.set()
    assert not progress.exists()
    rows = store.read()
    assert len(rows) == 2 and set(rows["algorithm"]) == {"tube"}
    first = rows.iloc[0]
    # The demonstration: 30 steps on the 50 Hz clock; the person's seconds are its whole length.
    assert first["data/demo_queries"] == 30 and 0.55 < first["data/demo_seconds"] < 3.0  # 0.6 s, more if loaded
    # The fumbled correction's labels are left out; the person's actions still count.
    assert first["collect/labels"] == first["collect/expert_actions"] - fumbled
    # Seconds of attention: one 20 ms tick per expert step (take-over to hand-back), longer where a step takes
    # longer than a tick (a loaded machine).
    per_step = rows["collect/expert_seconds"] / rows["collect/expert_actions"]
    assert ((per_step > 0.015) & (per_step < 0.2)).all(), per_step
    total = first["data/demo_seconds"] + rows["collect/expert_seconds"].sum()
    np.testing.assert_allclose(rows["run/expert_seconds"], total)


def test_host_run_expert_browser_runs_hg_dagger_with_a_simulated_person(tmp_path, capsys):
    from tubedagger.cli import main

    argv = ["host-run", TOY_ID, str(tmp_path / "hg"), "--expert", "browser", "--algorithms", "hg",
            "--iterations", "2", "--expert-episodes", "1", "--eval-episodes", "1", "--train-steps", "20",
            "--solved-reward", "29", "--hidden-sizes", "16", "--batch-size", "32", "--no-report", "--teleop-rate", str(RATE),
            "--teleop-simulate", "tubedagger.host.toy:point_mass_expert", "--teleop-delay", "0.1",
            "--teleop-latency", "0.1"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "teleop page: http://127.0.0.1:" in out and "?token=" in out and "expert s" in out

    from tubedagger.experiments import load_results

    rows = load_results(tmp_path / "hg")
    assert (rows["collect/expert_queries"] == rows["collect/steps"]).all()  # HG: the person watches every step
    assert rows["collect/expert_actions"].sum() > 0  # the person took over
    assert (rows["collect/labels"] == rows["collect/expert_actions"]).all()
    assert (rows["collect/expert_seconds"] <= rows["collect/expert_actions"] / RATE * 2 + 1e-9).all()
    assert rows["run/expert_seconds"].iloc[0] > 0


@pytest.mark.parametrize("argv,words", [
    (["--teleop-rate", "0"], "--teleop-rate 0.0; allowed: a finite number > 0"),
    (["--vector-envs", "2"], "--vector-envs 2 with --expert browser; allowed: 1"),
    (["--teleop-port", "70000"], "--teleop-port 70000; allowed: an int in [0, 65535]"),
])
def test_bad_teleop_options_are_refused_with_one_line(tmp_path, capsys, argv, words):
    from tubedagger.cli import main

    code = main(["host-run", TOY_ID, str(tmp_path / "x"), "--expert", "browser", "--algorithms", "hg", *argv])
    assert code == 2
    assert words in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
