"""Chance levels of the mirror judge: how often a response that knows nothing of the observation
is judged egocentric or effect-based, and how surprising a count is against that rate.

The null response is drawn uniformly from our repertoire: action uniform over
execution.REPERTOIRE, angle uniform on the circle. Its rates are computed through the SAME
`execution.verdict` the study uses, on a regular grid of CHANCE_ANGLES angles per action (a
quadrature of the uniform angle, exact to 360 / CHANCE_ANGLES degrees), so any change of the
verdict's rules (tolerance, ties, overlapping expected responses) is reflected in the rate.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from dmbn_jax.mirror import execution
from dmbn_jax.mirror.execution import Response

CHANCE_ANGLES = 3600  # per action: a 0.1-degree grid of the uniform angle


def chance_rates(expected: Mapping[str, Response]) -> dict[str, float]:
    """verdict -> the rate at which a uniformly random repertoire response (action x angle) is
    given that verdict against `expected` (execution.expected_responses)."""
    angles = (np.arange(CHANCE_ANGLES) + 0.5) * (2 * math.pi / CHANCE_ANGLES) - math.pi
    counts = dict.fromkeys(execution.VERDICTS, 0)
    for action in execution.REPERTOIRE:
        for theta in angles:
            counts[execution.verdict(Response(action, float(theta)), expected)] += 1
    total = CHANCE_ANGLES * len(execution.REPERTOIRE)
    return {k: v / total for k, v in counts.items()}


def binomial_tail(k: int, n: int, p: float) -> float:
    """One-sided p-value P(X >= k) for X ~ Binomial(n, p) (1.0 for k <= 0)."""
    if n < 0 or not 0.0 <= p <= 1.0:
        raise ValueError(f"binomial_tail needs n >= 0 and 0 <= p <= 1, got n={n}, p={p}")
    if k <= 0:
        return 1.0
    if k > n:
        return 0.0
    tail = sum(math.comb(n, i) * p**i * (1.0 - p) ** (n - i) for i in range(k, n + 1))
    return float(min(tail, 1.0))
