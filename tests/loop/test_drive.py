"""The host-driven batch (`loop.drive`) computes what the one-program run computes.

Counts and flags agree exactly; floats to float32 rounding (rtol 1e-5, as
the golden metrics): XLA compiles the iteration as its own program, not as
a scan body inside the whole run, and may pick other instruction orders
for it (on nav2d the two differ by at most a few ulp).
"""

import dataclasses

import jax
import numpy as np

from tubedagger.loop import LoopConfig, RunParams, TubeGate, make_program, make_run, stack
from tubedagger.loop.drive import compile_batch, demonstrate_batch

# 6 iterations with a stop rule of 1: runs stop at different iterations, so the batch mixes active and
# masked runs, and its last iterations are skipped on the host once every run has stopped.
CONFIG = LoopConfig(iterations=6, episode_length=60, eval_episodes=2, expert_episodes=1, train_steps=30,
                    batch_size=32, collect_episodes=2, stop_after_solved=1, solved_reward=-1e9)


def _both(env, expert, gate, params, config, keys, keep_novice=None):
    whole = jax.device_get(jax.jit(jax.vmap(make_run(env, expert, gate=gate, config=config,
                                                     keep_novice=keep_novice)))(keys, params))
    calls = []
    batch = compile_batch(make_program(env, expert, gate=gate, config=config, keep_novice=keep_novice), keys, params)
    driven = batch.run(keys, params, progress_fn=lambda i, out: calls.append((i, out)))
    return whole, driven, calls, batch


def _assert_same(whole, driven):
    """The metrics, the kept novice and the final dataset, leaf by leaf. A step's reward in the dataset is a
    difference of nearby distances on nav2d (~1e-2 from terms ~1): it agrees to their rounding (atol 1e-5)."""
    flat_whole, _ = jax.tree_util.tree_flatten_with_path(whole)
    flat_driven, tree_driven = jax.tree_util.tree_flatten(driven)
    assert jax.tree_util.tree_structure(whole) == tree_driven
    for (path, a), b in zip(flat_whole, flat_driven):
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == b.dtype and a.shape == b.shape
        if np.issubdtype(a.dtype, np.floating):
            atol = 1e-5 if jax.tree_util.keystr(path) == "['dataset'].reward" else 1e-6
            np.testing.assert_allclose(b, a, rtol=1e-5, atol=atol, err_msg=jax.tree_util.keystr(path))
        else:
            np.testing.assert_array_equal(b, a, err_msg=jax.tree_util.keystr(path))


def test_driven_batch_computes_the_one_program_run(nav2d, nav2d_expert, nav2d_tube):
    """With the best novice kept (the carry with the most in it) and runs that all stop after iteration 0."""
    gate = TubeGate(tube=nav2d_tube)
    params = stack([RunParams(gate=gate.params(beta_minus=b, beta_plus=b + 0.3)) for b in (0.2, 0.5)])
    keys = jax.numpy.stack([jax.random.PRNGKey(s) for s in (0, 1)])
    whole, driven, calls, batch = _both(nav2d, nav2d_expert, gate, params, CONFIG, keys, "best")
    _assert_same(whole, driven)
    assert [i for i, _ in calls] == list(range(CONFIG.iterations))
    assert set(batch.seconds) == {"demonstrate", "start", "iterate", "finish"}
    # A solved reward of -1e9: every run solves at once and stops after its first iteration.
    active = np.asarray(driven["iteration/active"])
    assert active[:, 0].all() and not active[:, 1:].any()
    np.testing.assert_array_equal(calls[3][1]["eval/reward"], driven["eval/reward"][:, 3])


