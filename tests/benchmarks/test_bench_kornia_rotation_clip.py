"""Pairs per second of ``kornia-rotation-clip`` at 128x128, next to a bare DIS loop over the same frames.

64 consecutive pairs (stride 1, Δt = 5) of the synthetic lab's test split, with their
clips, one batch: 68 distinct frame-to-frame steps. ``dis-loop`` is OpenCV DIS (the
estimator's flow, ``hmbench.flow.dense_flow``) once per step and nothing else, the floor
under any estimator that computes one flow per step. Target (the issue's): >= 100 pairs/s
for the estimator; the two are timed in the same benchmark run, so their ratio compares.
With ``--benchmark-disable`` each runs once, as a correctness check.
"""

import numpy as np
import pytest

from hmbench import flow as hflow
from hmbench.protocol import PAPER
from hmbench_datasets.synthetic.dataset import SyntheticDataset
from hmbench_estimators.kornia_rotation_clip import KorniaRotationClipEstimator

N_PAIRS = 64
START = 3520  # a stretch of the test split with a fast head turn in it


@pytest.fixture(scope="module")
def pairs():
    ds = SyntheticDataset("lab")
    return [p.blind() for p in ds.pairs_range("test", PAPER, START, START + N_PAIRS, with_flow=False,
                                             with_clip=True)]


def _steps(pairs):
    seen = {}
    for p in pairs:
        for k in range(len(p.clip) - 1):
            seen.setdefault(p.clip.indices[k], (hflow.grey(p.clip[k]), hflow.grey(p.clip[k + 1])))
    return list(seen.values())


def test_bench_kornia_rotation_clip(benchmark, pairs):
    est = KorniaRotationClipEstimator()
    est.estimate_batch(pairs[:4])  # warm up the thread pool and DIS instances
    out = benchmark.pedantic(est.estimate_batch, args=(pairs,), rounds=3, warmup_rounds=0, iterations=1)
    assert out.shape == (N_PAIRS,) and np.mean(np.isfinite(out)) > 0.9


def test_bench_dis_loop(benchmark, pairs):
    steps = _steps(pairs)
    assert len(steps) == N_PAIRS + PAPER.frame_step - 1

    def loop():
        return [hflow.dense_flow(a, b, "dis") for a, b in steps]

    flows = benchmark.pedantic(loop, rounds=3, warmup_rounds=1, iterations=1)
    assert flows[0].shape == (128, 128, 2)
