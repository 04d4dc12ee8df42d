"""Pictures of the synthetic data: a montage of sample pairs and the ground-truth speed histogram.

Uses matplotlib's Agg canvas directly, so importing this module never changes the
process's matplotlib backend.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from hmbench.errors import HmbenchError
from hmbench.protocol import PAPER_BIN_COUNTS, Protocol
from hmbench_datasets.synthetic.dataset import SyntheticDataset


def flow_to_rgb(flow: np.ndarray, max_px: float | None = None) -> np.ndarray:
    """(H, W, 3) uint8 RGB colour coding of (H, W, 2) float32 flow.

    Hue is the direction, saturation the magnitude relative to ``max_px`` (default: the
    largest magnitude), white is no motion (the usual optical-flow colour wheel).
    """
    dx, dy = flow[..., 0], flow[..., 1]
    magnitude = np.hypot(dx, dy)
    scale = float(max_px) if max_px else max(float(magnitude.max()), 1e-6)
    hsv = np.zeros(flow.shape[:2] + (3,), np.uint8)
    hsv[..., 0] = ((np.degrees(np.arctan2(dy, dx)) % 360.0) / 2.0).astype(np.uint8)
    hsv[..., 1] = np.clip(magnitude / scale * 255.0, 0, 255).astype(np.uint8)
    hsv[..., 2] = 255
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


def write_montage(dataset: SyntheticDataset, split: str, out_png: str | Path, protocol: Protocol,
                  n_pairs: int = 6) -> Path:
    """A PNG of ``n_pairs`` sample pairs, one per column, from slow to fast.

    Rows: first frame, second frame, the exact flow (colour-coded, scaled to its largest
    visible magnitude), the hand mask (red) and occlusions (blue) over the dimmed first
    frame. Pairs are picked at evenly spread
    speeds (about 1° to 45° per Δt) and rendered on their own.
    """
    if not 1 <= n_pairs <= 24:
        raise HmbenchError(f"n_pairs must be between 1 and 24, got {n_pairs}")
    speeds = dataset.truths(split, protocol)
    if len(speeds) == 0:
        raise HmbenchError(f"split {split!r} has no pairs under this protocol")
    deg_per_dt = protocol.frame_step / dataset.settings.fps
    targets = np.linspace(1.0, min(45.0, float(speeds.max() * deg_per_dt)), n_pairs)
    picks = [int(np.argmin(np.abs(speeds * deg_per_dt - target))) for target in targets]
    pairs = [dataset.pair(split, protocol, index) for index in picks]
    figure = Figure(figsize=(1.9 * n_pairs, 1.9 * 4 + 0.4), dpi=110)
    canvas = FigureCanvasAgg(figure)
    axes = figure.subplots(4, n_pairs, squeeze=False)
    for col, pair in enumerate(pairs):
        overlay = (pair.first * 0.45).astype(np.uint8)
        overlay[pair.truth_extra["occlusion_mask"]] = (40, 90, 230)
        overlay[pair.truth_extra["hand_mask"]] = (230, 40, 40)
        flow = pair.truth_extra["flow"]
        magnitude = np.hypot(flow[..., 0], flow[..., 1])
        visible = ~pair.truth_extra["occlusion_mask"]
        peak = float(magnitude[visible].max()) if visible.any() else float(magnitude.max())
        images = (pair.first, pair.second, flow_to_rgb(flow, max(peak, 1e-3)), overlay)
        for row, image in enumerate(images):
            ax = axes[row, col]
            ax.imshow(image, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
        assert pair.truth is not None  # the synthetic dataset gives every pair its truth
        axes[0, col].set_title(f"{pair.truth * deg_per_dt:.1f}° per Δt", fontsize=9)
        axes[2, col].set_xlabel(f"max {peak:.1f} px", fontsize=8)
    for row, label in enumerate(("first", "second", "flow", "hands / occl.")):
        axes[row, 0].set_ylabel(label, fontsize=9)
    figure.suptitle(f"{dataset.label} {split}: pairs {protocol.frame_step} frames apart", fontsize=10)
    figure.tight_layout()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    canvas.print_png(str(out))
    return out


def write_speed_histogram(dataset: SyntheticDataset, split: str, out_png: str | Path, protocol: Protocol,
                          limit: int | None = None) -> Path:
    """The paper's Figure 2(a) for this split: ground-truth speed in degrees per Δt, 5° bins.

    The paper's Table 1 counts, scaled to the same number of pairs, are drawn for
    comparison (they are for Δt = 5 frames at 30 fps).
    """
    speeds = dataset.truths(split, protocol, limit)
    if len(speeds) == 0:
        raise HmbenchError(f"split {split!r} has no pairs under this protocol and limit")
    per_dt = speeds * protocol.frame_step / dataset.settings.fps
    top = max(55.0, float(np.ceil(per_dt.max() / 5.0) * 5.0))
    edges = np.arange(0.0, top + 5.0, 5.0)
    counts, _ = np.histogram(per_dt, bins=edges)
    figure = Figure(figsize=(6.4, 3.8), dpi=110)
    canvas = FigureCanvasAgg(figure)
    ax = figure.subplots()
    ax.bar(edges[:-1], counts, width=5.0, align="edge", color="#4c72b0", edgecolor="white", label=dataset.label)
    paper = np.array(PAPER_BIN_COUNTS, float) * len(per_dt) / sum(PAPER_BIN_COUNTS)
    ax.step(np.arange(0, 55, 5), np.append(paper, paper[-1]), where="post", color="#dd8452", lw=1.8,
            label="paper Table 1 (scaled)")
    ax.set_yscale("log")
    ax.set_xlabel(f"ground-truth head speed, degrees per Δt ({protocol.frame_step} frames)")
    ax.set_ylabel("pairs")
    ax.set_title(f"{dataset.label} {split}: {len(per_dt)} pairs, max {speeds.max():.0f} deg/s", fontsize=10)
    ax.legend(fontsize=8)
    figure.tight_layout()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    canvas.print_png(str(out))
    return out
