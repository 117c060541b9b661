"""What the loop and the page share: the person's live input and the latest frame, behind one lock.

    session = TeleopSession()
    session.receive(b'{"axes": [0.5], "take_over": true}')    # a message from the page (ValueError if bad)
    session.axes_now()                                         # (action_size,) in [-1, 1]: held now
    session.publish({"status": "running", ...})                # the loop's latest frame; wakes the page's poll

The page sends its input continuously (keys and gamepad axes held now, the
HG take-over toggle); the loop never waits for it: the expert reads the
latest input at each control tick (`host.teleop.expert`). Every message is
checked (`BadMessage`: one line naming the field, its value and what is
allowed) and a refused message changes nothing.
"""

from __future__ import annotations

import json
import math
import threading
import time
from typing import Any, Callable

import numpy as np

MAX_BODY = 4096
"""The largest message the page may send, in bytes."""

FIELDS = {
    "axes": "a list of action_size numbers in [-1, 1]",
    "take_over": "true or false (HG-DAgger: the person acts)",
    "pause": "true or false",
    "fumbled": "true (leave the last correction out of the dataset)",
    "stop": "true (stop the run; rerun the command to resume)",
    "leaving": "true (the page is closing: the run pauses at once, until a page is back)",
    "client": "a string of at most 64 characters",
}
"""The fields a message may hold, and what each allows."""


class BadMessage(ValueError):
    """A message from the page that is refused (its one-line reason is the error's text)."""


def _flag(name: str, value: Any, *, only_true: bool = False) -> bool:
    if not isinstance(value, bool) or (only_true and value is not True):
        raise BadMessage(f"{name} = {json.dumps(value)[:40]}; allowed: {FIELDS[name]}")
    return value


def parse_message(raw: bytes, action_size: int | None) -> dict:
    """The checked message {field: value} of a body; BadMessage naming what is wrong.

    `axes` becomes a float64 (action_size,) array; before the run knows its action size (None) axes are
    refused.
    """
    if len(raw) > MAX_BODY:
        raise BadMessage(f"a body of {len(raw)} bytes; allowed: at most {MAX_BODY}")
    try:
        message = json.loads(raw.decode("utf-8"), parse_constant=lambda c: math.nan)
    except UnicodeDecodeError:
        raise BadMessage("the body is not UTF-8; allowed: a JSON object") from None
    except json.JSONDecodeError as error:
        raise BadMessage(f"the body is not JSON ({error.msg} at character {error.pos}); allowed: a JSON object") from None
    if not isinstance(message, dict):
        kind = {list: "array", str: "string", bool: "boolean", type(None): "null"}.get(type(message), "number")
        raise BadMessage(f"a JSON {kind}; allowed: a JSON object with fields {', '.join(FIELDS)}")
    unknown = sorted(set(message) - set(FIELDS))
    if unknown:
        raise BadMessage(f"unknown field {unknown[0]!r}; allowed: {', '.join(FIELDS)}")
    out: dict = {}
    for name in ("take_over", "pause"):
        if name in message:
            out[name] = _flag(name, message[name])
    for name in ("fumbled", "stop", "leaving"):
        if name in message:
            out[name] = _flag(name, message[name], only_true=True)
    if "client" in message and not (isinstance(message["client"], str) and len(message["client"]) <= 64):
        raise BadMessage(f"client = {json.dumps(message['client'])[:40]}; allowed: {FIELDS['client']}")
    if "axes" in message:
        out["axes"] = _axes(message["axes"], action_size)
    return out


def _axes(value: Any, action_size: int | None) -> np.ndarray:
    if action_size is None:
        raise BadMessage("axes before the run has started (its action size is not known yet); send them once a "
                         "frame says the run is running")
    if not isinstance(value, list) or len(value) != action_size:
        raise BadMessage(f"axes = {json.dumps(value)[:40]}; allowed: {FIELDS['axes']} (action_size = {action_size})")
    for i, x in enumerate(value):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or not -1.0 <= x <= 1.0:
            raise BadMessage(f"axes[{i}] = {json.dumps(x)[:40]}; allowed: a finite number in [-1, 1]")
    return np.asarray(value, np.float64)


def json_ready(value: Any) -> Any:
    """`value` with NaN and ±inf as None and numpy scalars and arrays as Python numbers and lists."""
    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [json_ready(v) for v in (value.tolist() if isinstance(value, np.ndarray) else value)]
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    return value


