"""`experiments.expert_tube`: the one path from an expert checkpoint to a tube (CLI and sweeps)."""

import dataclasses

import numpy as np
import pytest

from tubedagger.experiments import expert_tube
from tubedagger.experiments.expert_tube import (TubeNotConverged, checkpoint_hash, resolve_expert, settings_hash,
                                               settings_record)
from tubedagger.experiments.tube_diagnosis import DiagnoseSettings, diagnose
from tubedagger.experiments.tube_store import ensure_expert_tube
from tubedagger.experts import shipped_expert_path
from tubedagger.tube import TubeFileError, load_tube
from tubedagger.tube.gotube import GoTubeConfig

SMALL = GoTubeConfig(batch_size=64)


@pytest.fixture(scope="module")
def nav():
    return resolve_expert("nav2d", None)


def test_resolve_loads_and_hashes_once(monkeypatch):
    calls = []
    original = expert_tube.checkpoint_hash
    monkeypatch.setattr(expert_tube, "checkpoint_hash", lambda path: calls.append(path) or original(path))
    resolved = resolve_expert("inverted_pendulum", None)
    assert calls == [shipped_expert_path("inverted_pendulum")]
    assert resolved.sha256 == checkpoint_hash(shipped_expert_path("inverted_pendulum")) and len(resolved.sha256) == 64
    assert resolved.env_name == "inverted_pendulum" and resolved.expert.obs_size == 4


def test_resolve_errors_name_the_env():
    with pytest.raises(ValueError, match="unknown environment 'nav3d'; valid names: nav2d"):
        resolve_expert("nav3d", None)
    with pytest.raises(ValueError, match="env 'ant' has no shipped expert; .*experts ship for nav2d, inverted_pendulum"):
        resolve_expert("ant", None)
    with pytest.raises(ValueError, match="was trained on 'nav2d', not 'inverted_pendulum'"):
        resolve_expert("inverted_pendulum", shipped_expert_path("nav2d"))


def test_settings_record_covers_what_determines_a_tube(nav):
    base = settings_record(nav, SMALL, with_action=False, horizon=20)
    assert base["gotube"]["initial_set"] == "reset"  # None is recorded as what it resolves to
    changed = [settings_record(nav, dataclasses.replace(SMALL, gamma=0.1), with_action=False, horizon=20),
               settings_record(nav, SMALL, with_action=True, horizon=20),
               settings_record(nav, SMALL, with_action=False, horizon=21),
               settings_record(nav, SMALL, with_action=False, horizon=20, seed=1)]
    assert len({settings_hash(r) for r in [base, *changed]}) == 5


def test_ensure_tube_computes_saves_with_figures_then_loads(tmp_path, nav):
    path = tmp_path / "tubes" / "obs.npz"
    tube, info = ensure_expert_tube(path, nav, SMALL, with_action=False, horizon=20, resets=200)
    assert path.is_file() and (tmp_path / "tubes" / "obs-nav2d.png").is_file()
    assert (tmp_path / "tubes" / "obs-3d.png").is_file() and (tmp_path / "tubes" / "obs-volume.png").is_file()
    scalars = info.scalars
    assert (scalars["tube/statement"], scalars["tube/initial_set"], scalars["tube/bound"]) == ("joint", "reset", "order")
    assert scalars["tube/converged"] and scalars["tube/samples"] == 64
    # The claim (a whole trajectory inside with P >= 0.8) holds slice 0 alone at least as often; the radius is
    # the claim's own (mu 1.0), so some fresh resets fall outside it (0.965 of 200 inside when measured).
    assert 0.8 <= scalars["tube/reset_inside"] < 1.0
    assert scalars["tube/warnings"] == "" and info.warnings == ()
    assert 0 < info.reset_inside(0.8) <= 1.0 and info.reset_ratios.shape == (200,)
    # Which order statistic, what the joint statement costs, and every expert call of the tube's rollouts:
    # probe, calibration and counted batches of 64, 20 steps each.
    assert scalars["tube/quantile"] == "claim" and scalars["tube/order_rank"] < 64
    assert scalars["tube/joint_inflation_median"] >= 1.0 and scalars["tube/space"] == "obs"
    assert scalars["tube/expert_calls"] == 3 * 64 * 20
    _, meta = load_tube(path)
    assert meta["expert_hash"] == nav.sha256 and meta["variant"] == "obs"
    mtime = path.stat().st_mtime_ns
    again, info_again = ensure_expert_tube(path, nav, SMALL, with_action=False, horizon=20, resets=200)
    assert path.stat().st_mtime_ns == mtime  # loaded, not recomputed
    np.testing.assert_array_equal(np.asarray(again.radius), np.asarray(tube.radius))
    assert info_again.scalars["tube/settings_hash"] == scalars["tube/settings_hash"]


