"""The teleop page in a real browser: headless Chromium (the system's, through its chromedriver) driven by
Selenium. A scripted person opens the page with its token and drives nav2d with the arrow keys (and the key
strength digits), through a 2-iteration TubeDAgger run of `host-run nav2d --expert browser`. The test checks that
the page showed the gate's hand-overs ("YOU ACT" and back to "the novice acts" in a collection episode), that
closing the tab mid-episode pauses the run and reopening the page resumes the same episode at the next step, and
that the store and the dataset hold the person's actions and seconds.

Screenshots of the page go to the test's folder, and also to $TUBEDAGGER_TELEOP_SCREENSHOTS when it names a folder
(docs/ has the ones docs/teleop.md shows): one while the person acts, and one while the novice acts where such a
stretch lasts through a screenshot (its shape is only kept when the page showed one text throughout).
"""

import os
import queue
import shutil
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import nav2d_tube, small_config

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
if CHROMIUM is None or CHROMEDRIVER is None:
    pytest.skip("no system Chromium with its driver on PATH: apt-get install chromium chromium-driver (.ci/run "
                "installs them)", allow_module_level=True)
webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed: pip install -e \".[test]\"")

from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.action_chains import ActionChains  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402

from tubedagger.host.callable_expert import load_expert_callable  # noqa: E402
from tubedagger.host.experiment import HostRunSpec  # noqa: E402
from tubedagger.host.experts import shipped_expert  # noqa: E402
from tubedagger.host.spaces import make_gym_env  # noqa: E402
from tubedagger.host.teleop.config import TeleopConfig  # noqa: E402
from tubedagger.host.teleop.run import run_teleop  # noqa: E402

RATE, ABSENT, HORIZON = 20.0, 1.0, 60
KEYS = ((Keys.ARROW_LEFT, Keys.ARROW_RIGHT), (Keys.ARROW_DOWN, Keys.ARROW_UP))
"""The page's keys for -1 and +1 of nav2d's two axes."""
WATCH = """
window.whoLog = [];
const who = document.getElementById("who");
new MutationObserver(() => window.whoLog.push([who.textContent, frame.phase || null, frame.iteration, frame.t]))
    .observe(who, {childList: true, characterData: true, subtree: true});
"""
"""Installed in the page: every change of its 'who acts' element, with the frame it showed."""
READ = ("const log = window.whoLog || []; window.whoLog = []; "
        "return [frame, log, document.getElementById('who').textContent];")


def chromium():
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for argument in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                     "--window-size=1200,1000"):
        options.add_argument(argument)
    return webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=options)


class ScriptedPerson:
    """Drives the page with keys: the shipped nav2d expert's action at the state the page shows, as the arrow
    keys of each axis whose action exceeds 0.25 in size, at the key strength (digits 1-9, 0: 100%) nearest its
    largest entry."""

    def __init__(self, browser, expert):
        self.browser, self.expert, self.held, self.strength = browser, expert, set(), None

    def act(self, frame):
        want, strength = set(), self.strength
        if frame.get("status") == "running" and frame.get("phase") in ("demo", "collect") and frame.get("obs"):
            action = np.clip(self.expert(np.asarray(frame["obs"], np.float32)), -1.0, 1.0)
            want = {KEYS[i][int(a > 0)] for i, a in enumerate(action) if abs(a) > 0.25}
            strength = "0" if np.abs(action).max() > 0.95 else str(max(1, round(10 * np.abs(action).max())))
        chain = ActionChains(self.browser)
        for key in self.held - want:
            chain.key_up(key)
        for key in want - self.held:
            chain.key_down(key)
        if strength != self.strength:
            chain.send_keys(strength)
        if want != self.held or strength != self.strength:
            chain.perform()
        self.held, self.strength = want, strength

    def let_go(self):
        self.held, self.strength = set(), None


@pytest.fixture(scope="module")
def tube_file(tmp_path_factory):
    """A wide tube (the expert's actions noisier than the loop's): a person at the keys, a few ticks late, gets
    back into it, so the gate hands back."""
    return nav2d_tube(tmp_path_factory.mktemp("tube") / "nav2d-tube.npz", episodes=64, action_noise=0.5)


