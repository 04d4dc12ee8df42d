"""Inference pairs/s of the four FlowNet⁺ estimators through ``estimate_batch``, at 128x128.

The four share one network (FlowNet⁺ on both frames, no flow computed outside it), so one
benchmark per profile stands for all of them. Targets on the 2-core reference machine:
``cpu`` >= 100 pairs/s, ``paper`` (full-width FlowNetS) >= 2 pairs/s, ``tiny`` >= 200.
With ``--benchmark-disable`` each runs once on a few pairs, as a check. Inference time does
not depend on the weights, so the networks are freshly initialised.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hmbench_estimators.cnn.flownet_estimators import FlowNetLast
from tests.helpers_images import random_pairs

TARGET_PAIRS_S = {"tiny": 200.0, "cpu": 100.0, "paper": 2.0}
PAIRS = {"tiny": 128, "cpu": 64, "paper": 8}
QUICK_PAIRS = 2


@pytest.fixture(scope="module")
def all_pairs():
    return [p.blind() for p in random_pairs(max(PAIRS.values()), max_deg_per_dt=15.0, seed=31)]


@pytest.mark.parametrize("profile", ["tiny", "cpu", "paper"])
def test_bench_flownet_estimate_batch(benchmark, profile, all_pairs):
    est = FlowNetLast(profile=profile)
    torch.manual_seed(0)
    est.model = est.build_model().eval()
    est.scale_deg_per_dt = 90.0
    pairs = all_pairs[:PAIRS[profile] if benchmark.enabled else QUICK_PAIRS]
    pred = benchmark.pedantic(est.estimate_batch, args=(pairs,), rounds=3, warmup_rounds=1, iterations=1)
    assert pred.shape == (len(pairs),) and pred.dtype == np.float64
    assert np.all((pred >= 0) & (pred <= est.scale_deg_per_dt / pairs[0].dt))
    if not benchmark.enabled:
        return
    pairs_s = len(pairs) / benchmark.stats.stats.min
    benchmark.extra_info.update(pairs_per_s=round(pairs_s, 1), torch_threads=torch.get_num_threads(),
                                pairs=len(pairs))
    assert pairs_s >= TARGET_PAIRS_S[profile], f"flownet ({profile}): {pairs_s:.0f} pairs/s, target {TARGET_PAIRS_S[profile]:.0f}"