def test_a_stored_tube_of_another_variant_or_settings_is_refused(tmp_path, nav):
    path = tmp_path / "obs.npz"
    ensure_expert_tube(path, nav, SMALL, with_action=False, horizon=20, check_resets=False)
    with pytest.raises(TubeFileError, match=r"state dim 4, expected 6"):
        ensure_expert_tube(path, nav, SMALL, with_action=True, horizon=20, check_resets=False)
    with pytest.raises(TubeFileError, match=r"other settings \(gamma 0.2 -> 0.1\); delete .* to rebuild it"):
        ensure_expert_tube(path, nav, dataclasses.replace(SMALL, gamma=0.1), with_action=False, horizon=20)
    with pytest.raises(TubeFileError, match=r"other settings \(horizon 20 -> 21\)"):
        ensure_expert_tube(path, nav, SMALL, with_action=False, horizon=21)


def test_unconverged_tubes_are_refused_unless_allowed(tmp_path, nav):
    tight = GoTubeConfig(batch_size=16, max_samples=16, delta=1e-6)  # 1 - 0.8^16 = 0.97 < 1 - 1e-6
    path = tmp_path / "u.npz"
    with pytest.raises(TubeNotConverged, match="did not converge"):
        ensure_expert_tube(path, nav, tight, with_action=False, horizon=10)
    assert not path.exists()
    _, info = ensure_expert_tube(path, nav, tight, with_action=False, horizon=10, allow_unconverged=True, check_resets=False)
    assert info.scalars["tube/converged"] is False and "did not converge" in info.scalars["tube/warnings"]
    with pytest.raises(TubeNotConverged):
        ensure_expert_tube(path, nav, tight, with_action=False, horizon=10)  # stored, still refused


def test_a_slice_0_that_misses_the_resets_is_a_warning(tmp_path, nav):
    """A tube from a tiny sphere (r0 0.001) around the nominal state misses nav2d's resets (+-0.05)."""
    config = GoTubeConfig(batch_size=64, initial_set="sphere", radius=1e-3)
    _, info = ensure_expert_tube(tmp_path / "s.npz", nav, config, with_action=False, horizon=10, resets=200)
    assert info.scalars["tube/reset_inside"] < 0.8 and info.scalars["tube/reset_miss_exceeds_gamma"] == 1.0
    assert any("slice 0 misses" in w for w in info.warnings)


def test_diagnose_counts_takeovers_of_the_noisy_expert(tmp_path, nav):
    tube, info = ensure_expert_tube(tmp_path / "d.npz", nav, SMALL, with_action=False, horizon=30, check_resets=False)
    quiet = diagnose(tube, info.metadata, nav, DiagnoseSettings(resets=100, episodes=16, sigma=0.0)).summary()
    # sigma 0: the expert's own deterministic episodes from resets, which the joint tube holds (P >= 0.8 of
    # whole episodes; its radius is the claim's own, so a rare reset falls outside slice 0: 0.99 measured).
    assert quiet["diagnose/noisy_steps_outside"] <= 0.2 and quiet["diagnose/reset_inside"] >= 0.8
    noisy = diagnose(tube, info.metadata, nav, DiagnoseSettings(resets=100, episodes=16, sigma=0.5)).summary()
    assert noisy["diagnose/noisy_ratio_median"] > quiet["diagnose/noisy_ratio_median"]
    assert noisy["diagnose/noisy_takeover_episodes"] >= quiet["diagnose/noisy_takeover_episodes"]


