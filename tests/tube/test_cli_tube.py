"""`tubedagger tube compute|show|diagnose|plot|certify|check`, in process."""

import dataclasses
import json
import re

import numpy as np
import pytest
import scipy.stats

from tubedagger.cli import main
from tubedagger.tube import ball_tube, load_tube, load_tube_extras, save_tube
from tubedagger.tube.gotube import GoTubeConfig

VDP = ["tube", "compute", "--system", "van_der_pol", "--duration", "0.5", "--dt", "0.05", "--radius", "0.01",
       "--gamma", "0.1", "--batch-size", "64"]
NAV = ["tube", "compute", "--env", "nav2d", "--horizon", "20", "--batch-size", "64"]


@pytest.fixture(scope="module")
def vdp_tube(tmp_path_factory):
    path = tmp_path_factory.mktemp("tubes") / "vdp.npz"
    assert main([*VDP, "--out", str(path)]) == 0
    return path


@pytest.fixture(scope="module")
def nav_tube(tmp_path_factory):
    path = tmp_path_factory.mktemp("tubes") / "nav.npz"
    assert main([*NAV, "--out", str(path)]) == 0
    return path


def test_compute_writes_tube_metadata_and_extras(vdp_tube):
    tube, meta = load_tube(vdp_tube)
    assert tube.horizon == 11 and tube.dim == 2
    # No --mu: under the quantile "claim" the radius is the order statistic the claim needs (mu 1.0), not more.
    for key, value in {"system": "van_der_pol", "gamma": 0.1, "mu": 1.0, "r0": 0.01, "batch_size": 64,
                       "metric_type": "pca", "seed": 0, "bound": "order", "statement": "joint",
                       "initial_set": "sphere", "delta": 1e-3, "converged": True}.items():
        assert meta[key] == value, key
    assert meta["samples"] >= 64 and meta["package_version"]
    k = meta["order_rank"]
    assert k < meta["samples"] and meta["quantile"] == "claim"  # the order statistic the claim needs, not the max
    assert meta["order_miss"] == pytest.approx(scipy.stats.binom.sf(k - 1, meta["samples"], 0.9), rel=1e-9)
    assert meta["order_miss"] <= 1e-3 and scipy.stats.binom.sf(k - 2, meta["samples"], 0.9) > 1e-3  # smallest k
    assert meta["order_confidence"] == pytest.approx(1 - meta["order_miss"])
    assert "inside every slice" in meta["claim"]
    extras = load_tube_extras(vdp_tube)
    assert extras["farthest"].shape == (11, 2) and extras["coverage"].shape == (11,) and extras["scale"].shape == (11,)


def test_every_gotube_setting_is_an_option(capsys):
    """The options come from the GoTubeConfig dataclass itself: no field is left out or re-declared."""
    with pytest.raises(SystemExit):
        main(["tube", "compute", "--help"])
    text = capsys.readouterr().out
    for field in dataclasses.fields(GoTubeConfig):
        assert f"--{field.name.replace('_', '-')}" in text, field.name


def test_compute_refuses_to_overwrite(vdp_tube, capsys):
    assert main([*VDP, "--out", str(vdp_tube)]) == 2
    assert "already exists" in capsys.readouterr().err


def test_compute_env_tube_over_observations_and_actions(tmp_path, capsys):
    out = tmp_path / "nav.npz"
    assert main([*NAV, "--with-action", "--out", str(out)]) == 0, capsys.readouterr().err
    tube, meta = load_tube(out, expect_env="nav2d", expect_dim=6)
    assert meta["coordinates"] == "observation+action" and len(meta["expert_hash"]) == 64
    assert (meta["initial_set"], meta["statement"], meta["variant"]) == ("reset", "joint", "obs+action")
    assert meta["r0"] is None  # reset starts have no radius


