"""The teleop page's server and the loop's pacer, without a run: the token, a fuzz list of malformed messages
(each refused with a one-line reason, the server still serving, nothing changed), the control rate held in wall
time, a pause while the page is away and the resume when it is back, and a fumbled correction left out."""

import json
import threading
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

from tubedagger.host.callable_expert import ExpertError
from tubedagger.host.rollout import StepView
from tubedagger.host.teleop.pacer import Pacer
from tubedagger.host.teleop.server import TeleopServer
from tubedagger.host.teleop.session import MAX_BODY, TeleopSession


def request(url, body=None, method=None, headers=None):
    """(status, body text) of one request; errors are answers too."""
    req = urllib.request.Request(url, data=body, method=method or ("POST" if body is not None else "GET"),
                                 headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=5) as reply:
            return reply.status, reply.read().decode()
    except urllib.error.HTTPError as error:
        return error.code, error.read().decode()


@pytest.fixture
def served():
    session = TeleopSession()
    session.set_action_size(2)
    with TeleopServer(session) as server:
        base = server.url.split("?")[0]
        yield session, server, base


FUZZ = [
    (b"", "not JSON"),
    (b"{", "not JSON"),
    (b"\xff\xfe", "not UTF-8"),
    (b"[1, 2]", "a JSON array"),
    (b'"axes"', "a JSON string"),
    (b"null", "a JSON null"),
    (b"42", "a JSON number"),
    (b'{"axes": [0.5]}', "action_size = 2"),
    (b'{"axes": [0.5, 0.5, 0.5]}', "action_size = 2"),
    (b'{"axes": "left"}', "axes ="),
    (b'{"axes": [1.5, 0]}', "axes[0] = 1.5"),
    (b'{"axes": [0, -7]}', "axes[1] = -7"),
    (b'{"axes": [NaN, 0]}', "axes[0] = NaN"),
    (b'{"axes": [Infinity, 0]}', "axes[0] = NaN"),
    (b'{"axes": [true, 0]}', "axes[0] = true"),
    (b'{"axes": [null, 0]}', "axes[0] = null"),
    (b'{"axes": [[0], 0]}', "axes[0] = [0]"),
    (b'{"take_over": 1}', "take_over = 1"),
    (b'{"leaving": false}', "leaving = false"),
    (b'{"take_over": "yes"}', "take_over = \"yes\""),
    (b'{"pause": null}', "pause = null"),
    (b'{"fumbled": false}', "fumbled = false"),
    (b'{"stop": 1}', "stop = 1"),
    (b'{"client": 5}', "client = 5"),
    (b'{"client": "' + b"x" * 65 + b'"}', "client ="),
    (b'{"speed": 3}', "unknown field 'speed'"),
    (b'{"axes": [0, 0], "__proto__": {}}', "unknown field '__proto__'"),
    (b"{" + b'"a": 0, ' * 600 + b'"b": 0}', f"at most {MAX_BODY}"),
]


def test_every_request_without_the_token_is_refused(served):
    session, server, base = served
    for url in (base, base + "?token=", base + "?token=wrong", base + "frame?after=0", base + "?tok=" + server.token):
        status, text = request(url)
        assert status == 403 and "token" in text, url
    assert request(base + "input?token=nope", b'{"stop": true}')[0] == 403
    assert not session.stop and session.received == 0 and not session.ever_seen()
    status, page = request(server.url)
    assert status == 200 and "tubedagger teleop" in page and "getGamepads" in page
    assert server.httpd.server_address[0] == "127.0.0.1" and len(server.token) >= 24


@pytest.mark.parametrize("body,reason", FUZZ, ids=[f"fuzz{i}" for i in range(len(FUZZ))])
def test_a_malformed_message_gets_a_one_line_reason_and_changes_nothing(served, body, reason):
    session, server, base = served
    good = base + "input?token=" + server.token
    assert request(good, b'{"axes": [0.25, -0.5], "take_over": true}')[0] == 204
    status, text = request(good, body)
    assert status == 400, text
    assert reason in text and text.count("\n") == 1, text
    np.testing.assert_array_equal(session.axes_now(), [0.25, -0.5])
    assert session.take_over and not session.stop and not session.paused
    assert request(good, b'{"axes": [0, 1]}')[0] == 204  # still serving, the next message counts
    np.testing.assert_array_equal(session.axes_now(), [0.0, 1.0])