def test_diagnose_compares_an_obs_action_tube_with_the_policys_own_action(tmp_path, nav):
    """The noisy expert's diagnosed episodes put the policy's proposal beside the observation, as the tube's
    y_t and the gate do, not the executed noisy action: step 0's ratios are those of (reset obs, π*(obs))."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from tubedagger.tube.tube import ratio

    tube, info = ensure_expert_tube(tmp_path / "a.npz", nav, SMALL, with_action=True, horizon=10, check_resets=False)
    settings = DiagnoseSettings(resets=4, episodes=8, sigma=0.5, seed=3)
    got = diagnose(tube, info.metadata, nav, settings).episode_ratios[:, 0]
    env, policy = expert_tube.closed_loop_env(nav), nav.expert.policy(deterministic=True)
    episode_key = jax.random.split(jax.random.PRNGKey(3))[1]

    @jax.jit  # one episode's start at a time (not vmapped, as the diagnosis is); eager, each op would compile
    def step_0_ratios(k):
        obs = env.reset(jax.random.split(k)[0]).obs
        proposal = policy(obs, k)
        # The executed noisy action, the proposal with the diagnosis's noise of step 0, clipped.
        executed = jnp.clip(proposal + 0.5 * jax.random.normal(jax.random.split(k)[1], (10, nav.expert.action_size))[0],
                            -1.0, 1.0)
        return ratio(tube, 0, jnp.concatenate([obs, proposal])), ratio(tube, 0, jnp.concatenate([obs, executed]))

    want, executed = np.asarray([step_0_ratios(k) for k in jax.random.split(episode_key, 8)], np.float64).T
    np.testing.assert_allclose(got, want, rtol=1e-3)  # one start vs the vmapped diagnosis: float rounding
    # The executed noisy action in its place gives other ratios: the test sees which action is compared.
    assert np.max(np.abs(executed - got)) > 1e-2


@pytest.mark.parametrize("field, value", [("sigma", -0.1), ("beta_minus", 0.9), ("episodes", -1), ("resets", 0)])
def test_bad_diagnose_settings_name_the_value(field, value):
    with pytest.raises(ValueError, match=rf"^{field} = "):
        DiagnoseSettings(**{field: value})


def test_a_tube_of_the_noisy_expert_holds_the_noisy_experts_fresh_episodes(nav):
    """The loop's supervisor mode executes a* + σz: a tube built with that noise bounds those states, a tube of
    the deterministic expert does not. Fresh noisy episodes come from `diagnose` (its own rollouts and key)."""
    from tubedagger.experiments.expert_tube import build_tube

    config = GoTubeConfig(batch_size=256, gamma=0.2)
    probe = DiagnoseSettings(resets=64, episodes=200, sigma=0.1, seed=11)
    outside = {}
    for sigma in (0.0, 0.1):
        tube, _, metadata = build_tube(nav, config, with_action=False, horizon=60, seed=3, action_noise=sigma)
        assert metadata["action_noise"] == sigma
        ratios = diagnose(tube, metadata, nav, probe).episode_ratios  # (episodes, T), NaN after an episode ends
        outside[sigma] = float(np.mean(np.nanmax(ratios, axis=1) > 1.0))  # episodes leaving some slice
    # Joint claim: P(a fresh noisy episode leaves some slice) <= γ = 0.2; 200 episodes: 3 standard errors ~0.085.
    assert outside[0.1] <= 0.2 + 0.085, outside
    assert outside[0.0] > 0.5, outside  # the deterministic expert's tube misses the noisy expert's episodes
    with pytest.raises(ValueError, match="action_noise = 0.1 needs initial_set 'reset'"):
        build_tube(nav, GoTubeConfig(batch_size=64, initial_set="ball"), with_action=False, horizon=10,
                   action_noise=0.1)