@pytest.mark.parametrize("args, message", [
    (["--system", "van_der_pol", "--initial-set", "reset"],
     "--initial-set 'reset': system 'van_der_pol' has no reset distribution; allowed for it: sphere, ball"),
    (["--env", "nav2d", "--bound", "lipschitz", "--initial-set", "sphere"], "needs a flow"),
    (["--system", "van_der_pol", "--bound", "lipschitz", "--initial-set", "ball"], "is not a sphere"),
    (["--system", "van_der_pol", "--gamma", "1.5"], "--gamma 1.5; it must be a number in (0, 1)"),
    (["--system", "van_der_pol", "--delta", "0"], "--delta 0.0; it must be a number in (0, 1)"),
    (["--system", "lorenz"], "--system 'lorenz'; allowed: van_der_pol, nn_pendulum"),
    (["--env", "nav2d", "--system", "van_der_pol"], "exactly one"),
    (["--env", "ant"], "env 'ant' has no shipped expert"),
    (["--env", "antt"], "unknown environment 'antt'"),
    (["--system", "van_der_pol", "--dt", "0"], "--dt 0.0; it must be > 0"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, message):
    out = tmp_path / "x.npz"
    assert main(["tube", "compute", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


def test_a_choice_outside_its_literal_is_refused_by_the_parser_and_by_the_config(tmp_path, capsys):
    # The CLI lists the allowed choices (tyro's parser, exit 2); the library refuses the same value itself.
    with pytest.raises(SystemExit) as exit_:
        main(["tube", "compute", "--system", "van_der_pol", "--statement", "union", "--out", str(tmp_path / "x.npz")])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "'union'" in err and "'per-step'" in err
    with pytest.raises(ValueError, match="statement = 'union'; it must be one of"):
        GoTubeConfig(statement="union")


def test_an_unconverged_tube_is_refused_unless_allowed(tmp_path, capsys):
    """48 samples give the order bound a confidence 1 - 0.8^48 = 0.99998 < 1 - 1e-6: no file, exit 1."""
    out = tmp_path / "u.npz"
    args = [*VDP[:-2], "--batch-size", "16", "--max-samples", "48", "--delta", "1e-6", "--out", str(out)]
    assert main(args) == 1
    assert "did not converge" in capsys.readouterr().err and not out.exists()
    assert main([*args, "--allow-unconverged"]) == 0
    _, meta = load_tube(out)
    assert meta["converged"] is False and meta["samples"] == 48


def test_show_prints_the_statement_and_summary(vdp_tube, capsys):
    assert main(["tube", "show", str(vdp_tube)]) == 0
    out = capsys.readouterr().out
    assert "horizon 11 steps" in out and "gamma 0.1" in out and "radius" in out
    assert "statement: joint, initial set sphere, bound order" in out and "claim: P(a fresh trajectory" in out
    _, meta = load_tube(vdp_tube)
    from tubedagger.tube.order import rank_words

    assert meta["order_rank"] < meta["samples"]
    assert "radius: " + rank_words(meta["order_rank"], meta["samples"], 0.1, 1e-3, "claim") in out
    assert "joint inflation (joint radius / per-step radius) median" in out and "(scale: calibrated)" in out


def test_show_names_old_files_per_step_sphere(tmp_path, capsys):
    tube = ball_tube(np.arange(3.0), np.zeros((3, 2)), 0.5)
    path = save_tube(tube, tmp_path / "old.npz", {"bound": "order", "gamma": 0.2})
    # Rewrite its header as format 1, as files written before this version were.
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    header = json.loads(str(arrays["metadata_json"]))
    header["format_version"] = 1
    arrays["metadata_json"] = np.array(json.dumps(header))
    with open(path, "wb") as handle:
        np.savez(handle, **arrays)
    assert main(["tube", "show", str(path)]) == 0
    assert "statement: per-step, initial set sphere (a format-1 file" in capsys.readouterr().out.replace("\n", " ")


def test_diagnose_an_env_tube(nav_tube, capsys):
    assert main(["tube", "diagnose", str(nav_tube), "--resets", "200", "--episodes", "8", "--quality"]) == 0
    out = capsys.readouterr().out
    assert "reset states inside slice 0: 100.0% at ratio <= 1" in out
    assert "noisy expert (sigma 0.1, 8 episodes)" in out
    assert "gate at beta_plus 0.8: false alarms in " in out and "missed failures in " in out
    assert re.search(r"false alarms in [\d.]+% \(\d+ of 8\) of the noisy expert's episodes", out)
    meta = load_tube(nav_tube)[1]  # what the tube and this diagnosis cost the expert
    assert meta["expert_calls"] == meta["rollouts"] * load_tube(nav_tube)[0].horizon
    assert f"the tube cost {meta['expert_calls']:,} expert calls" in out
    steps = int(re.search(r"; ([\d,]+) expert calls\n", out).group(1).replace(",", ""))
    assert 0 < steps <= 8 * load_tube(nav_tube)[0].horizon  # one per live step of the 8 noisy episodes


def test_diagnose_needs_an_env_tube(vdp_tube, capsys):
    assert main(["tube", "diagnose", str(vdp_tube)]) == 2
    assert f"{vdp_tube} is a tube of the ODE system 'van_der_pol'; `tube diagnose` needs an env tube" in \
        capsys.readouterr().err


def test_plot_writes_figures(vdp_tube, tmp_path, capsys):
    assert main(["tube", "plot", str(vdp_tube), "--out-dir", str(tmp_path)]) == 0
    for name in ("vdp-3d.png", "vdp-volume.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (tmp_path / "vdp-nav2d.png").exists()


def test_plot_nav2d_top_down(tmp_path, capsys):
    path = save_tube(ball_tube(np.arange(5.0), np.stack([np.linspace(4, 0, 5), np.zeros(5)], 1), 0.3),
                     tmp_path / "nav.npz", {"env": "nav2d"})
    assert main(["tube", "plot", str(path), "--rings", "0.5"]) == 0
    assert (tmp_path / "nav-nav2d.png").is_file()
    assert main(["tube", "plot", str(path), "--rings", "-1"]) == 2


def _pair(tmp_path, inner_radius, outer_radius, meta=None):
    centers = np.zeros((4, 3))
    inner = save_tube(ball_tube(np.arange(4.0), centers, inner_radius), tmp_path / "inner.npz", meta or {},
                      overwrite=True)
    outer = save_tube(ball_tube(np.arange(4.0), centers, outer_radius), tmp_path / "outer.npz", {}, overwrite=True)
    return str(inner), str(outer)


def test_certify_exit_code_follows_containment(tmp_path, capsys):
    assert main(["tube", "certify", *_pair(tmp_path, 0.5, 1.0)]) == 0
    out = capsys.readouterr().out
    assert "4 steps checked: all contained;" in out and "carries no probability" in out
    assert main(["tube", "certify", *_pair(tmp_path, 1.0, 0.5), "--per-step"]) == 1
    out = capsys.readouterr().out
    assert "first violation at step 0" in out and "step 3: NOT inside" in out


@pytest.mark.parametrize("statement, initial_set, expected", [
    ("joint", "reset", "from the reset distribution lies in every expert slice with joint probability >= 0.8 at "
                       "confidence 0.999"),
    ("per-step", "reset", "union bound max(0, 1 - T gamma) = 0.2 (T = 4)"),
    ("joint", "recorded", "from the recorded start distribution lies in every expert slice"),  # a tube.recorded tube
])
def test_certify_states_the_joint_probability(tmp_path, capsys, statement, initial_set, expected):
    meta = {"statement": statement, "initial_set": initial_set, "bound": "order", "gamma": 0.2,
            "order_confidence": 0.9995}
    assert main(["tube", "certify", *_pair(tmp_path, 0.5, 1.0, meta)]) == 0
    assert expected in capsys.readouterr().out


def test_check_walls(tmp_path, capsys):
    centers = np.stack([np.linspace(4.0, 1.5, 6), np.full(6, -1.0), np.zeros(6), np.zeros(6)], axis=1)
    path = save_tube(ball_tube(np.arange(6.0), centers, 0.2), tmp_path / "nav.npz", {"env": "nav2d"})
    assert main(["tube", "check", str(path), "--unsafe", "walls"]) == 1  # ends inside the lower wall
    assert "first at step" in capsys.readouterr().out
    assert main(["tube", "check", str(path), "--unsafe", "-5,2,-4,3"]) == 0
    assert main(["tube", "check", str(path), "--unsafe", "1,2,x"]) == 2
    assert "--unsafe" in capsys.readouterr().err


def test_check_walls_needs_a_nav2d_tube(vdp_tube, capsys):
    assert main(["tube", "check", str(vdp_tube), "--unsafe", "walls"]) == 2
    assert "names an unsafe set of the env's picture, but this tube's env None has none" in capsys.readouterr().err


def test_compute_refuses_a_missing_parent_before_any_work(tmp_path, capsys):
    from tubedagger.cli import main

    out = tmp_path / "typo" / "t.npz"
    assert main(["tube", "compute", "--system", "van_der_pol", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "does not exist" in err and not (tmp_path / "typo").exists()


def test_diagnose_says_what_to_change_when_the_noisy_expert_leaves(nav_tube, capsys):
    # The tube of the expert with the default noise (the loop's 0.1), against noise 1: the expert leaves it.
    _, meta = load_tube(nav_tube)
    assert meta["action_noise"] == 0.1  # tube compute's default: the loop's sigma for reset starts
    assert main(["tube", "diagnose", str(nav_tube), "--resets", "50", "--episodes", "8", "--sigma", "1.0"]) == 0
    assert "hint: the tube bounds the expert with action noise 0.1, but the loop executes its actions with sigma " \
           "1: rebuild it with --action-noise 1" in capsys.readouterr().out


def test_compute_a_noisy_expert_tube_over_the_state(tmp_path, capsys):
    out = tmp_path / "state.npz"
    assert main([*NAV, "--action-noise", "0.1", "--space", "state", "--out", str(out)]) == 0
    tube, meta = load_tube(out)
    assert tube.coordinates == "state" and meta["variant"] == "state" and meta["action_noise"] == 0.1
    assert "N(0, 0.1^2) noise" in meta["claim"]
    assert main([*VDP, "--space", "state", "--out", str(tmp_path / "vdp.npz")]) == 2
    assert "--space and --action-noise apply to --env only" in capsys.readouterr().err
