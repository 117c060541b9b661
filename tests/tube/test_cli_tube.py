"""`tubedagger tube compute|show|plot|certify|check`, in process."""

import numpy as np
import pytest

from tubedagger.cli import main
from tubedagger.tube import ball_tube, load_tube, load_tube_extras, save_tube

VDP = ["tube", "compute", "--system", "van_der_pol", "--duration", "0.5", "--dt", "0.05", "--radius", "0.01",
       "--gamma", "0.1", "--batch-size", "64"]


@pytest.fixture(scope="module")
def vdp_tube(tmp_path_factory):
    path = tmp_path_factory.mktemp("tubes") / "vdp.npz"
    assert main([*VDP, "--out", str(path)]) == 0
    return path


def test_compute_writes_tube_metadata_and_extras(vdp_tube):
    tube, meta = load_tube(vdp_tube)
    assert tube.horizon == 11 and tube.dim == 2
    for key, value in {"system": "van_der_pol", "gamma": 0.1, "mu": 1.1, "r0": 0.01, "batch_size": 64,
                       "metric_type": "pca", "seed": 0, "bound": "lipschitz"}.items():
        assert meta[key] == value, key
    assert meta["samples"] >= 64 and meta["package_version"]
    extras = load_tube_extras(vdp_tube)
    assert extras["farthest"].shape == (11, 2) and extras["coverage"].shape == (11,)


def test_compute_refuses_to_overwrite(vdp_tube, capsys):
    assert main([*VDP, "--out", str(vdp_tube)]) == 2
    assert "already exists" in capsys.readouterr().err


def test_compute_env_tube_over_observations_and_actions(tmp_path, capsys):
    out = tmp_path / "nav.npz"
    code = main(["tube", "compute", "--env", "nav2d", "--horizon", "20", "--batch-size", "64", "--bound", "order",
                 "--with-action", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    tube, meta = load_tube(out, expect_env="nav2d", expect_dim=6)
    assert meta["coordinates"] == "observation+action" and len(meta["expert_hash"]) == 64


def test_env_or_system_exactly_one(tmp_path, capsys):
    assert main(["tube", "compute", "--env", "nav2d", "--system", "van_der_pol", "--out", str(tmp_path / "x.npz")]) == 2
    assert "exactly one" in capsys.readouterr().err
    assert main(["tube", "compute", "--env", "ant", "--out", str(tmp_path / "x.npz")]) == 2
    assert "--expert is required" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()


def test_show_prints_the_summary(vdp_tube, capsys):
    assert main(["tube", "show", str(vdp_tube)]) == 0
    out = capsys.readouterr().out
    assert "horizon 11 steps" in out and "gamma 0.1" in out and "radius" in out


def test_plot_writes_figures(vdp_tube, tmp_path, capsys):
    assert main(["tube", "plot", str(vdp_tube), "--out-dir", str(tmp_path)]) == 0
    for name in ("vdp-3d.png", "vdp-volume.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_nav2d_top_down(tmp_path, capsys):
    path = save_tube(ball_tube(np.arange(5.0), np.stack([np.linspace(4, 0, 5), np.zeros(5)], 1), 0.3),
                     tmp_path / "nav.npz", {"env": "nav2d"})
    assert main(["tube", "plot", str(path)]) == 0
    assert (tmp_path / "nav-nav2d.png").is_file()


def _pair(tmp_path, inner_radius, outer_radius):
    centers = np.zeros((4, 3))
    inner = save_tube(ball_tube(np.arange(4.0), centers, inner_radius), tmp_path / "inner.npz", {}, overwrite=True)
    outer = save_tube(ball_tube(np.arange(4.0), centers, outer_radius), tmp_path / "outer.npz", {}, overwrite=True)
    return str(inner), str(outer)


def test_certify_exit_code_follows_containment(tmp_path, capsys):
    assert main(["tube", "certify", *_pair(tmp_path, 0.5, 1.0)]) == 0
    assert "4 contained; contained" in capsys.readouterr().out
    assert main(["tube", "certify", *_pair(tmp_path, 1.0, 0.5), "--per-step"]) == 1
    out = capsys.readouterr().out
    assert "first violation at step 0" in out and "step 3: NOT inside" in out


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
    assert "nav2d walls" in capsys.readouterr().err