def test_a_scripted_person_in_chromium_drives_tubedagger_on_nav2d_and_a_closed_tab_resumes(tmp_path, tube_file):
    spec = HostRunSpec(env_id="nav2d", expert="browser", algorithms=("tube",), tube=str(tube_file),
                       loop=small_config(iterations=2, episode_length=HORIZON, solved_reward=150.0,
                                         obs_normalizer="demos"),
                       params={"tube": {"beta_minus": 0.8, "beta_plus": 1.0}})
    runs, failed = queue.Queue(), []

    def command():
        try:
            runs.put(run_teleop(spec, tmp_path / "run", TeleopConfig(teleop_rate=RATE, teleop_absent=ABSENT),
                                announce=lambda line: None, opened=runs.put))
        except BaseException as error:  # noqa: BLE001  (reported by the test's thread)
            failed.append(error)
            runs.put(None)

    thread = threading.Thread(target=command, daemon=True)
    thread.start()
    run = runs.get(timeout=120)
    assert run is not None, failed
    shots = [Path(tmp_path)] + ([Path(os.environ["TUBEDAGGER_TELEOP_SCREENSHOTS"])]
                                if os.environ.get("TUBEDAGGER_TELEOP_SCREENSHOTS") else [])
    browser = chromium()
    changes, frames, shot, reopened, paused = [], [], set(), None, None
    try:
        browser.get(run.server.url)
        browser.execute_script(WATCH)
        person = ScriptedPerson(browser, load_expert_callable(shipped_expert, make_gym_env("nav2d")))
        deadline = time.monotonic() + 240
        while thread.is_alive() and time.monotonic() < deadline:
            frame, log, who = browser.execute_script(READ)
            frames.append(frame)
            changes += log
            person.act(frame)
            collecting = frame.get("phase") == "collect" and frame.get("status") == "running"
            for name, text, after in (("teleop-you-act.png", "YOU ACT", 15), ("teleop-novice-acts.png",
                                                                               "the novice acts", 0)):
                if collecting and who == text and name not in shot and frame.get("t", 0) > after:
                    png = browser.get_screenshot_as_png()
                    _, log, now = browser.execute_script(READ)
                    changes += log
                    if now == text and all(entry[0] == text for entry in log):  # so throughout the screenshot
                        shot.add(name)
                        for folder in shots:
                            (folder / name).write_bytes(png)
            if reopened is None and collecting and frame.get("iteration") == 1 and frame.get("t", 0) >= 10:
                # Close the tab mid-episode: a new tab first (the session lives on), then the page's tab goes.
                page = browser.current_window_handle
                browser.switch_to.new_window("tab")
                browser.switch_to.window(page)
                browser.close()
                browser.switch_to.window(browser.window_handles[0])
                person.let_go()
                waited = time.monotonic()
                while run.session.frame.get("status") != "paused" and time.monotonic() - waited < 10:
                    time.sleep(0.05)
                paused = dict(run.session.frame)
                time.sleep(0.5)
                assert run.session.frame["seq"] == paused["seq"]  # the env waits: no step while the tab is gone
                browser.get(run.server.url)  # reopen the page
                browser.execute_script(WATCH)
                reopened = paused
            time.sleep(0.01)
        thread.join(timeout=30)
    finally:
        browser.quit()
    assert not failed, failed
    store = runs.get(timeout=5)
    # The page showed the gate's hand-overs: within a collection episode, "YOU ACT" and back to "the novice acts".
    shown = [(text, iteration, t) for text, phase, iteration, t in changes if phase == "collect"]
    assert any(a[0] == "YOU ACT" and b[0] == "the novice acts" and a[1] == b[1] and 0 < a[2] < b[2]
               for a, b in zip(shown, shown[1:])), shown
    # The person's take-overs last long enough for a screenshot; the novice's stretches may be too short for one.
    assert "teleop-you-act.png" in shot and all((tmp_path / name).stat().st_size > 10_000 for name in shot)
    # Closing the tab paused the run mid-episode; reopening it resumed the same episode at the next step.
    assert paused is not None and paused["status"] == "paused" and "the page was closed" in paused["reason"], paused
    last = max((f for f in frames if f.get("status") == "running" and f.get("phase") == "collect"
                and f.get("iteration") == 1 and f.get("seq", 0) < paused["seq"]), key=lambda f: f["seq"])
    after = [f for f in frames if f.get("seq", 0) > paused["seq"] and f.get("phase") == "collect"
             and f.get("status") == "running"]
    assert after and (after[0]["iteration"], after[0]["episode"]) == (last["iteration"], last["episode"])
    assert after[0]["t"] > last["t"]
    # The store and the dataset hold the person's actions and seconds.
    rows = store.read()
    assert len(rows) == 2 and set(rows["env"]) == {"nav2d"}
    first = rows.iloc[0]
    assert first["data/demo_queries"] > 0 and first["data/demo_seconds"] >= first["data/demo_queries"] / RATE * 0.9
    assert rows["collect/expert_actions"].sum() > 0 and rows["collect/expert_seconds"].sum() > 0
    (dataset,) = (tmp_path / "run" / "datasets").glob("*.npz")
    with np.load(dataset) as data:
        assert data["expert_acted"].sum() == first["data/demo_queries"] + rows["collect/labels"].sum()
