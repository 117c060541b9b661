"""The safety certificate end to end: the novice saved in the expert format, its tube built with the expert
tube's settings, containment decided slice by slice, and what the certificate may claim."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.experiments.certify_run import certify_novice, certify_run, certify_tubes, check_compatible
from tubedagger.experts import load_expert, save_expert, shipped_expert_path
from tubedagger.loop.novice import Novice, novice_expert
from tubedagger.tube.tube import ball_tube

META = {"env": "nav2d", "variant": "obs", "coordinates": "obs", "initial_set": "reset", "statement": "joint",
        "bound": "order", "gamma": 0.2, "delta": 1e-3, "order_confidence": 0.999, "samples": 512, "seed": 0}


def novice_checkpoint(tmp_path, *, obs_size=4, action_size=2, env="nav2d", members=1, seed=0):
    novice = Novice(obs_size=obs_size, action_size=action_size, members=members)
    state = novice.init(jax.random.PRNGKey(seed), obs_mean=jnp.arange(obs_size, dtype=jnp.float32),
                        obs_std=jnp.full((obs_size,), 2.0))
    return novice, state, novice_expert(state.params, state.obs_mean, state.obs_std, metadata={"env": env})


def test_the_novice_is_saved_in_the_expert_format_and_acts_as_in_the_loop(tmp_path):
    """Same loader, same policy call: the checkpoint's deterministic action is the loop's clip(novice(obs))."""
    novice, state, expert = novice_checkpoint(tmp_path)
    save_expert(expert, tmp_path / "novice")
    loaded = load_expert(tmp_path / "novice", env_name="nav2d")
    assert loaded.network.distribution == "clipped_normal" and loaded.metadata["kind"] == "novice"
    obs = 4.0 * jax.random.normal(jax.random.PRNGKey(1), (256, 4))
    policy = loaded.policy(deterministic=True)
    got = jax.vmap(lambda o: policy(o, jax.random.PRNGKey(0)))(obs)
    want = jax.vmap(lambda o: jnp.clip(novice.action(state, o), -1.0, 1.0))(obs)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    assert float(jnp.max(jnp.abs(got))) == 1.0  # the clip is exercised


def test_an_ensemble_novice_is_refused(tmp_path):
    with pytest.raises(ValueError, match="ensemble of 3 members; allowed: a single novice"):
        novice_checkpoint(tmp_path, members=3)


T = 20
LINE = ball_tube(np.arange(T) * 0.1, np.stack([np.arange(T) * 0.1, np.zeros(T)], 1), 0.5)


def test_a_tube_inside_certifies_with_the_joint_probability_of_its_statement():
    inner = LINE.replace(radius=LINE.radius * 0.5)
    cert = certify_tubes(inner, META, LINE, {**META, "gamma": 0.1, "order_confidence": 0.998})
    assert cert.certified and cert.first_violation is None
    assert cert.probability == pytest.approx(0.8) and cert.confidence == pytest.approx(0.997)
    assert "joint probability >= 0.8" in cert.statement and "512 closed-loop trajectories" in cert.statement
    assert "the reset distribution" in cert.statement


def test_the_first_slice_out_is_named_and_no_probability_is_claimed():
    moved = np.array(LINE.center)
    moved[7:, 1] += 0.3
    cert = certify_tubes(LINE.replace(center=jnp.asarray(moved), radius=LINE.radius * 0.5), META, LINE, META)
    assert not cert.certified and cert.first_violation == 7 and cert.probability is None
    assert cert.statement.startswith("No certificate: novice slice 7 is not inside expert slice 7")


def test_a_per_step_tube_carries_only_the_union_bound():
    cert = certify_tubes(LINE, {**META, "statement": "per-step", "gamma": 0.01}, LINE, META)
    assert cert.certified and cert.probability == pytest.approx(1 - T * 0.01)


@pytest.mark.parametrize("change, horizon, message", [
    ({}, T - 1, f"horizon {T - 1} but the expert tube {T}"),
    ({"initial_set": "ball", "center0": [0, 0], "r0": 0.1}, T, "initial set 'ball' but the expert tube from 'reset'"),
    ({"variant": "obs+action"}, T, "variant is 'obs+action' but the expert tube's 'obs'"),
])
def test_tubes_that_cannot_be_compared_are_refused(change, horizon, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace("+", r"\+")):
        check_compatible({**META, **change}, META, horizon, T)


def test_balls_of_other_radii_are_refused():
    ball = {**META, "initial_set": "ball", "center0": [0.0, 0.0], "r0": 0.1}
    with pytest.raises(ValueError, match="r0 is 0.2 but the expert tube's 0.1"):
        check_compatible({**ball, "r0": 0.2}, ball, T, T)


def _expert_tube_file(path, env="nav2d"):
    from tubedagger.tube.io import save_tube

    record = {"env": env, "variant": "obs", "horizon": T, "seed": 0, "gotube": {}}
    tube = ball_tube(np.arange(T) * 0.1, np.zeros((T, 4)), 1.0)
    return save_tube(tube, path, {**META, "env": env, "settings": record})


def test_a_novice_for_another_env_is_refused_before_any_work(tmp_path):
    *_, expert = novice_checkpoint(tmp_path, obs_size=4, action_size=1, env="inverted_pendulum")
    save_expert(expert, tmp_path / "novice")
    with pytest.raises(ValueError, match="'inverted_pendulum', not 'nav2d'"):
        certify_novice(_expert_tube_file(tmp_path / "expert.npz"), tmp_path / "novice")
    assert not (tmp_path / "novice_tube.npz").exists()


def test_an_expert_tube_without_settings_is_refused(tmp_path):
    from tubedagger.tube.io import save_tube

    path = save_tube(LINE, tmp_path / "t.npz", META)
    with pytest.raises(ValueError, match="records no GoTube settings"):
        certify_novice(path, tmp_path / "novice")


def test_certify_run_names_what_is_missing(tmp_path, capsys):
    from tubedagger.cli import main

    assert main(["certify-run", str(tmp_path)]) == 2
    assert "has no kept novices" in capsys.readouterr().err
    with pytest.raises(ValueError, match="no run folder"):
        certify_run(tmp_path / "absent")


def test_tube_compute_takes_a_novice_checkpoint(tmp_path, capsys):
    """`tubedagger tube compute --expert NOVICE`: the novice's closed loop, recorded as such in the tube file;
    a novice for another env is refused with both names."""
    from tubedagger.cli import main
    from tubedagger.tube.io import load_tube

    *_, expert = novice_checkpoint(tmp_path)
    save_expert(expert, tmp_path / "novice")
    args = ["tube", "compute", "--out", str(tmp_path / "t.npz"), "--env", "nav2d", "--expert", str(tmp_path / "novice"),
            "--horizon", "10", "--batch-size", "64", "--allow-unconverged"]
    assert main(args) == 0, capsys.readouterr().err
    _, meta = load_tube(tmp_path / "t.npz")
    assert meta["expert_path"] == str(tmp_path / "novice") and meta["env"] == "nav2d"
    *_, other = novice_checkpoint(tmp_path, obs_size=4, action_size=1, env="inverted_pendulum")
    save_expert(other, tmp_path / "other")
    args[args.index(str(tmp_path / "novice"))] = str(tmp_path / "other")
    args[3] = str(tmp_path / "u.npz")
    assert main(args) == 2
    assert "'inverted_pendulum', not 'nav2d'" in capsys.readouterr().err


@pytest.fixture(scope="module")
def nav2d_expert_tube(tmp_path_factory):
    from tubedagger.experiments.expert_tube import resolve_expert
    from tubedagger.experiments.tube_store import ensure_expert_tube
    from tubedagger.tube.gotube import GoTubeConfig

    path = tmp_path_factory.mktemp("tubes") / "expert.npz"
    ensure_expert_tube(path, resolve_expert("nav2d", None), GoTubeConfig(batch_size=128), with_action=False, horizon=60,
                check_resets=False)
    return path


def test_order_index_is_the_binomial_quantile():
    from scipy.stats import binom

    from tubedagger.experiments.certify_run import order_index

    k, confidence = order_index(512, 0.2, 1e-3)
    assert confidence >= 1 - 1e-3 and binom.sf(k, 512, 0.2) < 1 - 1e-3  # k + 1 would not do
    assert order_index(10, 0.2, 1e-3) == (1, pytest.approx(1 - 0.8 ** 10))


@pytest.mark.slow
def test_nav2d_the_expert_itself_certifies_and_a_random_network_does_not(nav2d_expert_tube, tmp_path):
    """The expert's own checkpoint as the 'novice': fresh trajectories of it lie in its tube (expert shape), and
    its own GoTube tube with the same settings and seed is the same tube (margin 0). An untrained network
    leaves the tube at once."""
    cert = certify_novice(nav2d_expert_tube, shipped_expert_path("nav2d"), novice_tube=tmp_path / "self.npz")
    assert cert.certified and cert.probability == pytest.approx(0.8) and cert.confidence > 0.99, cert.summary()
    assert "from 128 closed-loop trajectories of 60 steps" in cert.statement
    own = certify_novice(nav2d_expert_tube, shipped_expert_path("nav2d"), novice_tube=tmp_path / "own.npz",
                         shape="own")
    assert own.certified, own.summary()
    *_, random_net = novice_checkpoint(tmp_path)
    save_expert(random_net, tmp_path / "random")
    cert = certify_novice(nav2d_expert_tube, tmp_path / "random", allow_unconverged=True)
    assert not cert.certified and cert.first_violation is not None and cert.probability is None
    # first_violation names the first slice `contained` marks False (certificate.json: contained_slices agrees)
    assert not cert.contained[cert.first_violation] and cert.contained[:cert.first_violation].all()
    record = cert.to_dict()
    assert record["contained_slices"] == int(cert.contained.sum()) and "first_step_violation" in record
    assert (tmp_path / "random_tube.npz").is_file()  # beside the checkpoint, not inside it (its hash)


@pytest.mark.slow
def test_a_sweep_keeps_its_novices_and_certifies_its_best_cell(tmp_path, capsys):
    from tubedagger.experiments import SweepConfig, TubeSettings, load_results, run_sweep

    config = SweepConfig(name="cert", env="nav2d", seeds=(0,), algorithms=("tube", "ensemble"),
                         thresholds={"tube": ((0.5, 0.8), (0.9, 1.0))}, novice="best", certify=True,
                         unsafe=[[3.8, -0.2, 4.2, 0.2]],
                         tube=TubeSettings(bound="order", batch_size=64, horizon=60),
                         loop={"iterations": 2, "eval_episodes": 2, "train_steps": 30, "expert_episodes": 1,
                               "episode_length": 60})
    run_sweep(config, tmp_path / "run")
    kept = sorted(p.name for p in (tmp_path / "run" / "novices").iterdir())
    frame = load_results(tmp_path / "run")
    assert kept == sorted(frame.query("algorithm == 'tube'")["label"].unique())
    assert (frame["run/unsafe_states"] >= 0).all() and "collect/unsafe_slices" in frame
    (certificate,) = (tmp_path / "run" / "certificate").iterdir()
    data = json.loads((certificate / "certificate.json").read_text())
    assert data["cell"] in kept and data["steps"] == 60 and isinstance(data["certified"], bool)
    with pytest.raises(FileExistsError, match="--overwrite"):
        certify_run(tmp_path / "run", cell=data["cell"])
    from tubedagger.cli import main

    code = main(["certify-run", str(tmp_path / "run"), "--overwrite"])
    out = capsys.readouterr().out
    assert code == (0 if data["certified"] else 1) and "60 slices checked" in out and "certificate.json" in out
    from tubedagger.experiments.report import write_report

    report = write_report(tmp_path / "run").read_text()
    assert "## Safety certificate" in report and f"- {data['cell']}: " in report
    assert "## Unsafe sets" in report and "steps in an unsafe box" in report


def test_the_report_states_each_certificate_and_the_unsafe_counts(tmp_path):
    import pandas as pd

    from tubedagger.experiments.report import certificate_lines, unsafe_lines

    assert certificate_lines(tmp_path) == [] and unsafe_lines(pd.DataFrame({"entry": ["TubeDAgger (obs)"]})) == []
    folder = tmp_path / "certificate" / "tube-obs_seed0"
    folder.mkdir(parents=True)
    cert = {"cell": "tube-obs_seed0", "steps": 60, "certified": False, "first_violation": 7, "contained_slices": 59,
            "min_margin": -0.25, "min_margin_slice": 7, "statement": "Nothing is claimed."}
    (folder / "certificate.json").write_text(json.dumps(cert))
    lines = certificate_lines(tmp_path)
    assert lines[0] == "## Safety certificate"
    assert ("- tube-obs_seed0: 59/60 novice slices inside the expert's, smallest margin -0.25 (a fraction of the "
            "expert slice's radius) at slice 7; **not certified**: slice 7 is the first not contained. "
            "Nothing is claimed.") in lines
    runs = pd.DataFrame({"entry": ["TubeDAgger (obs)", "TubeDAgger (obs)", "BC"], "run/unsafe_states": [2, 4, 0],
                         "run/unsafe_slices": [10, 20, float("nan")]})
    lines = unsafe_lines(runs)
    assert "- TubeDAgger (obs): 3.0 steps in an unsafe box; 15.0 steps whose tube slice meets one" in lines
    assert "- BC: 0.0 steps in an unsafe box; – steps whose tube slice meets one" in lines


@pytest.mark.slow
def test_inverted_pendulum_a_converged_novice_certifies_and_a_different_policy_does_not(tmp_path):
    """A novice trained to convergence (DAgger's labels, 12 iterations, 1000 Adam steps each: evaluation reward
    1000 and MSE ~1e-6) lies in the noisy expert's 1000-step tube (sigma 0.1, the loop's); an untrained network
    does not, and its first failing slice is named."""
    from tubedagger.experiments.expert_tube import resolve_expert
    from tubedagger.experiments.tube_store import ensure_expert_tube
    from tubedagger.envs import make_env
    from tubedagger.loop import LoopConfig, RunParams, get_algorithm, make_run
    from tubedagger.tube.gotube import GoTubeConfig

    resolved = resolve_expert("inverted_pendulum", None)
    ensure_expert_tube(tmp_path / "expert.npz", resolved, GoTubeConfig(), with_action=False, horizon=1000,
                check_resets=False, action_noise=0.1)
    entry = get_algorithm("dagger")
    config = entry.loop_config(LoopConfig(iterations=12, episode_length=1000, eval_episodes=4, expert_episodes=4,
                                          collect_episodes=2, train_steps=1000, stop_after_solved=None))
    run = jax.jit(make_run(make_env("inverted_pendulum", episode_length=1000), resolved.expert,
                           gate=entry.make_gate({}), config=config, keep_novice="final"))
    out = run(jax.random.PRNGKey(0), RunParams(gate=entry.params()))
    assert float(out["eval/reward"][-1]) >= 1000.0
    meta = {k: resolved.expert.metadata.get(k) for k in ("env", "backend", "obs_mask")}
    save_expert(novice_expert(out["novice"]["params"], out["novice"]["obs_mean"], out["novice"]["obs_std"],
                              metadata=meta), tmp_path / "novice")
    cert = certify_novice(tmp_path / "expert.npz", tmp_path / "novice")
    assert cert.certified and cert.steps == 1000 and cert.probability == pytest.approx(0.8), cert.summary()
    *_, random_net = novice_checkpoint(tmp_path, obs_size=4, action_size=1, env="inverted_pendulum")
    save_expert(random_net, tmp_path / "random")
    cert = certify_novice(tmp_path / "expert.npz", tmp_path / "random")
    assert not cert.certified and cert.first_violation is not None and cert.probability is None


def test_tube_certify_refuses_tubes_from_other_starts_or_horizons(tmp_path, capsys):
    from tubedagger.cli import main
    from tubedagger.tube.io import save_tube

    inner = save_tube(LINE.replace(radius=LINE.radius * 0.5), tmp_path / "i.npz", {**META, "initial_set": "ball",
                                                                                  "center0": [0, 0], "r0": 0.1})
    outer = save_tube(LINE, tmp_path / "o.npz", META)
    assert main(["tube", "certify", str(inner), str(outer)]) == 2
    assert "initial set 'ball' but the expert tube from 'reset'" in capsys.readouterr().err
    short = save_tube(ball_tube(np.arange(T - 1) * 0.1, np.zeros((T - 1, 2)), 0.1), tmp_path / "s.npz", META)
    assert main(["tube", "certify", str(short), str(outer)]) == 2
    assert f"horizon {T - 1} but the expert tube {T}" in capsys.readouterr().err
    same = save_tube(LINE.replace(radius=LINE.radius * 0.5), tmp_path / "same.npz", META)
    assert main(["tube", "certify", str(same), str(outer)]) == 0


def _run_folder(run, tube_path, novice_expert_, *, env="nav2d", stored="tube-obs_seed0"):
    """A run folder as a sweep leaves it: a store with cell `stored`'s row, its tube, the novice of
    tube-obs_seed0."""
    import shutil

    import pandas as pd

    from tubedagger.experiments import ResultsStore

    ResultsStore(run, create=True).write(stored, pd.DataFrame({
        "cell_id": [stored], "iteration": [0], "label": [stored], "env": [env], "variant": ["obs"],
        "run/best_eval_reward": [1.0]}))
    (run / "tubes").mkdir()
    shutil.copy(tube_path, run / "tubes" / "obs.npz")
    (run / "novices").mkdir()
    save_expert(novice_expert_, run / "novices" / "tube-obs_seed0")
    return run


def _refused(main, capsys, run, *words):
    """certify-run on `run` exits 2 with one line holding `words`, and writes no certificate folder."""
    assert main(["certify-run", str(run), "--cell", "tube-obs_seed0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and all(w in err for w in words), err
    assert not (run / "certificate").exists()


def test_certify_run_refuses_before_it_writes_and_names_an_existing_certificate(tmp_path, capsys,
                                                                              nav2d_expert_tube):
    """Each refusal is one line and leaves no certificate folder: a corrupt novice, a tube of another env, a
    tube with no settings (from recordings), a tube of an ODE system, a run whose store lacks the cell; an
    existing certificate is named with its verdict."""
    from tubedagger.cli import main
    from tubedagger.tube.io import load_tube, save_tube

    novice = novice_checkpoint(tmp_path)[-1]
    run = _run_folder(tmp_path / "corrupt", nav2d_expert_tube, novice)
    (run / "novices" / "tube-obs_seed0" / "expert.json").write_text("{not json")
    _refused(main, capsys, run, "expert.json")

    tube, meta = load_tube(nav2d_expert_tube)
    other = save_tube(tube, tmp_path / "other.npz", {**meta, "env": "inverted_pendulum",
                                                      "settings": {**meta["settings"], "env": "inverted_pendulum"}})
    _refused(main, capsys, _run_folder(tmp_path / "other", other, novice), "tube for env 'inverted_pendulum'",
             "the run is on 'nav2d'")
    recorded = save_tube(tube, tmp_path / "recorded.npz", {k: v for k, v in meta.items() if k != "settings"})
    _refused(main, capsys, _run_folder(tmp_path / "recorded", recorded, novice), "records no GoTube settings")
    vdp = save_tube(LINE, tmp_path / "vdp.npz", {**META, "env": None, "system": "vdp"})
    _refused(main, capsys, _run_folder(tmp_path / "vdp", vdp, novice), "records no GoTube settings")
    _refused(main, capsys, _run_folder(tmp_path / "elsewhere", nav2d_expert_tube, novice, stored="bc_seed0"),
             "'tube-obs_seed0' has no results in the store")

    run = _run_folder(tmp_path / "run", nav2d_expert_tube, novice)
    stored = run / "certificate" / "tube-obs_seed0"
    stored.mkdir(parents=True)
    (stored / "certificate.json").write_text(json.dumps({"certified": True, "statement": "All inside."}))
    assert main(["certify-run", str(run), "--cell", "tube-obs_seed0"]) == 2
    err = capsys.readouterr().err
    assert "exists (certified: All inside.); pass --overwrite" in err and err.count("\n") == 1
