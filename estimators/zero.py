"""The trivial estimator: the head never moves."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hmbench.estimator import Estimator
from hmbench.pair import Pair
from hmbench_estimators.reference_rates import ReferenceRates


class ZeroEstimator(ReferenceRates, Estimator):
    """Always 0 deg/s.

    The paper's weighted mean error averages per-bin errors so that this estimator, which
    wins on plain accuracy because most head motion is slow, scores badly (Sec. 4.1).
    """

    name = "zero"
    version = "1"
    options = ()  # nothing to set

    def estimate(self, pair: Pair) -> float:
        return 0.0

    def estimate_batch(self, pairs: Sequence[Pair]) -> np.ndarray:
        """(B,) float64 zeros."""
        return np.zeros(len(pairs), dtype=np.float64)
