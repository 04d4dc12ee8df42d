"""Where FlowNet⁺ looks (the paper's Figure 4c): flow magnitudes of ``flownet-only`` minus ``flownet-last``.

Both estimators' FlowNetS parts predict flow (``predict_flow2``, up-sampled to the input);
``flownet-last``'s is the pretrained FlowNetS unchanged, ``flownet-only``'s was trained for
speed. Per test pair the difference of their flow magnitudes (input pixels) is taken; the
heatmap is its mean over the split. "Suppressed" pixels are those where ``flownet-only``'s
magnitude is at least ``SUPPRESS_PX`` below ``flownet-last``'s; on datasets with hand masks
(``truth_extra["hand_mask"]``, the synthetic lab) the share of suppressed pixels on hands is
reported next to the share of all pixels on hands (what chance would give).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from hmbench.pair import Pair
from hmbench_estimators.cnn import inputs
from hmbench_estimators.cnn.flownet import FlowNetPlus, upsampled_flow_px
from hmbench_estimators.cnn.models import fused_for_inference

SUPPRESS_PX = 0.5


def flow_magnitudes_px(model: FlowNetPlus, pairs: list[Pair], size_px: int) -> np.ndarray:
    """(B, S, S) float32 magnitude of a FlowNet⁺'s FlowNetS flow at S = its net_px."""
    raw = inputs.raw_parts(pairs, inputs.DOUBLE_VISUAL, size_px)
    with torch.inference_mode():
        flow2 = model.eval().flow2(inputs.to_tensor(raw, inputs.DOUBLE_VISUAL))
        return torch.linalg.vector_norm(upsampled_flow_px(flow2, model.net_px), dim=1).numpy()


def flow_difference(only: FlowNetPlus, last: FlowNetPlus, pairs: Iterable[Pair], size_px: int,
                    batch: int = 32) -> dict[str, Any]:
    """Mean magnitude difference heatmap ((S, S) float64 px) and the hand statistics."""
    only, last = fused_for_inference(only), fused_for_inference(last)
    total, n, supp, supp_hand, hand_px, all_px = None, 0, 0, 0, 0, 0
    chunk: list[Pair] = []

    def flush() -> None:
        nonlocal total, n, supp, supp_hand, hand_px, all_px
        diff = flow_magnitudes_px(only, chunk, size_px) - flow_magnitudes_px(last, chunk, size_px)
        total = diff.sum(0, dtype=np.float64) if total is None else total + diff.sum(0, dtype=np.float64)
        n += len(chunk)
        for d, p in zip(diff, chunk):
            mask = (p.truth_extra or {}).get("hand_mask")
            if mask is None:
                continue
            hand = cv2.resize(np.asarray(mask, np.uint8), d.shape[::-1], interpolation=cv2.INTER_NEAREST) > 0
            s = d <= -SUPPRESS_PX
            supp += int(s.sum())
            supp_hand += int((s & hand).sum())
            hand_px += int(hand.sum())
            all_px += hand.size
        chunk.clear()

    for pair in pairs:
        chunk.append(pair)
        if len(chunk) == batch:
            flush()
    if chunk:
        flush()
    heat = total / max(n, 1) if total is not None else np.zeros((1, 1))
    return {"heatmap_px": heat, "pairs": n, "suppressed_px": supp,
            "suppressed_on_hands": supp_hand / supp if supp else None,
            "hand_area_share": hand_px / all_px if all_px else None}


def write_heatmap(heat: np.ndarray, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lim = float(np.abs(heat).max()) or 1.0
    fig, ax = plt.subplots(figsize=(5, 4.4))
    im = ax.imshow(heat, cmap="RdBu_r", vmin=-lim, vmax=lim)
    ax.set_title(title.replace("; ", "\n"), fontsize=8)
    ax.axis("off")
    fig.colorbar(im, ax=ax, label="mean |flow| only − last (px)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