def test_bad_routes_and_headers_are_refused_and_the_frame_is_a_long_poll(served):
    session, server, base = served
    token = "token=" + server.token
    assert request(base + "nowhere?" + token)[0] == 404
    assert request(base + "frame?after=soon&" + token)[0] == 400
    assert request(base + "other?" + token, b"{}")[0] == 404
    status, text = request(base + "input?" + token, b"{}", headers={"Content-Length": "-3"})
    assert status == 400
    started = time.monotonic()
    threading.Timer(0.2, lambda: session.publish({"status": "running", "score": float("inf")})).start()
    status, text = request(base + "frame?after=0&" + token)
    frame = json.loads(text)
    assert status == 200 and frame["seq"] == 1 and frame["score"] is None  # inf is not JSON: null
    assert 0.1 < time.monotonic() - started < 0.9


def view(t, expert_acts, kind="collect"):
    return StepView(kind=kind, episode=0, t=t, obs=np.zeros(2), action=np.zeros(1), expert_acts=expert_acts,
                    switched=False, score=0.5)


def test_the_pacer_holds_the_rate_pauses_while_the_page_is_away_and_resumes_when_it_is_back():
    session = TeleopSession()
    session.set_action_size(1)
    pacer = Pacer(session, rate=50.0, absent=0.15)
    frames = []
    session.hooks.append(frames.append)
    # The page is there for 0.3 s, away for 0.5 s, then back.
    here = threading.Event()
    here.set()

    def page():
        end = time.monotonic() + 1.6
        while time.monotonic() < end:
            if here.is_set():
                session.receive(b"{}")
            time.sleep(0.02)

    threading.Thread(target=page, daemon=True).start()
    threading.Timer(0.3, here.clear).start()
    threading.Timer(0.8, here.set).start()
    time.sleep(0.05)
    started = time.monotonic()
    for t in range(40):
        pacer.step(view(t, expert_acts=t >= 30))
    cost = pacer.end_episode()
    took = time.monotonic() - started
    assert took >= 39 / 50 + 0.15  # every step on the 50 Hz clock, and the pause (at least `absent` long)
    paused = [f for f in frames if f["status"] == "paused"]
    assert paused and "sent nothing" in paused[0]["reason"]
    assert frames[-1]["status"] == "running"
    # Ten expert steps of 20 ms each: its seconds, the pause left out.
    assert 0.18 < cost.seconds < 0.6 and pacer.person["actions"] == 10  # 0.2 s, more on a loaded machine
    # Evaluation steps are not paced.
    started = time.monotonic()
    for t in range(200):
        pacer.step(view(t, expert_acts=False, kind="eval"))
    pacer.end_episode()
    assert time.monotonic() - started < 0.5


def test_a_page_that_says_it_is_leaving_pauses_the_run_at_once_until_a_page_is_back():
    session = TeleopSession()
    session.set_action_size(1)
    pacer = Pacer(session, rate=1000.0, absent=60.0)  # long: only the page's word pauses it here
    frames = []
    session.hooks.append(frames.append)
    session.receive(b'{"axes": [0.5]}')
    pacer.step(view(0, True))
    session.receive(b'{"leaving": true}')  # the closing tab's beacon
    session.receive(b'{"axes": [0.5]}')  # its last tick, arriving after its word: still closed
    session.seen()  # its last poll
    threading.Timer(0.3, session.opened).start()  # the page reopened (GET /)
    started = time.monotonic()
    pacer.step(view(1, True))
    assert time.monotonic() - started >= 0.25 and not session.left
    paused = [f for f in frames if f["status"] == "paused"]
    assert len(paused) == 1 and "the page was closed" in paused[0]["reason"]
    assert frames[-1]["status"] == "running" and frames[-1]["t"] == 1


