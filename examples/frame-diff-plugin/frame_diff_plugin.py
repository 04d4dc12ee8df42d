"""An example hmbench plugin: a (deliberately naive) frame-difference estimator.

Install it next to hmbench with ``pip install -e examples/frame-diff-plugin`` and it appears
in ``hmbench list`` and ``hmbench run --estimators all``.
"""

import numpy as np

import hmbench


class FrameDiff(hmbench.Estimator):
    """Mean absolute grey-level difference between the frames, per second (not calibrated)."""

    name = "frame-diff"
    options = ()  # it takes none: --option frame-diff.KEY=VALUE is refused before a run (docs/options.md)

    def estimate(self, pair: hmbench.Pair) -> float:
        diff = np.abs(pair.first.astype(float) - pair.second.astype(float)).mean()
        return diff / pair.dt


@hmbench.hookimpl
def register_estimators(register):
    register(FrameDiff)
