"""An example hmbench plugin: a (deliberately naive) frame-difference estimator.

Install it next to hmbench with ``pip install -e examples/frame-diff-plugin`` and it appears
in ``hmbench list`` and ``hmbench run --estimators all``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

import hmbench

if TYPE_CHECKING:
    from hmbench.hookspecs import Register


class FrameDiff(hmbench.Estimator):
    """Mean absolute grey-level difference between the frames, per second (not calibrated)."""

    name = "frame-diff"
    options = ()  # it takes none: --option frame-diff.KEY=VALUE is refused before a run (docs/options.md)

    def estimate(self, pair: hmbench.Pair) -> float:
        diff = np.abs(pair.first.astype(float) - pair.second.astype(float)).mean()
        return diff / pair.dt


@hmbench.hookimpl
def register_estimators(register: Register) -> None:
    register(FrameDiff)