def test_fumbled_marks_the_last_correction_and_stop_ends_the_run_as_an_expert_error():
    session = TeleopSession()
    session.set_action_size(1)
    session.receive(b"{}")
    pacer = Pacer(session, rate=1000.0, absent=60.0)
    acts = [False, True, True, False, True, True, True, False, False]
    for t, a in enumerate(acts):
        if t == 8:
            session.receive(b'{"fumbled": true}')  # after the second correction
        pacer.step(view(t, a))
    cost = pacer.end_episode()
    np.testing.assert_array_equal(np.flatnonzero(cost.discarded), [4, 5, 6])
    assert pacer.person["left_out"] == 3
    acts = [True, True, False, True, True, True, False]  # pressed while the second correction runs: all of it
    for t, a in enumerate(acts):
        if t == 4:
            session.receive(b'{"fumbled": true}')
        pacer.step(view(t, a))
    np.testing.assert_array_equal(np.flatnonzero(pacer.end_episode().discarded), [3, 4, 5])
    session.receive(b'{"fumbled": true}')  # between episodes: marks nothing
    pacer.step(view(0, True))
    assert pacer.end_episode().discarded is None
    session.receive(b'{"stop": true}')
    with pytest.raises(ExpertError, match="stopped the run"):
        pacer.step(view(0, False))


def test_the_pages_script_parses():
    """The page's JavaScript is valid (node --check; skipped where node is absent). No browser runs it here."""
    import re
    import shutil
    import subprocess

    from tubedagger.host.teleop.server import page_html

    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed: the page's script is not checked (apt-get install nodejs)")
    script = re.search(r"<script>(.*?)</script>", page_html().decode(), flags=re.S).group(1)
    done = subprocess.run([node, "--check", "-"], input=script, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr


def test_the_scene_is_served_with_the_token_only(served):
    session, server, base = served
    assert request(f"{base}scene")[0] == 403
    assert request(f"{base}scene?token={server.token}") == (200, '{"scene": null}')  # an env without a picture
    from tubedagger.envs.nav2d_plot import picture

    session.scene = picture().scene_data()
    status, body = request(f"{base}scene?token={server.token}")
    scene = json.loads(body)["scene"]
    assert status == 200 and scene["bounds"] == [-5.0, -3.0, 5.0, 3.0] and scene["points"][0]["label"] == "start"


@pytest.mark.parametrize("scene,words", [
    ({"boxes": []}, "a dict with 'bounds'"),
    ({"bounds": [0, 0, 1]}, "scene bounds = [0, 0, 1]; allowed: 4 finite numbers"),
    ({"bounds": [0, 0, 1, 1], "boxes": [[0, 0, 1, float("nan")]]}, "scene boxes[0]"),
    ({"bounds": [0, 0, 1, 1], "circles": [{"x": 0, "y": 0}]}, "scene circles[0]"),
    ({"bounds": [0, 0, 1, 1], "lines": []}, "a dict with 'bounds'"),
])
def test_a_pictures_bad_scene_is_refused_naming_the_entry(scene, words):
    from tubedagger.envs.picture import EnvPicture

    with pytest.raises(ValueError) as caught:
        EnvPicture(obs_names=("x", "y"), background=lambda ax: None, scene=lambda: scene).scene_data()
    assert words in str(caught.value)


def test_an_image_is_served_once_one_is_drawn_and_with_the_token_only(served):
    session, server, base = served
    assert request(f"{base}image")[0] == 403
    status, body = request(f"{base}image?token={server.token}")
    assert status == 404 and "no image yet" in body
    assert session.set_image(b"\xff\xd8jpeg bytes") == 1
    with urllib.request.urlopen(f"{base}image?token={server.token}", timeout=5) as reply:
        assert reply.headers["Content-Type"] == "image/jpeg" and reply.read() == b"\xff\xd8jpeg bytes"