def test_driven_batch_with_runs_that_stop_at_different_iterations(nav2d, nav2d_expert, nav2d_tube):
    """No demonstrations: a run whose expert takes over learns and stops; one whose expert never takes over
    (β+ far above any ratio) collects no labels, never solves, and runs on beside it."""
    gate = TubeGate(tube=nav2d_tube)
    # 50: reached from iteration 1 by the first run (eval reward ~60), never by the second (<= 27).
    config = dataclasses.replace(CONFIG, solved_reward=50.0, expert_episodes=0)
    params = stack([RunParams(gate=gate.params(beta_minus=0.2, beta_plus=0.5)),
                    RunParams(gate=gate.params(beta_minus=1e5, beta_plus=1e6))])
    keys = jax.numpy.stack([jax.random.PRNGKey(s) for s in (0, 1)])
    whole, driven, _, _ = _both(nav2d, nav2d_expert, gate, params, config, keys)
    _assert_same(whole, driven)
    used = np.asarray(driven["run/iterations_used"])
    assert used[0] < CONFIG.iterations == used[1], used  # the batch mixes active and stopped runs


def test_stored_programs_of_two_groups_with_one_signature_stay_apart(nav2d, nav2d_expert, nav2d_tube, tmp_path):
    """Two tube gates whose programs take the same input shapes, one store: each group runs its own programs.

    A tube is closed over, not an input: a program stored under a key that does not name its group would run
    the other group's tube (every start, iterate and finish program is stored under its group's key), and the
    two groups would then count the same expert actions. (That a stored program computes what the same
    program unstored computes is `test_programs_export`'s.)
    """
    config = dataclasses.replace(CONFIG, iterations=2, stop_after_solved=None)
    wide = dataclasses.replace(nav2d_tube, radius=nav2d_tube.radius * 50.0)
    keys = jax.random.split(jax.random.PRNGKey(5), 2)
    results = {}
    for name, tube in (("narrow", nav2d_tube), ("wide", wide)):
        gate = TubeGate(tube=tube)
        params = stack([RunParams(gate=gate.params())] * 2)
        program = make_program(nav2d, nav2d_expert, gate=gate, config=config)
        results[name] = compile_batch(program, keys, params, store=tmp_path, key=f"group-{name}").run(keys, params)
    assert sorted(p.name.split("-")[1] for p in tmp_path.iterdir()) == ["narrow"] * 4 + ["wide"] * 4
    # The wide tube (50 times the radius) never takes over; the narrow one does.
    acted = {name: int(np.sum(result["collect/expert_actions"])) for name, result in results.items()}
    assert acted["wide"] < acted["narrow"], acted


def test_demonstrations_shared_by_two_gates_give_each_batch_its_own_numbers(nav2d, nav2d_expert, nav2d_tube):
    """The demonstrations involve no gate: one `demonstrate_batch` (of the tube gate's program) seeds the
    distance oracle's batch too, bit for bit what that batch computes with its own; compiling the batch then
    compiles no demonstrations."""
    from tubedagger.loop import get_algorithm

    keys = jax.numpy.stack([jax.random.PRNGKey(s) for s in (3, 4)])
    tube_program = make_program(nav2d, nav2d_expert, gate=TubeGate(tube=nav2d_tube), config=CONFIG)
    shared = demonstrate_batch(tube_program, keys)
    assert np.asarray(shared[0]).shape == (2, CONFIG.expert_episodes, CONFIG.episode_length, nav2d.observation_size)
    entry = get_algorithm("distance")
    gate = entry.make_gate(None)
    program = make_program(nav2d, nav2d_expert, gate=gate, config=CONFIG)
    assert program.demonstrations_id == tube_program.demonstrations_id
    params = stack([RunParams(gate=entry.params())] * 2)
    own = compile_batch(program, keys, params)
    given = compile_batch(program, keys, params, demonstrations=shared)
    assert "demonstrate" not in given.seconds
    for a, b in zip(jax.tree_util.tree_leaves(own.run(keys, params)), jax.tree_util.tree_leaves(given.run(keys, params))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    other = make_program(nav2d, nav2d_expert, gate=gate, config=dataclasses.replace(CONFIG, expert_episodes=2))
    assert other.demonstrations_id != program.demonstrations_id
