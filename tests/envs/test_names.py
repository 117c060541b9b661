"""Tube figures name their axes physically (`envs.names`): the observation's entries, the MuJoCo joints."""

from tubedagger.envs.names import coordinate_names


def test_the_pendulum_observation_and_state_are_named():
    assert coordinate_names("inverted_pendulum", "obs", 2) == ["cart position", "pole angle"]
    # The physical state (q, qd) is named from the MuJoCo model: its joints, then their velocities.
    assert coordinate_names("inverted_pendulum", "state", 4) == ["slider", "hinge", "slider'", "hinge'"]
    assert coordinate_names("inverted_pendulum", "obs+action", 5)[-1] == "action 0"


def test_a_free_joint_is_numbered_and_nav2d_is_named_by_its_picture():
    names = coordinate_names("ant", "state", 29)
    assert names[:8] == [f"root q{k}" for k in range(7)] + ["hip_1"] and names[15] == "root' 0"
    assert coordinate_names("nav2d", "obs", 4) == ["x [m]", "y [m]", "vx [m/s]", "vy [m/s]"]


def test_what_an_env_does_not_name_stays_unnamed():
    assert coordinate_names("ant", "obs", 27) is None  # the figure falls back to "dim k"
    assert coordinate_names("nav2d", "state", 4) is None  # no MuJoCo model
    assert coordinate_names("no-such-env", "obs", 2) is None
