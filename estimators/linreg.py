"""The paper's Linear Regression baseline: a line from the mode of flow magnitudes to head speed."""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from itertools import islice
from typing import Any

import numpy as np

from hmbench import flow
from hmbench.errors import HmbenchError
from hmbench.estimator import Estimator
from hmbench.option_schema import EstimatorOption
from hmbench.pair import Pair
from hmbench_estimators.paper_table1 import TABLE1
from hmbench_estimators.reference_rates import ReferenceRates

_FIT_CHUNK = 64


class LinearRegressionEstimator(ReferenceRates, Estimator):
    """Head speed from the mode of optical-flow magnitudes, through a fitted line (Sec. 4.2).

    Per pair: dense flow (``hmbench.flow``), each pixel's displacement length rounded to a
    whole pixel, and the most frequent length, ``mode_px`` (the paper's footnote 1). The
    line ``deg_per_dt = slope_deg_per_px * mode_px + intercept_deg`` is fitted by least
    squares on the train split.

    Convention: both sides of the line are per ``Δt`` (the pair's own interval), not per
    second: ``mode_px`` is pixels moved between the two frames at the protocol's
    resolution, and the target is ``truth * dt`` degrees. So the line is the geometric
    pixels-to-degrees relation and stays valid if ``dt`` differs between datasets; the
    prediction in deg/s is ``max(0, line(mode_px)) / dt`` (a speed is never negative).

    Flow: DIS medium preset (``flow_method="dis"``). The paper used Sun et al.'s
    Classic+NL, which OpenCV lacks; of OpenCV's methods DIS medium has the lowest error on
    rotating 128x128 test scenes (``hmbench.flow``; docs/estimators/baselines.md).

    Args:
        flow_method: one of ``hmbench.flow.METHODS``.
    """

    name = "linreg"
    paper = TABLE1[name]
    version = "1"
    options = (EstimatorOption("flow_method", "dis", "dense optical flow whose magnitudes' mode is fitted",
                               type="str", choices=flow.METHODS),)

    def __init__(self, flow_method: str = "dis", **config: Any) -> None:
        _check_flow_method(flow_method)
        super().__init__(flow_method=flow_method, **config)
        self.flow_method = flow_method
        self.slope_deg_per_px: float | None = None
        self.intercept_deg: float | None = None
        self.n_train = 0

    @property
    def fitted(self) -> bool:
        return self.slope_deg_per_px is not None

    def modes_px(self, pairs: Sequence[Pair]) -> np.ndarray:
        """(B,) int64 mode of rounded flow magnitudes, pixels per Δt, for B pairs (frames of any sizes)."""
        modes = np.zeros(len(pairs), dtype=np.int64)
        for idx in _indices_by_frame_size(pairs):  # a batch of flows must share one size
            group = [pairs[i] for i in idx]
            flows = flow.pair_flow_batch([p.first for p in group], [p.second for p in group], self.flow_method)
            modes[idx] = flow.flow_magnitude_modes(flows)
        return modes

    def fit(self, train_pairs: Iterable[Pair]) -> None:
        """Least-squares line on the train split (streamed; memory O(number of distinct modes)).

        Raises:
            HmbenchError: a pair without finite ``truth``, no pairs, or fewer than two
                distinct modes (the line would be undetermined).
        """
        # Per distinct mode: count and sum of degrees per Δt. Enough for least squares.
        count: dict[int, int] = {}
        sum_deg: dict[int, float] = {}
        for chunk in _chunks(iter(train_pairs), _FIT_CHUNK):
            deg_per_dt = np.array([_truth(p) * p.dt for p in chunk], dtype=np.float64)
            for m, y in zip(self.modes_px(chunk).tolist(), deg_per_dt.tolist()):
                count[m] = count.get(m, 0) + 1
                sum_deg[m] = sum_deg.get(m, 0.0) + y
        n = sum(count.values())
        if n == 0:
            raise HmbenchError("linreg cannot be fitted on an empty train split",
                               hint="check that the dataset's train split has pairs (and --limit is not 0)")
        if len(count) < 2:
            only = next(iter(count))
            raise HmbenchError(
                f"linreg needs at least two distinct flow modes to fit a line; all {n} train pairs have mode {only} px",
                hint="fit on a train split with varied head motion")
        x = np.array(list(count), dtype=np.float64)
        c = np.array([count[m] for m in count], dtype=np.float64)
        s = np.array([sum_deg[m] for m in count], dtype=np.float64)
        x_mean = (c * x).sum() / n
        y_mean = s.sum() / n
        sxx = (c * (x - x_mean) ** 2).sum()
        sxy = ((x - x_mean) * (s - c * y_mean)).sum()
        self.slope_deg_per_px = float(sxy / sxx)
        self.intercept_deg = float(y_mean - self.slope_deg_per_px * x_mean)
        self.n_train = n

    def estimate(self, pair: Pair) -> float:
        return float(self.estimate_batch([pair])[0])

    def estimate_batch(self, pairs: Sequence[Pair]) -> np.ndarray:
        """(B,) float64 deg/s.

        Raises:
            HmbenchError: the estimator has not been fitted.
        """
        slope, intercept = self.slope_deg_per_px, self.intercept_deg  # set together (fit, set_state)
        if slope is None or intercept is None:
            raise HmbenchError("linreg has not been fitted",
                               hint="call fit() on a train split or set_state() with a saved state first "
                                    "(hmbench run does this for you)")
        if len(pairs) == 0:
            return np.zeros(0, dtype=np.float64)
        deg_per_dt = slope * self.modes_px(pairs).astype(np.float64) + intercept
        dt_s = np.array([p.dt for p in pairs], dtype=np.float64)
        return np.maximum(deg_per_dt, 0.0) / dt_s

    def state(self) -> dict[str, Any]:
        """The fitted line: ``slope_deg_per_px``, ``intercept_deg`` (per Δt), flow method, n."""
        if not self.fitted:
            return {}
        return {"flow_method": self.flow_method, "slope_deg_per_px": self.slope_deg_per_px,
                "intercept_deg": self.intercept_deg, "n_train": self.n_train}

    def set_state(self, state: dict[str, Any]) -> None:
        try:
            method = str(state["flow_method"])
            slope, intercept = float(state["slope_deg_per_px"]), float(state["intercept_deg"])
        except (KeyError, TypeError, ValueError) as e:
            raise HmbenchError(f"not a fitted linreg state: {e!r}",
                               hint="delete the cached state (see $HMBENCH_CACHE_DIR) and fit again") from e
        _check_flow_method(method)
        if not (np.isfinite(slope) and np.isfinite(intercept)):
            raise HmbenchError(f"linreg state has a non-finite line: slope {slope}, intercept {intercept}")
        self.flow_method = self.config["flow_method"] = method
        self.slope_deg_per_px, self.intercept_deg = slope, intercept
        self.n_train = int(state.get("n_train", 0))


def _check_flow_method(method: str) -> None:
    if method not in flow.METHODS:
        raise HmbenchError(f"unknown flow method {method!r} for linreg",
                           hint=f"choose one of {', '.join(flow.METHODS)}")


def _truth(pair: Pair) -> float:
    if pair.truth is None or not np.isfinite(pair.truth):
        raise HmbenchError(f"train pair {pair.pair_id or '?'} has no finite ground truth (truth={pair.truth})",
                           hint="linreg is fitted on pairs with known head speed")
    return float(pair.truth)


def _indices_by_frame_size(pairs: Sequence[Pair]) -> list[list[int]]:
    """Indices of ``pairs`` grouped by frame size (H, W), in order of first appearance."""
    groups: dict[tuple[int, ...], list[int]] = {}
    for i, p in enumerate(pairs):
        groups.setdefault(p.first.shape[:2], []).append(i)
    return list(groups.values())


def _chunks(it: Iterator[Pair], size: int) -> Iterator[list[Pair]]:
    while chunk := list(islice(it, size)):
        yield chunk
