"""The order statistic a tube's claim needs, and how its confidence is said (numpy/scipy, no jax).

A tube claims "P(a fresh score <= q) >= 1 - gamma, at confidence 1 - delta"
for i.i.d. scores (a trajectory's distance at one step, or its joint score
over all steps). With N counted scores, their k-th smallest S_(k) has
coverage F(S_(k)) ~ Beta(k, N - k + 1), so

    P(F(S_(k)) < 1 - gamma) = P(Binomial(N, 1 - gamma) >= k)  =: miss(k).

The claim holds at confidence 1 - delta for the smallest k with miss(k) <=
delta (`claim_rank`): for gamma 0.2, delta 1e-3 and N = 512 the 438th
smallest, where the largest (k = N, miss = 0.8^512) covers ~99.8% of
trajectories. With too few samples for any k, k = N and miss = (1 -
gamma)^N (the tube then does not converge).

Quantile rules (`GoTubeConfig.quantile`): "claim" takes S_(k), "max" the
largest score (the tube before this rule existed; its claim is the same,
its radius wider).
"""

from __future__ import annotations

import math

import numpy as np

from tubedagger.tube.config import QUANTILES


def claim_rank(samples: int, gamma: float, delta: float) -> tuple[int, float]:
    """(k, miss): the smallest k with P(Binomial(samples, 1 - gamma) >= k) <= delta, and that probability.

    Too few samples for any k: (samples, (1 - gamma)^samples), the maximum and its own miss probability.
    """
    from scipy.stats import binom

    if not (isinstance(samples, (int, np.integer)) and samples >= 1):
        raise ValueError(f"samples = {samples!r}; allowed: an integer >= 1")
    ks = np.arange(1, samples + 1)
    miss = binom.sf(ks - 1, samples, 1.0 - gamma)  # P(Binomial >= k), exact in the tail
    ok = np.flatnonzero(miss <= delta)
    if ok.size == 0:
        return int(samples), float(math.exp(samples * math.log1p(-gamma)))
    return int(ks[ok[0]]), float(miss[ok[0]])


def rank_for(rule: str, samples: int, gamma: float, delta: float) -> tuple[int, float]:
    """(k, miss) of a quantile rule: "claim" -> `claim_rank`, "max" -> (samples, (1 - gamma)^samples)."""
    if rule == "claim":
        return claim_rank(samples, gamma, delta)
    if rule == "max":
        return int(samples), float(math.exp(samples * math.log1p(-gamma)))
    raise ValueError(f"quantile = {rule!r}; allowed: {', '.join(QUANTILES)}")


def kth_smallest(scores, k: int) -> np.ndarray:
    """The k-th smallest (1-based) of `scores` (N, ...) along axis 0 -> (...)."""
    scores = np.asarray(scores, np.float64)
    return np.partition(scores, k - 1, axis=0)[k - 1]


def confidence_words(miss: float) -> str:
    """The confidence 1 - miss in words that never round to certainty: '0.99903' or '1 - 1.1e-50'."""
    miss = float(miss)
    if miss >= 5e-7:
        return f"{1.0 - miss:.6g}"
    if miss <= 0.0:
        return "1 - (less than 1e-300)"
    return f"1 - {miss:.2g}"


def rank_words(k: int, samples: int, gamma: float, delta: float, rule: str) -> str:
    """'the 438th smallest of 512 scores (gamma 0.2, delta 0.001)' or 'the largest of 512 scores (...)'."""
    which = "the largest" if k == samples else f"the {_ordinal(k)} smallest"
    return f"{which} of {samples} counted scores (quantile {rule!r}, gamma {gamma:g}, delta {delta:g})"


def _ordinal(k: int) -> str:
    suffix = "th" if 10 <= k % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(k % 10, "th")
    return f"{k}{suffix}"
