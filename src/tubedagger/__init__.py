"""tubedagger: interactive imitation learning with stochastic reach-tubes (TubeDAgger)."""

__version__ = "0.1.0"


def quiet() -> None:
    """Silence the known-harmless messages of our dependencies, as the `tubedagger` command does.

    Call it first in a script: Brax's "not actively maintained" warning, MuJoCo's "Failed to import warp"
    lines (printed when `mujoco.mjx` is first imported) and MuJoCo's warnings about Brax's own model files
    go; every other warning stays. Nothing heavy is imported here.
    """
    from tubedagger.warning_filters import quiet_third_party

    quiet_third_party()
