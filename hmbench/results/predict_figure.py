"""``hmbench predict --plot FILE.png``: head speed over time, one panel per source.

Each pair is drawn at the middle of its two frames' times. The sensor's truth, where the
source has one, is drawn over the estimate, with the Pearson r between them in the panel's
title; stretches where the estimator returned NaN are shaded, so a gap reads as "no
answer", never as a still head. Axes are in seconds and deg/s (not degrees per Δt: this
figure is about footage, not the benchmark's bins).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from hmbench.results import metrics
from hmbench.results.figures import save_png
from hmbench.results.store import PREDICT_TRUTH_COLUMN as TRUTH_COLUMN

_ESTIMATE_COLOUR, _TRUTH_COLOUR, _NAN_COLOUR = "#1f77b4", "#222222", "#d62728"
_PANEL_HEIGHT_IN, _WIDTH_IN = 2.8, 8.0


def pearson_r(x: np.ndarray, y: np.ndarray) -> float:
    """Pearson r of (N,) arrays over the pairs where both are finite (NaN as ``metrics`` gives it)."""
    ok = np.isfinite(x) & np.isfinite(y)
    return metrics.pearson_r(x[ok], y[ok]) if ok.sum() >= 2 else float("nan")


def nan_spans(t_s: np.ndarray, values: np.ndarray) -> list[tuple[float, float]]:
    """(start, end) times (s) of the runs of NaN in ``values`` (N,), half a step past each end."""
    missing = ~np.isfinite(values)
    if not missing.any():
        return []
    step = float(np.median(np.diff(t_s))) if t_s.size > 1 else 1.0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], missing.astype(np.int8), [0]])))
    return [(float(t_s[a]) - step / 2, float(t_s[b - 1]) + step / 2) for a, b in zip(edges[::2], edges[1::2])]


def speed_over_time(frame: pd.DataFrame, estimator: str) -> Figure:
    """The figure of predict's rows ``frame`` (columns as ``prediction.columns``), one panel per source."""
    sources = list(dict.fromkeys(frame["source"]))
    fig = Figure(figsize=(_WIDTH_IN, _PANEL_HEIGHT_IN * len(sources) + 0.4), layout="constrained")
    axes = fig.subplots(len(sources), 1, squeeze=False)[:, 0]
    for ax, source in zip(axes, sources):
        rows = frame[frame["source"] == source]
        t_s = ((rows["t0_s"] + rows["t1_s"]) / 2).to_numpy(dtype=float)
        speed = rows["speed_deg_s"].to_numpy(dtype=float)
        handles = []
        for a, b in nan_spans(t_s, speed):
            ax.axvspan(a, b, color=_NAN_COLOUR, alpha=0.15, linewidth=0)
        if not np.isfinite(speed).all():
            handles.append(Patch(color=_NAN_COLOUR, alpha=0.15, label="no estimate (NaN)"))
        handles.insert(0, ax.plot(t_s, speed, color=_ESTIMATE_COLOUR, linewidth=1.2, label=estimator)[0])
        title = f"{Path(str(source)).name}: {len(rows)} pairs"
        if TRUTH_COLUMN in rows and rows[TRUTH_COLUMN].notna().any():
            truth = rows[TRUTH_COLUMN].to_numpy(dtype=float)
            handles.insert(1, ax.plot(t_s, truth, color=_TRUTH_COLOUR, linewidth=1.0, linestyle="--",
                                      label="sensor (truth)")[0])
            r = pearson_r(speed, truth)
            title += f", Pearson r = {r:.3f} against the sensor" if np.isfinite(r) else ", with the sensor"
        ax.set_title(title, fontsize=10, loc="left")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("head speed (deg/s)")
        ax.set_ylim(bottom=0)
        if t_s.size:
            ax.set_xlim(float(np.nanmin(t_s)), float(np.nanmax(t_s)))
        ax.grid(True, alpha=0.3)
        ax.legend(handles=handles, loc="upper left", fontsize=8, frameon=False)
    return fig


def write_plot(frame: pd.DataFrame, estimator: str, path: Path) -> None:
    """Draw ``speed_over_time`` into the PNG ``path``, atomically."""
    save_png(speed_over_time(frame, estimator), Path(path))
