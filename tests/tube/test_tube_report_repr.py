"""print(TubeReport) is one short line: its scalars and the arrays' shapes, never the arrays."""

import numpy as np

from tubedagger.tube.gotube import TubeReport


def test_tube_report_repr_is_short():
    horizon, dim = 1000, 27
    report = TubeReport(
        samples=8192, batches=16, coverage=np.full(horizon, 0.99912), converged=True, target=0.999,
        statement="joint", initial_set="reset", bound="order", order_confidence=0.99912, order_miss=0.00088,
        order_rank=6650, quantile="claim", delta=1e-3, joint_quantile=1.5, scale=np.linspace(1, 2, horizon),
        joint_scale="calibrated", per_step_radius=np.ones(horizon), joint_inflation=(1.4, 2.0), rollouts=9216, farthest=np.random.default_rng(0).normal(size=(horizon, dim)),
        compilations=3, seconds=12.34, gamma=0.2)
    text = repr(report)
    assert text == ("TubeReport(joint, order bound from reset, converged: bound 0.9991 (target 0.999), gamma 0.2, "
                    "8192 samples in 16 batches, 1000 steps, farthest (1000, 27), 12.3 s)")
    assert str(report) == text and "\n" not in text


def test_a_bound_prints_with_the_digits_that_show_its_gap_and_refusals_advise_only_what_helps():
    from tubedagger.experiments.expert_tube import not_converged_message
    from tubedagger.tube.gotube import bound_words

    assert bound_words("order", 0.99998, 0.99999, 0.2) == "confidence 0.99998 (needed 0.99999) of the claim P >= 0.8"
    assert bound_words("lipschitz", 0.5, 0.999, 0.2) == "Lipschitz coverage 0.5000 (target 0.9990)"
    order = not_converged_message({"bound": "order", "min_coverage": 0.99998, "target": 0.99999, "gamma": 0.2,
                                   "samples": 512})
    assert "reached confidence 0.99998 (needed 0.99999)" in order and "after 512 samples" in order
    assert "bound 'order'" not in order and "larger delta or gamma" in order
    lipschitz = not_converged_message({"bound": "lipschitz", "min_coverage": 0.5, "target": 0.999, "gamma": 0.2,
                                       "samples": 512})
    assert "use bound 'order'" in lipschitz and "Lipschitz coverage 0.5000 (target 0.9990)" in lipschitz
