"""The order statistic a claim needs (`tube.order`): hand-checked ranks, exact miss probabilities, words."""

import math

import numpy as np
import pytest
import scipy.stats

from tubedagger.tube.order import claim_rank, confidence_words, kth_smallest, rank_for, rank_words


def test_the_claim_rank_for_the_papers_settings_is_the_438th_of_512():
    k, miss = claim_rank(512, 0.2, 1e-3)
    assert k == 438
    assert miss == pytest.approx(scipy.stats.binom.sf(437, 512, 0.8), rel=1e-12) and miss <= 1e-3
    assert scipy.stats.binom.sf(436, 512, 0.8) > 1e-3  # k - 1 would not carry the claim: k is the smallest


@pytest.mark.parametrize("samples, gamma, delta", [(31, 0.2, 1e-3), (64, 0.1, 1e-2), (2000, 0.05, 1e-6)])
def test_the_claim_rank_is_the_smallest_index_whose_miss_is_at_most_delta(samples, gamma, delta):
    k, miss = claim_rank(samples, gamma, delta)
    misses = [scipy.stats.binom.sf(j - 1, samples, 1 - gamma) for j in range(1, samples + 1)]
    assert k == 1 + next(j for j, m in enumerate(misses) if m <= delta)
    assert miss == pytest.approx(misses[k - 1], rel=1e-9)


def test_too_few_samples_fall_back_to_the_maximum_and_its_own_miss():
    assert claim_rank(6, 0.2, 1e-3) == (6, pytest.approx(0.8 ** 6))
    assert rank_for("max", 512, 0.2, 1e-3) == (512, pytest.approx(math.exp(512 * math.log(0.8))))
    with pytest.raises(ValueError, match="quantile = 'median'; allowed: claim, max"):
        rank_for("median", 512, 0.2, 1e-3)


def test_the_claim_ranks_coverage_is_its_beta_law():
    """Over many sample sets, the k-th smallest of N uniforms falls below 1 - gamma with the stated miss."""
    rng = np.random.default_rng(0)
    samples, gamma, delta = 60, 0.2, 0.05
    k, miss = claim_rank(samples, gamma, delta)
    below = np.mean(kth_smallest(rng.uniform(size=(samples, 20000)), k) < 1 - gamma)
    assert abs(below - miss) < 4 * math.sqrt(miss * (1 - miss) / 20000)


def test_kth_smallest_per_column():
    scores = np.array([[3.0, 1.0], [1.0, 5.0], [2.0, 4.0]])
    np.testing.assert_array_equal(kth_smallest(scores, 2), [2.0, 4.0])


def test_confidence_never_rounds_to_certainty():
    assert confidence_words(7.07e-4) == "0.999293"
    assert confidence_words(0.8 ** 512) == "1 - 2.4e-50"
    assert "1 - " in confidence_words(0.0)
    assert rank_words(438, 512, 0.2, 1e-3, "claim").startswith("the 438th smallest of 512")
    assert rank_words(512, 512, 0.2, 1e-3, "max").startswith("the largest of 512")
