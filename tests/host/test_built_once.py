"""A host run builds each algorithm's gate and parameters once; its cells only consume them."""

from conftest import TOY_ID, small_config


def test_a_host_run_builds_each_gate_and_its_parameters_once(monkeypatch, tmp_path):
    from tubedagger.experiments import load_results
    from tubedagger.host.experiment import HostRunSpec, plan, run_host_experiment
    from tubedagger.loop.algorithms import Algorithm

    built, original_params, original_gate = [], Algorithm.params, Algorithm.make_gate
    monkeypatch.setattr(Algorithm, "params", lambda self, **v: built.append(("params", self.name))
                        or original_params(self, **v))
    monkeypatch.setattr(Algorithm, "make_gate", lambda self, *a, **k: built.append(("gate", self.name))
                        or original_gate(self, *a, **k))
    spec = HostRunSpec(env_id=TOY_ID, expert="tubedagger.host.toy:point_mass_expert", algorithms=("distance", "bc"),
                       seeds=(0, 1), loop=small_config(iterations=1), terminated_is_failure=False)
    # The spec builds each gate that needs no tube while it checks its options, and each setting's parameters.
    assert sorted(built) == [("gate", "bc"), ("gate", "distance"), ("params", "bc"), ("params", "distance")]
    cells = plan(spec)
    assert [c.run_params for c in cells] == [spec.run_params("distance")[0]] * 2 + [spec.run_params("bc")[0]] * 2
    assert all(c.run_params is spec.run_params(c.algorithm)[0] for c in cells)
    store = run_host_experiment(spec, tmp_path / "run")
    assert sorted(built) == [("gate", "bc"), ("gate", "distance"), ("params", "bc"), ("params", "distance")]
    assert load_results(store.root)["cell_id"].nunique() == 4
