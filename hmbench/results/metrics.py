"""How predictions are scored: per-bin error, weighted mean error (WME), MAE, RMSE, Pearson r.

Everything here is in degrees per ``Δt`` (the paper's unit, Sec. 4.1); the runner converts
deg/s predictions with ``speed_deg_s * dt_s`` before scoring.

Convention: a non-finite prediction (NaN, inf: "cannot answer") is scored as 0, never
dropped, and counted against ``coverage``. Standard deviations are population ones
(``ddof=0``); the paper does not say which it used.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Bootstrap resamples are drawn in chunks of about this many indices, to bound memory.
_BOOTSTRAP_CHUNK = 1 << 21


@dataclass(frozen=True)
class BinError:
    """Absolute error of the pairs whose ground truth lies in ``[lo_deg, hi_deg)``.

    ``hi_deg`` is ``inf`` for the overflow bin. ``mae_deg`` and ``std_deg`` are NaN when
    ``count`` is 0.
    """

    lo_deg: float
    hi_deg: float
    count: int
    mae_deg: float
    std_deg: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe: NaN and inf become None."""
        return {"lo_deg": _to_json(self.lo_deg), "hi_deg": _to_json(self.hi_deg), "count": self.count,
                "mae_deg": _to_json(self.mae_deg), "std_deg": _to_json(self.std_deg)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BinError:
        return cls(lo_deg=float(d["lo_deg"]), hi_deg=_from_json(d["hi_deg"], math.inf), count=int(d["count"]),
                   mae_deg=_from_json(d["mae_deg"]), std_deg=_from_json(d["std_deg"]))


@dataclass(frozen=True)
class Scores:
    """The scores of one estimator on one dataset, in degrees per ``Δt``.

    Attributes:
        n: pairs scored.
        coverage: share of finite predictions, in [0, 1].
        wme_deg: weighted mean error: mean of the per-bin MAEs over the non-empty bins
            (overflow excluded); NaN when every bin is empty.
        wme_ci95_deg: (lo, hi) bootstrap 95% percentile interval of ``wme_deg``.
        nonempty_bins: bins (overflow excluded) that the WME averages over.
        mae_deg, rmse_deg: over all ``n`` pairs, overflow included.
        pearson_r: between truth and the scored predictions; NaN when undefined.
        per_bin: one ``BinError`` per pair of consecutive bin edges.
        overflow: the pairs at or above the last edge; reported, not in the WME.
    """

    n: int
    coverage: float
    wme_deg: float
    wme_ci95_deg: tuple[float, float]
    nonempty_bins: int
    mae_deg: float
    rmse_deg: float
    pearson_r: float
    per_bin: list[BinError]
    overflow: BinError

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe: NaN and inf become None."""
        return {
            "n": self.n,
            "coverage": _to_json(self.coverage),
            "wme_deg": _to_json(self.wme_deg),
            "wme_ci95_deg": [_to_json(v) for v in self.wme_ci95_deg],
            "nonempty_bins": self.nonempty_bins,
            "mae_deg": _to_json(self.mae_deg),
            "rmse_deg": _to_json(self.rmse_deg),
            "pearson_r": _to_json(self.pearson_r),
            "per_bin": [b.to_dict() for b in self.per_bin],
            "overflow": self.overflow.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Scores:
        """Inverse of ``to_dict``; keys it does not know (such as ``axis``) are ignored."""
        lo, hi = d["wme_ci95_deg"]
        return cls(
            n=int(d["n"]),
            coverage=_from_json(d["coverage"]),
            wme_deg=_from_json(d["wme_deg"]),
            wme_ci95_deg=(_from_json(lo), _from_json(hi)),
            nonempty_bins=int(d["nonempty_bins"]),
            mae_deg=_from_json(d["mae_deg"]),
            rmse_deg=_from_json(d["rmse_deg"]),
            pearson_r=_from_json(d["pearson_r"]),
            per_bin=[BinError.from_dict(b) for b in d["per_bin"]],
            overflow=BinError.from_dict(d["overflow"]),
        )


def score(truth_deg: np.ndarray, pred_deg: np.ndarray, bin_edges_deg: Sequence[float], *,
          seed: int = 0, n_boot: int = 1000) -> Scores:
    """Score predictions against ground truth the way the paper's Table 1 does.

    Args:
        truth_deg: (N,) float, ground-truth speed in degrees per Δt; finite, >= the first edge.
        pred_deg: (N,) float, predicted speed in degrees per Δt; non-finite means "cannot
            answer" and is scored as 0.
        bin_edges_deg: increasing edges; bin i is ``[edges[i], edges[i+1])``, and pairs at
            or above the last edge form the overflow bin.
        seed: seed of the bootstrap.
        n_boot: bootstrap resamples; 0 gives a (NaN, NaN) interval.

    The bootstrap is stratified: each resample redraws, with replacement, as many pairs
    from each bin as it holds, so every resample has the same non-empty bins and the
    interval reflects the spread of the per-bin means, not chance bin membership.

    Raises:
        ValueError: mismatched shapes, no pairs, non-finite truth or truth below the first edge.
    """
    truth = np.asarray(truth_deg, dtype=np.float64)
    pred = np.asarray(pred_deg, dtype=np.float64)
    edges = np.asarray(bin_edges_deg, dtype=np.float64)
    if truth.ndim != 1 or truth.shape != pred.shape:
        raise ValueError(f"truth and predictions must be (N,) arrays of one length, got {truth.shape} and {pred.shape}")
    if truth.size == 0:
        raise ValueError("no pairs to score")
    if edges.ndim != 1 or edges.size < 2 or np.any(np.diff(edges) <= 0):
        raise ValueError(f"bin edges must be increasing with at least two edges, got {list(bin_edges_deg)}")
    if not np.all(np.isfinite(truth)):
        raise ValueError(f"ground truth has {int(np.sum(~np.isfinite(truth)))} non-finite value(s)")
    if np.any(truth < edges[0]):
        raise ValueError(f"ground truth below the first bin edge {edges[0]:g}: min {truth.min():g}")
    if n_boot < 0:
        raise ValueError(f"n_boot must be >= 0, got {n_boot}")

    finite = np.isfinite(pred)
    errors = np.abs(np.where(finite, pred, 0.0) - truth)
    return score_errors(truth, errors, edges, coverage=float(finite.mean()),
                        pearson=pearson_r(truth, np.where(finite, pred, 0.0)), seed=seed, n_boot=n_boot)


def score_errors(truth_deg: np.ndarray, errors_deg: np.ndarray, bin_edges_deg: Sequence[float] | np.ndarray, *,
                 coverage: float, pearson: float, seed: int = 0, n_boot: int = 1000) -> Scores:
    """``Scores`` of absolute errors already computed (what ``score`` does once NaN is scored as 0).

    A learned estimator's mean over its seeds is scored this way: its errors are the seeds'
    errors averaged pair by pair, so its WME, MAE and per-bin means are the means of theirs.

    Args:
        truth_deg: (N,) float, ground-truth speed in degrees per Δt, as ``score`` checks it.
        errors_deg: (N,) float, finite absolute errors in degrees per Δt.
        bin_edges_deg: increasing edges, as for ``score``.
        coverage, pearson: recorded as given (they are not functions of the errors).
        seed, n_boot: of the stratified bootstrap, as for ``score``.
    """
    truth = np.asarray(truth_deg, dtype=np.float64)
    errors = np.asarray(errors_deg, dtype=np.float64)
    edges = np.asarray(bin_edges_deg, dtype=np.float64)
    n_bins = edges.size - 1
    index = bin_index(truth, edges)
    counts = np.bincount(index, minlength=n_bins + 1)
    sums = np.bincount(index, weights=errors, minlength=n_bins + 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = sums / counts
        stds = np.sqrt(np.bincount(index, weights=(errors - means[index]) ** 2, minlength=n_bins + 1) / counts)

    bins = [BinError(float(edges[i]), float(edges[i + 1]) if i < n_bins else math.inf,
                     int(counts[i]), float(means[i]), float(stds[i])) for i in range(n_bins + 1)]
    nonempty = counts[:n_bins] > 0
    wme = float(means[:n_bins][nonempty].mean()) if nonempty.any() else math.nan
    return Scores(
        n=int(truth.size),
        coverage=float(coverage),
        wme_deg=wme,
        wme_ci95_deg=_bootstrap_wme_ci95(errors, index, n_bins, seed, n_boot),
        nonempty_bins=int(nonempty.sum()),
        mae_deg=float(errors.mean()),
        rmse_deg=float(np.sqrt(np.mean(errors**2))),
        pearson_r=float(pearson),
        per_bin=bins[:n_bins],
        overflow=bins[n_bins],
    )


def bin_index(truth_deg: np.ndarray, bin_edges_deg: Sequence[float] | np.ndarray) -> np.ndarray:
    """(N,) int: each pair's bin, 0 to len(edges) - 2, and len(edges) - 1 for the overflow."""
    return np.searchsorted(np.asarray(bin_edges_deg, dtype=np.float64), truth_deg, side="right") - 1


def _bootstrap_wme_ci95(errors: np.ndarray, index: np.ndarray, n_bins: int, seed: int,
                        n_boot: int) -> tuple[float, float]:
    """Stratified percentile bootstrap of the WME; see ``score``."""
    wmes = bootstrap_wmes(errors[None, :], index, n_bins, seed, n_boot)
    if wmes is None:
        return (math.nan, math.nan)
    lo, hi = np.percentile(wmes[0], [2.5, 97.5])
    return (float(lo), float(hi))


def bootstrap_wmes(errors: np.ndarray, index: np.ndarray, n_bins: int, seed: int, n_boot: int) -> np.ndarray | None:
    """The WME of each row of ``errors`` in each of ``n_boot`` stratified resamples of the pairs.

    Every row is resampled with the same pair indices (each resample redraws, with
    replacement, as many pairs from each bin as it holds), so the difference of two rows'
    WMEs in one resample is a paired bootstrap draw of their difference (``paired``). One
    row draws exactly what ``score``'s interval draws with the same seed.

    Args:
        errors: (R, N) float absolute errors, degrees per Δt: R estimators on the same N pairs.
        index: (N,) int bin of each pair (``bin_index``); the overflow (``n_bins``) is left out.
        n_bins: bins below the last edge.
        seed, n_boot: the bootstrap's seed and resamples.

    Returns:
        (R, n_boot) float64, or None when ``n_boot`` is 0 or every bin is empty.
    """
    groups = [np.flatnonzero(index == i) for i in range(n_bins)]
    groups = [g for g in groups if g.size]
    if n_boot == 0 or not groups:
        return None
    rng = np.random.default_rng(seed)
    bin_means = np.empty((errors.shape[0], len(groups), n_boot))
    for column, members in enumerate(groups):
        rows = errors[:, members]
        chunk = max(1, _BOOTSTRAP_CHUNK // members.size)
        for start in range(0, n_boot, chunk):
            stop = min(n_boot, start + chunk)
            draws = rng.integers(0, members.size, size=(stop - start, members.size))
            for r in range(rows.shape[0]):
                bin_means[r, column, start:stop] = rows[r][draws].mean(axis=1)
    result: np.ndarray = bin_means.mean(axis=1)
    return result


def pearson_r(x: np.ndarray, y: np.ndarray) -> float:
    """Pearson correlation of (N,) arrays; NaN when either is constant (or N < 2)."""
    dx, dy = x - x.mean(), y - y.mean()
    denom = math.sqrt(float(np.dot(dx, dx)) * float(np.dot(dy, dy)))
    return float(np.dot(dx, dy)) / denom if denom > 0 else math.nan


def axis_errors(truth_omega_deg: np.ndarray, pred_omega_deg: np.ndarray, *,
                min_norm_deg: float = 0.5) -> dict[str, Any]:
    """Per-axis and direction errors for estimators that recover the 3D angular velocity.

    Args:
        truth_omega_deg: (N, 3) float, rotation in degrees per Δt about the camera axes
            x, y, z (see ``Pair.angular_velocity`` for the convention); finite.
        pred_omega_deg: (N, 3) float, the estimate, same convention. A row with any
            non-finite value is scored as the zero vector for the per-axis MAE and left out
            of the direction error.
        min_norm_deg: the direction error covers pairs where both vectors are longer than
            this (degrees per Δt): the axis of a near-zero rotation is noise.

    Returns:
        JSON-safe dict: ``mae_x_deg``, ``mae_y_deg``, ``mae_z_deg``; ``direction_error_deg``
        (mean angle between the two rotation axes, None when no pair qualifies);
        ``direction_pairs`` (pairs it averages over); ``nonfinite_pairs`` (rows of
        ``pred_omega_deg`` that were not finite); ``min_norm_deg``.
    """
    truth = np.asarray(truth_omega_deg, dtype=np.float64)
    pred = np.asarray(pred_omega_deg, dtype=np.float64)
    if truth.ndim != 2 or truth.shape[1:] != (3,) or truth.shape != pred.shape:
        raise ValueError(f"angular velocities must be (N, 3) arrays of one length, got {truth.shape} and {pred.shape}")
    if truth.shape[0] == 0:
        raise ValueError("no pairs to score")
    if not np.all(np.isfinite(truth)):
        raise ValueError("ground-truth angular velocity has non-finite values")
    finite_rows = np.all(np.isfinite(pred), axis=1)
    pred = np.where(finite_rows[:, None], pred, 0.0)
    mae = np.abs(pred - truth).mean(axis=0)

    usable = (finite_rows & (np.linalg.norm(truth, axis=1) > min_norm_deg)
              & (np.linalg.norm(pred, axis=1) > min_norm_deg))
    t, p = truth[usable], pred[usable]
    # atan2(|a x b|, a . b) stays accurate for small and near-180 degree angles.
    angles_deg = np.degrees(np.arctan2(np.linalg.norm(np.cross(t, p), axis=1), np.sum(t * p, axis=1)))
    return {
        "mae_x_deg": float(mae[0]),
        "mae_y_deg": float(mae[1]),
        "mae_z_deg": float(mae[2]),
        "direction_error_deg": float(angles_deg.mean()) if angles_deg.size else None,
        "direction_pairs": int(usable.sum()),
        "nonfinite_pairs": int((~finite_rows).sum()),
        "min_norm_deg": float(min_norm_deg),
    }


def _to_json(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def _from_json(value: float | None, missing: float = math.nan) -> float:
    return missing if value is None else float(value)
