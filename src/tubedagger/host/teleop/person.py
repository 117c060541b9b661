"""A simulated person at the teleop page: reaction delay, action noise and take-over latency, no browser.

    person = SimulatedPerson(policy, rate=20.0, delay=0.25, noise=0.1, latency=0.3)
    person.attach(session)        # it reads every frame the page would draw and posts what a page would send

It drives the same session as the page does (`TeleopSession.receive`, the
messages the page sends, checked the same way), from the frames the loop
publishes (`Pacer`), in the loop's own thread: so a run with it is what a run
with a person at the page is, with a person whose reflexes are known, and
gates can be compared in that person's seconds.

Its behaviour, per frame of a demonstration or a collection episode, in
ticks of the control rate (delay and latency rounded to whole ticks):

* it sees the state `delay` seconds late (the frame of `round(delay * rate)`
  ticks ago);
* it is needed when the frame says the expert acts (a demonstration, or a
  take-over by the gate); it puts its hands on `latency` seconds after it
  was first needed (until then its axes are 0) and takes them off at once
  when it is no longer needed;
* its axes are its policy's action at the state it sees, in [-1, 1] units,
  plus N(0, noise²) per axis, clipped to [-1, 1];
* under HG-DAgger (the frame's algorithm "hg") it decides itself: it wants
  control when its own action (at the state it sees) is farther than
  `take_over_above` from the novice's executed action, and gives it back
  once its own action is smaller than `hand_back_below` (the state has
  settled: a regulator's action vanishes at its goal; while it acts, the
  executed action is its own, so the gap to the novice is not on screen);
  its toggle follows its wish `latency` seconds later.
"""

from __future__ import annotations

import collections
import json
from typing import Callable

import numpy as np

from tubedagger.host.teleop.session import TeleopSession


class SimulatedPerson:
    """See the module docstring. `policy` maps obs (obs_size,) -> action (action_size,) in env units."""

    def __init__(self, policy: Callable[[np.ndarray], np.ndarray], *, rate: float, delay: float = 0.25,
                 noise: float = 0.1, latency: float = 0.3, take_over_above: float = 0.5,
                 hand_back_below: float = 0.1, seed: int = 0):
        for name, value in (("delay", delay), ("noise", noise), ("latency", latency)):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"simulated person {name} = {value!r}; allowed: a finite number >= 0")
        self.policy = policy
        self.delay_ticks, self.latency_ticks = round(delay * rate), round(latency * rate)
        self.noise, self.take_over_above, self.hand_back_below = noise, take_over_above, hand_back_below
        self._rng = np.random.default_rng(seed)
        self._seen: collections.deque = collections.deque(maxlen=self.delay_ticks + 1)
        self._needed_for = 0  # ticks the person has been needed (hands on once >= latency)
        self._wish_for, self._toggle = 0, False
        self.session: TeleopSession | None = None
        self.sent = 0

    def attach(self, session: TeleopSession) -> "SimulatedPerson":
        self.session = session
        session.hooks.append(self.on_frame)
        return self

    def on_frame(self, frame: dict) -> None:
        """Post this tick's message for `frame` (a heartbeat only outside demonstrations and collections)."""
        message: dict = {"client": "simulated person"}
        if frame.get("t") == 0 and frame.get("status") == "running":
            self._seen.clear()
        if frame.get("status") == "running" and frame.get("phase") in ("demo", "collect") and "obs" in frame:
            message.update(self._act(frame))
        self.sent += 1
        self.session.receive(json.dumps(message).encode())

    def _act(self, frame: dict) -> dict:
        low, high = np.asarray(frame["action_low"], float), np.asarray(frame["action_high"], float)
        to_unit = lambda a: (np.asarray(a, np.float64) - (low + high) / 2) / ((high - low) / 2)  # noqa: E731
        self._seen.append(np.asarray(frame["obs"], np.float64))
        own = to_unit(self.policy(self._seen[0]))  # at the state of delay_ticks ago (or the episode's first)
        demo = frame.get("phase") == "demo"
        message = {}
        if frame.get("algorithm") == "hg" and not demo:
            if self._toggle:  # in control: the executed action is its own; it lets go once the state settled
                wish = float(np.linalg.norm(own)) >= self.hand_back_below
            else:  # watching the novice
                wish = float(np.linalg.norm(own - to_unit(frame["action"]))) > self.take_over_above
            self._wish_for = self._wish_for + 1 if wish != self._toggle else 0
            if self._wish_for > self.latency_ticks:
                self._toggle, self._wish_for = wish, 0
            message["take_over"] = self._toggle
            needed = self._toggle
        else:
            needed = bool(frame.get("expert_acts"))
        self._needed_for = self._needed_for + 1 if needed else 0
        hands_on = needed and (demo or self._needed_for > self.latency_ticks)
        axes = own + self.noise * self._rng.standard_normal(own.shape) if hands_on else np.zeros_like(own)
        message["axes"] = np.clip(axes, -1.0, 1.0).tolist()
        return message
