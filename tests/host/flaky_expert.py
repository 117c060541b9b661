"""An expert for the CLI tests, as `flaky_expert:expert`: the toy PD law, raising once at call FAIL_AT."""

from tubedagger.host.callable_expert import expert_factory
from tubedagger.host.toy import point_mass_expert

FAIL_AT = None
"""Raise at this call number (then reset to None); None: never."""
calls = 0


def expert(obs):
    global FAIL_AT, calls
    calls += 1
    if FAIL_AT is not None and calls >= FAIL_AT:
        FAIL_AT = None
        raise ConnectionError("the teleoperation link dropped")
    return point_mass_expert(obs)


@expert_factory
def broken_factory(env):
    """A factory whose set-up fails (e.g. a controller that cannot connect)."""
    raise OSError("no joystick found on /dev/input/js0")


def forgetful(obs):
    """An expert that forgets to return its action."""
    point_mass_expert(obs)