class TeleopSession:
    """The person's input and the loop's latest frame, shared between threads (see the module docstring)."""

    def __init__(self, *, clock: Callable[[], float] = time.monotonic):
        self._cond = threading.Condition()
        self._clock = clock
        self.action_size: int | None = None
        self._axes: np.ndarray | None = None
        self.take_over = False
        """HG-DAgger's toggle: the person acts (True) or lets the novice act."""
        self.paused = False
        """The person paused the run."""
        self.stop = False
        """The person asked to stop the run."""
        self._fumbled = 0
        self._last_seen: float | None = None
        self.left = False
        """The page said it is closing (`leaving`); only a page opened again (`opened`: GET /) clears it, as a
        closing page's last requests may still arrive after its word."""
        self.received = 0
        self.refused = 0
        self.delivered = 0
        """The seq of the latest frame sent to the page."""
        self._frame: dict = {"seq": 0, "status": "starting"}
        self.image: bytes | None = None
        """The latest frame of the env drawn by MuJoCo (JPEG, `host.teleop.frames`); None: none drawn."""
        self.image_seq = 0
        """How many images were set: the frame's `image` field, which the page asks GET /image for."""
        self.scene: dict | None = None
        """The env's scene from above (`envs.picture.EnvPicture.scene_data`), drawn by the page; None: none."""
        self.hooks: list[Callable[[dict], None]] = []
        """Called with every published frame, in the loop's thread (a simulated person posts its input here)."""

    # -- the page's side ------------------------------------------------------------------------------------

    def receive(self, raw: bytes) -> dict:
        """Apply one message from the page (see `FIELDS`); returns it checked. BadMessage: nothing changes."""
        with self._cond:
            try:
                message = parse_message(raw, self.action_size)
            except BadMessage:
                self.refused += 1
                raise
            self.received += 1
            self._last_seen = self._clock()
            self.left = self.left or bool(message.get("leaving"))
            if "axes" in message:
                self._axes = message["axes"]
            if "take_over" in message:
                self.take_over = message["take_over"]
            if "pause" in message:
                self.paused = message["pause"]
            self._fumbled += bool(message.get("fumbled"))
            self.stop = self.stop or bool(message.get("stop"))
            self._cond.notify_all()
            return message

    def seen(self) -> None:
        """The page is there (it asked for a frame)."""
        with self._cond:
            self._last_seen = self._clock()
            self._cond.notify_all()

    def opened(self) -> None:
        """A page was loaded (GET /): it is there, whatever a closed one said before."""
        with self._cond:
            self._last_seen, self.left = self._clock(), False
            self._cond.notify_all()

    def frame_after(self, seq: int, timeout: float) -> dict:
        """The latest frame once its number exceeds `seq`, or after `timeout` seconds whatever it is."""
        with self._cond:
            self._cond.wait_for(lambda: self._frame["seq"] > seq, timeout=timeout)
            self.delivered = max(self.delivered, self._frame["seq"])
            self._cond.notify_all()
            return self._frame

    def wait_delivered(self, timeout: float) -> bool:
        """Wait until the page has been sent the latest frame (its last word: done, stopped); False after
        `timeout` seconds."""
        with self._cond:
            return self._cond.wait_for(lambda: self.delivered >= self._frame["seq"], timeout=timeout)

    # -- the loop's side ------------------------------------------------------------------------------------

    def set_action_size(self, size: int) -> None:
        with self._cond:
            self.action_size = int(size)

    def axes_now(self) -> np.ndarray:
        """(action_size,) the input held now, in [-1, 1] units; zeros before any."""
        with self._cond:
            return np.zeros(self.action_size or 0) if self._axes is None else self._axes.copy()

    def absent_for(self) -> float:
        """Seconds since the page's last message or poll (inf before the first)."""
        with self._cond:
            return math.inf if self._last_seen is None else self._clock() - self._last_seen

    def ever_seen(self) -> bool:
        with self._cond:
            return self._last_seen is not None

    def take_fumbled(self) -> int:
        """How many times 'fumbled' was pressed since the last call."""
        with self._cond:
            count, self._fumbled = self._fumbled, 0
            return count

    def wait(self, timeout: float) -> None:
        """Sleep until a message arrives or `timeout` seconds pass."""
        with self._cond:
            self._cond.wait(timeout=timeout)

    def set_image(self, jpeg: bytes) -> int:
        """Make `jpeg` the latest image; returns its number."""
        with self._cond:
            self.image, self.image_seq = jpeg, self.image_seq + 1
            return self.image_seq

    def publish(self, frame: dict) -> dict:
        """Make `frame` the latest (numbered, JSON-ready), wake the page's poll, then call the hooks."""
        with self._cond:
            frame = json_ready({**frame, "seq": self._frame["seq"] + 1})
            self._frame = frame
            self._cond.notify_all()
        for hook in list(self.hooks):
            hook(frame)
        return frame

    @property
    def frame(self) -> dict:
        with self._cond:
            return self._frame
