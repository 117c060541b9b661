"""The expert callable of a person at the teleop page: the latest input, read at each control tick.

    expert = load_expert_callable(browser_expert(session), env)    # a factory: it learns the action box
    expert(obs)   # -> Intervention(action in env units, take_over): never waits for the person

The page sends the axes it holds now in [-1, 1] units (`session.axes_now`);
the expert scales them to the env's action box. Its take-over flag is the
page's HG-DAgger toggle (other gates ignore it: their gate decides).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from tubedagger.host.callable_expert import Intervention, expert_factory
from tubedagger.host.spaces import ActionBox, env_sizes
from tubedagger.host.teleop.session import TeleopSession


class BrowserExpert:
    """obs (obs_size,) -> Intervention(the page's axes in env units (action_size,), the page's toggle)."""

    def __init__(self, session: TeleopSession, box: ActionBox):
        self.session, self.box = session, box

    def __call__(self, obs: np.ndarray) -> Intervention:
        axes = np.clip(self.session.axes_now(), -1.0, 1.0)
        return Intervention(self.box.from_unit(axes), bool(self.session.take_over))


def browser_expert(session: TeleopSession, *, attach: Callable[[object, ActionBox], None] | None = None):
    """An `expert_factory` of the person at the page: factory(env) -> `BrowserExpert`.

    `attach(env, box)`, if given, runs once with the env (a simulated person builds its policy there).
    """

    @expert_factory
    def make(env) -> BrowserExpert:
        _, box = env_sizes(env)
        session.set_action_size(box.size)
        if attach is not None:
            attach(env, box)
        return BrowserExpert(session, box)

    return make
