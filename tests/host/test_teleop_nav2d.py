"""nav2d, a compiled env, stepped from the host with a person as the expert: a simulated person (reaction delay,
noise, take-over latency) completes a 2-iteration TubeDAgger run of `host-run nav2d --expert browser`; the page
is given nav2d's arena (GET /scene) and shows the gate's hand-overs; the store and the dataset hold the person's
actions and seconds. The tube is recorded from the shipped nav2d expert on the same host env (host-collect +
host-tube)."""

import json
import threading
import urllib.error
import urllib.request

import numpy as np
import pytest
from conftest import NAV2D_HORIZON as HORIZON
from conftest import nav2d_tube, small_config

from tubedagger.host.experiment import HostRunSpec
from tubedagger.host.teleop.config import TeleopConfig
from tubedagger.host.teleop.run import run_teleop

RATE = 100.0
PERSON = dict(teleop_rate=RATE, teleop_simulate="tubedagger.host.experts:shipped_expert", teleop_delay=0.05,
              teleop_latency=0.05, teleop_noise=0.05)


@pytest.fixture(scope="module")
def tube_file(tmp_path_factory):
    return nav2d_tube(tmp_path_factory.mktemp("tube") / "nav2d-tube.npz")


def nav2d_spec(tube_file, **loop):
    return HostRunSpec(env_id="nav2d", expert="browser", algorithms=("tube",), tube=str(tube_file),
                       loop=small_config(**{"iterations": 2, "episode_length": HORIZON, "solved_reward": 150.0,
                                            "obs_normalizer": "demos", **loop}))


def get(run, route):
    joint = "&" if "?" in route else "?"
    with urllib.request.urlopen(f"{run.server.url.split('?')[0]}{route}{joint}token={run.server.token}",
                                timeout=5) as r:
        return json.loads(r.read())


def test_a_simulated_person_completes_tubedagger_on_nav2d_and_the_store_holds_their_actions_and_seconds(
        tmp_path, tube_file):
    seen = {"frames": [], "scene": None}
    done = threading.Event()

    def opened(run):
        def poll():
            seq = 0
            while not done.is_set():
                try:
                    frame = get(run, f"frame?after={seq}")
                except (OSError, urllib.error.URLError):
                    return
                seq = frame["seq"]
                seen["frames"].append(frame)
                if seen["scene"] is None and frame.get("status") not in (None, "starting"):
                    seen["scene"] = get(run, "scene")["scene"]

        threading.Thread(target=poll, daemon=True).start()
        run.session.hooks.append(lambda frame: seen.setdefault("published", []).append(frame))

    store = run_teleop(nav2d_spec(tube_file), tmp_path / "run", TeleopConfig(**PERSON), announce=lambda line: None,
                       opened=opened)
    done.set()
    # The page was given nav2d's arena from its picture: the walls, the goal and the start.
    assert seen["scene"]["bounds"] == [-5.0, -3.0, 5.0, 3.0] and len(seen["scene"]["boxes"]) == 2
    assert [c["label"] for c in seen["scene"]["circles"]] == ["goal"]
    collect = [f for f in seen["published"] if f.get("phase") == "collect" and f.get("status") == "running"]
    assert any(f["expert_acts"] for f in collect) and any(not f["expert_acts"] for f in collect)
    assert any(f["switched"] for f in collect)  # the gate's hand-over, on screen
    assert all(len(f["obs"]) == 4 for f in collect)  # nav2d's state (x, y, vx, vy), drawn over the arena
    rows = store.read()
    assert len(rows) == 2 and set(rows["env"]) == {"nav2d"}
    acted = rows["collect/expert_actions"]
    assert acted.sum() > 0
    # The demonstration: the person drives every step, one 10 ms tick each (more on a loaded machine).
    first = rows.iloc[0]
    assert first["data/demo_seconds"] >= first["data/demo_queries"] / RATE * 0.9
    per_step = rows["collect/expert_seconds"][acted > 0] / acted[acted > 0]
    assert ((per_step > 0.8 / RATE) & (per_step < 0.2)).all(), per_step
    np.testing.assert_allclose(rows["run/expert_seconds"].iloc[-1],
                               first["data/demo_seconds"] + rows["collect/expert_seconds"].sum())
    # The dataset holds the person's actions: a row for each step they acted (the demonstration's and the
    # collections'), its label in the loop's [-1, 1] units.
    (dataset,) = (tmp_path / "run" / "datasets").glob("*.npz")
    with np.load(dataset) as data:
        theirs = data["expert_acted"]
        assert theirs.sum() == first["data/demo_queries"] + rows["collect/labels"].sum()
        assert np.abs(data["action"][theirs]).max() <= 1.0
