"""The loop's side of the teleop page: a `host.rollout.StepObserver` that paces, pauses and measures.

    pacer = Pacer(session, rate=20.0, absent=3.0)
    HostDriver(env, browser_expert(session), gate=..., observer=pacer)

At every step of a demonstration or a collection episode (the episodes a
person may have to act in) the pacer

* waits while the run is paused: by the person (the page's pause key), or
  because the page said it is closing (a closed tab: at once), or because
  it sent nothing for `absent` seconds (a dropped connection); the run
  resumes when a page is back; nothing is lost, the env simply waits;
* holds the control rate: the step starts at the next tick of a clock of
  period 1 / rate (after a pause the clock restarts);
* publishes the frame the page draws (the state, the executed action, who
  acts, the gate's score against its thresholds, the person's counts), and
  with `render` set (a MuJoCo env: `host.teleop.frames`) the env
  drawn at that step, in the loop's thread.

Evaluation episodes (the novice alone) are not paced: they run at full
speed, and the page shows them fast-forwarded (a frame every tick at most).

The person's seconds of attention: the wall time of the steps at which the
expert acted, from each step's tick to the next (take-over to hand-back),
paused time left out; a demonstration's every step. `end_episode` returns
an episode's seconds, and the steps of the corrections the person marked
fumbled (the page's key marks the last correction of the episode running:
the last run of consecutive expert steps, to its hand-back if it is still
running; its labels are left out of the dataset, collection episodes only).
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from tubedagger.host.callable_expert import ExpertError
from tubedagger.host.rollout import EpisodeCost, StepView
from tubedagger.host.teleop.session import TeleopSession


class Pacer:
    """The teleop page's `StepObserver` (see the module docstring)."""

    def __init__(self, session: TeleopSession, *, rate: float, absent: float,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep):
        self.session, self.period, self.absent = session, 1.0 / rate, absent
        self.rate = rate
        self._clock, self._sleep = clock, sleep
        self.info: dict = {"status": "starting", "rate": rate}
        self.person = {"actions": 0, "seconds": 0.0, "left_out": 0}
        """What the person did in this process: steps acted, seconds of attention, labels left out."""
        self._next: float | None = None
        self._open: float | None = None  # the tick of the last expert step whose interval is still open
        self._episode_seconds = 0.0
        self._acts: list[bool] = []
        self._discarded: list[int] = []
        self._kind = ""
        self._last_shown = -np.inf
        self._marking = False
        self.render: Callable[[], bytes] | None = None
        """() -> the env's current state as a JPEG, rendered at each published step (None: no images)."""
        self.note: str | None = None
        """One line for the page about its view (why there are no MuJoCo frames), or None."""

    # -- phases ---------------------------------------------------------------------------------------------

    def event(self, name: str, info: dict) -> None:
        status = {"run": "running", "cell": "starting", "demonstrations": "running", "training": "training",
                  "episodes": "running", "iteration": "training", "stored": "stored"}.get(name, name)
        self.info.update({k: v for k, v in info.items() if k != "metrics"}, status=status, event=name)
        if name == "run":
            self.session.set_action_size(len(info["action_low"]))
        if name == "iteration":
            m = info["metrics"]
            self.info["last"] = {k: m.get(k) for k in ("eval/reward", "collect/expert_actions", "collect/switches",
                                                       "collect/expert_seconds", "collect/labels")}
        if name == "demonstrations":
            self.info.update(phase="demo", iteration=None)
        self.session.publish(self.frame())

    # -- steps ----------------------------------------------------------------------------------------------

    def step(self, view: StepView) -> None:
        if view.t == 0:
            self._start_episode(view.kind)
        if view.kind == "eval":  # the novice alone: full speed, a frame per tick at most
            now = self._clock()
            if now - self._last_shown >= self.period:
                self._last_shown = now
                self.session.publish(self.frame(view, image=self._image()))
            return
        self._hold()
        now = self._clock()
        if self._next is not None and now < self._next:
            self._sleep(self._next - now)
            now = self._clock()
        self._next = max(self._next + self.period if self._next is not None else now, now)
        self._close(now)
        if self._marking and view.expert_acts:  # a correction marked fumbled while it runs: to its hand-back
            self._discarded.append(len(self._acts))
        self._marking = self._marking and view.expert_acts
        self._acts.append(view.expert_acts)
        if view.expert_acts:
            self._open = now
            self.person["actions"] += 1
        self._fumbles()
        self.session.publish(self.frame(view, image=self._image()))

    def end_episode(self) -> EpisodeCost:
        if self._open is not None:  # the last step: one period
            self._add(self.period)
            self._open = None
        self._fumbles()
        discarded = None
        if self._kind == "collect" and self._discarded:
            discarded = np.zeros(len(self._acts), bool)
            discarded[self._discarded] = True
            self.person["left_out"] += len(self._discarded)
        cost = EpisodeCost(seconds=self._episode_seconds, discarded=discarded)
        self._start_episode("")
        return cost

    # -- pieces ---------------------------------------------------------------------------------------------

    def _start_episode(self, kind: str) -> None:
        self._kind, self._acts, self._discarded, self._episode_seconds = kind, [], [], 0.0
        self._marking = False
        self._open = None
        if kind:
            self.session.take_fumbled()  # a key pressed between episodes marks nothing

    def _add(self, seconds: float) -> None:
        self._episode_seconds += seconds
        self.person["seconds"] += seconds

    def _close(self, now: float) -> None:
        if self._open is not None:
            self._add(now - self._open)
            self._open = None

    def _fumbles(self) -> None:
        """Mark the last correction (the last run of expert steps) for each 'fumbled' press."""
        if self.session.take_fumbled() and self._kind == "collect":
            end = len(self._acts)
            while end > 0 and not self._acts[end - 1]:
                end -= 1
            start = end
            while start > 0 and self._acts[start - 1]:
                start -= 1
            self._discarded = sorted(set(self._discarded) | set(range(start, end)))
            self._marking = end == len(self._acts) and end > 0  # still running: the rest of it too

    def _reason(self) -> str | None:
        if self.session.stop:
            raise ExpertError("the person stopped the run from the teleop page")
        if self.session.paused:
            return "paused: press P (or the button) to resume"
        if self.session.left:
            return "the page was closed: paused until it is open again"
        if self.session.absent_for() > self.absent:
            if not self.session.ever_seen():
                return "waiting for the page: open the URL printed by the command"
            return f"the page sent nothing for {self.absent:g} s (a closed tab?): paused until it is open again"
        return None

    def _hold(self) -> None:
        """Wait while the run is paused (by the person, or the page is away)."""
        reason = self._reason()
        if reason is None:
            return
        self._close(self._clock())
        shown = None
        while reason is not None:
            if reason != shown:
                self.info.update(status="paused", reason=reason)
                self.session.publish(self.frame())
                shown = reason
            self.session.wait(0.25)
            reason = self._reason()
        self.info.update(status="running", reason=None)
        self._next = None  # the clock restarts

    def _image(self) -> int | None:
        """Render the env now (`render`), as the session's latest image; its number, or None without images."""
        if self.render is None:
            return None
        return self.session.set_image(self.render())

    def frame(self, view: StepView | None = None, *, image: int | None = None) -> dict:
        frame = {**self.info, "person": dict(self.person), "take_over_toggle": self.session.take_over,
                 "paused": self.session.paused, "input": self.session.axes_now(), "view_note": self.note}
        if image is not None:
            frame["image"] = image
        if view is not None:
            frame.update(phase=view.kind, episode=view.episode, t=view.t, obs=view.obs, action=view.action,
                         expert_acts=view.expert_acts, switched=view.switched, score=view.score,
                         score_text=f"{view.score:.3g}")
        return frame
