"""Inference pairs/s of the learned estimators through ``estimate_batch``, at 128x128.

Targets on the 2-core reference machine for the five VGG estimators: ``cpu`` profile >= 200
pairs/s, ``paper`` profile >= 12 pairs/s, every variant (late fusion runs two streams, so it
has the least margin). The four FlowNet⁺ estimators share one network (FlowNet⁺ on both
frames, no flow computed outside it), so ``flownet-last`` stands for all of them: ``cpu``
>= 100 pairs/s, ``paper`` (full-width FlowNetS) >= 2 pairs/s.
Checked on the fastest round when benchmarks are enabled (``make bench``); a machine busy
with other work can miss them (measured idle: 410-1570 pairs/s for the cpu profile, 26-56
for the paper profile, torch on 2 threads).
Inference time does not depend on the weights, so the networks are freshly initialised.

``extra_info`` says where the time goes: ``flow_ms_per_pair`` (the shared DIS flow and
resizing, ``inputs.raw_parts``) and ``net_ms_per_pair`` (the network alone), plus the torch
thread count. With ``--benchmark-disable`` each runs once on a few pairs, as a check.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch

from hmbench_estimators.cnn import estimators, inputs
from hmbench_estimators.cnn.flownet_estimators import FlowNetLast
from tests.helpers_images import random_pairs

TARGET_PAIRS_S = {"cpu": 200.0, "paper": 12.0}
FLOWNET_TARGET_PAIRS_S = {"cpu": 100.0, "paper": 2.0}
PAIRS = {"cpu": 128, "paper": 32}
QUICK_PAIRS = 4
VARIANTS = [estimators.VggFlow, estimators.VggFlowVisual, estimators.VggFlowVisualLate,
            estimators.VggFlowDoubleVisual, estimators.VggDoubleVisual, FlowNetLast]


@pytest.fixture(scope="module")
def all_pairs():
    return [p.blind() for p in random_pairs(max(PAIRS.values()), max_deg_per_dt=15.0, seed=31)]


def _ready(cls, profile):
    est = cls(profile=profile)
    torch.manual_seed(0)
    est.model = est.build_model().eval()
    est.scale_deg_per_dt = 90.0
    return est


def _best_s(fn, repeats=3):
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


@pytest.mark.parametrize("profile", ["cpu", "paper"])
@pytest.mark.parametrize("cls", VARIANTS, ids=[c.name for c in VARIANTS])
def test_bench_cnn_estimate_batch(benchmark, cls, profile, all_pairs):
    est = _ready(cls, profile)
    pairs = all_pairs[:PAIRS[profile] if benchmark.enabled else QUICK_PAIRS]
    pred = benchmark.pedantic(est.estimate_batch, args=(pairs,), rounds=3, warmup_rounds=1, iterations=1)
    assert pred.shape == (len(pairs),) and pred.dtype == np.float64
    assert np.all((pred >= 0) & (pred <= est.scale_deg_per_dt / pairs[0].dt))
    if not benchmark.enabled:
        return
    n = len(pairs)
    pairs_s = n / benchmark.stats.stats.min
    raw = inputs.raw_parts(pairs, est.layout, est.profile.input_px)
    x = inputs.to_tensor(raw, est.layout)
    net = est._inference_model(torch.device("cpu"))
    with torch.inference_mode():
        net_s = _best_s(lambda: net(x))
    flow_s = _best_s(lambda: inputs.raw_parts(pairs, est.layout, est.profile.input_px))
    benchmark.extra_info.update(
        pairs_per_s=round(pairs_s, 1), pairs_per_s_mean=round(n / benchmark.stats.stats.mean, 1),
        flow_ms_per_pair=round(flow_s / n * 1e3, 2), net_ms_per_pair=round(net_s / n * 1e3, 2),
        torch_threads=torch.get_num_threads(), pairs=n)
    target = (FLOWNET_TARGET_PAIRS_S if cls is FlowNetLast else TARGET_PAIRS_S)[profile]
    assert pairs_s >= target, f"{cls.name} ({profile}): {pairs_s:.0f} pairs/s at 128x128, target {target:.0f}"
