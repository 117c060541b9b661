"""Gymnasium spaces and expert callables: scaling, loading 'module:callable', and every bad input named."""

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces

from tubedagger.host.callable_expert import ExpertError, ask, checked_action, expert_factory, load_expert_callable
from tubedagger.host.spaces import ActionBox, env_sizes, make_gym_env
from tubedagger.host.user_code import resolve_callable


def test_action_box_maps_the_bounds_to_the_unit_box_and_back():
    box = ActionBox(low=np.array([-3.0, 0.0]), high=np.array([3.0, 10.0]))
    np.testing.assert_allclose(box.to_unit(np.array([[-3.0, 0.0], [3.0, 10.0], [0.0, 5.0]])),
                               [[-1, -1], [1, 1], [0, 0]], atol=1e-7)
    a = np.array([1.2, 7.5])
    np.testing.assert_allclose(box.from_unit(box.to_unit(a)), a, rtol=1e-6)
    np.testing.assert_allclose(box.from_unit(np.array([2.0, -5.0])), [3.0, 0.0])  # clipped to the bounds


def test_an_unknown_env_id_is_named():
    with pytest.raises(ValueError, match="NoSuchEnv-v9"):
        make_gym_env("NoSuchEnv-v9")


class _Discrete(gymnasium.Env):
    observation_space = spaces.Box(-1, 1, (3,))
    action_space = spaces.Discrete(4)


class _Image(gymnasium.Env):
    observation_space = spaces.Box(0, 1, (8, 8))
    action_space = spaces.Box(-1, 1, (2,))


class _Unbounded(gymnasium.Env):
    observation_space = spaces.Box(-1, 1, (3,))
    action_space = spaces.Box(-np.inf, np.inf, (2,))


@pytest.mark.parametrize("env, words", [(_Discrete(), "discrete: not supported"), (_Image(), "1-d"),
                                        (_Unbounded(), "finite bounds")])
def test_unsupported_spaces_are_refused_with_the_reason(env, words):
    with pytest.raises(ValueError, match=words):
        env_sizes(env)


@pytest.mark.parametrize("spec, words", [
    ("no_colon_here", "allowed: 'module:callable'"),
    ("tubedagger.no_such_module:f", "does not import"),
    ("tubedagger.host.toy:no_such_expert", "has no attribute 'no_such_expert'"),
    ("tubedagger.host.toy:HORIZON", "not a callable"),
])
def test_a_module_callable_that_does_not_resolve_is_named(spec, words):
    with pytest.raises(ValueError, match=words):
        resolve_callable(spec)


def test_a_module_callable_resolves_and_factories_get_the_env(toy_env):
    expert = load_expert_callable("tubedagger.host.toy:point_mass_expert", toy_env)
    assert expert(np.array([0.5, 0.0])).shape == (1,)
    seen = []

    @expert_factory
    def factory(env):
        seen.append(env)
        return lambda obs: np.zeros(1)

    made = load_expert_callable(factory, toy_env)
    assert seen == [toy_env] and made(np.zeros(2)).tolist() == [0.0]


BOX = ActionBox(low=np.array([-2.0]), high=np.array([2.0]))


@pytest.mark.parametrize("answer, words", [
    (np.zeros(3), r"shape \(3,\).*shape \(1,\)"),
    (np.array([2.5]), r"action\[0\] = 2.5.*outside the env's action bounds \[-2, 2\]"),
    (np.array([np.nan]), "non-finite"),
    ("left", "not a numeric array"),
])
def test_an_answer_that_does_not_fit_the_action_space_is_named(answer, words):
    with pytest.raises(ValueError, match=words):
        checked_action(answer, BOX, where="at step 3")


def test_an_answer_of_shape_one_by_a_is_accepted_and_round_off_is_clipped():
    assert checked_action(np.array([[1.0]]), BOX, where="").shape == (1,)
    assert checked_action(np.array([2.0 + 1e-7]), BOX, where="").tolist() == [2.0]


def test_an_expert_that_raises_becomes_an_expert_error_naming_the_step():
    def broken(obs):
        raise KeyError("joystick unplugged")

    with pytest.raises(ExpertError, match="at episode 2, step 7: KeyError: 'joystick unplugged'"):
        ask(broken, np.zeros(2), BOX, where="at episode 2, step 7")
    with pytest.raises(ExpertError, match="outside the env's action bounds"):
        ask(lambda obs: np.array([9.0]), np.zeros(2), BOX, where="at episode 0, step 0")
