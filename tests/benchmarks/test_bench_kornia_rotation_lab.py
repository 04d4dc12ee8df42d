"""``kornia-rotation`` on synthetic lab pairs, timed against a bare DIS loop over the same frames.

The pairs: every 32nd pair of the synthetic lab's test split (275 of 8,797, at 128x128,
Δt = 5), in batches of 64 as a run hands them over. A systematic sample of the whole
split: it takes pairs from every sequence and every stretch of each (one pair a second
of video), so fast turns, textureless walls and hands, which set how many pairs the
large-motion retry and the roll refinement take, come in about their split's shares: 22 %
of the sample and 20 % of the split turn more than 5 degrees per Δt (7 and 6 % more
than 15), and the estimator's cost relative to the loop on it is close to the whole
split's (docs/estimators/kornia-rotation.md, "Speed").

``dis-loop`` is OpenCV DIS, medium preset (``hmbench.flow.dense_flow(grey_a, grey_b,
"dis")``, the estimator's first flow) once per pair on frames already grey, spread over
the same threads (``hmbench.threads.thread_map``) and nothing else: the floor under any
estimator that computes one flow per pair. Target (issue #19): the estimator costs at most
``TARGET_RATIO`` = 2.3 times the loop, both timed in this one test, round by round
(best round of each), so that load on a shared machine moves both. Checked only when
benchmarks are enabled; with ``--benchmark-disable`` the estimator runs once, as a
correctness check on the sample (coverage and median error, with margins).
"""

import time

import numpy as np
import pytest

from hmbench import flow as hflow
from hmbench import threads
from hmbench.protocol import PAPER
from hmbench_datasets.synthetic.dataset import SyntheticDataset
from hmbench_estimators.kornia_rotation import KorniaRotationEstimator

EVERY = 32
BATCH = 64
ROUNDS = 3
TARGET_RATIO = 2.3


@pytest.fixture(scope="module")
def lab_sample():
    ds = SyntheticDataset("lab")
    n = ds.count("test", PAPER)
    pairs = [p for start in range(0, n, EVERY) for p in ds.pairs_range("test", PAPER, start, start + 1,
                                                                         with_flow=False)]
    return pairs


def _dis_loop(greys):
    return threads.thread_map(lambda ab: hflow.dense_flow(ab[0], ab[1], "dis"), greys)


def test_bench_kornia_rotation_lab(benchmark, lab_sample):
    blind = [p.blind() for p in lab_sample]
    truth = np.array([p.truth * p.dt for p in lab_sample])  # degrees per Δt
    greys = [(hflow.grey(p.first), hflow.grey(p.second)) for p in blind]
    est = KorniaRotationEstimator()
    est.estimate_batch(blind[:4])  # warm up the thread pool and DIS instances
    dis_s: list[float] = []

    def run():
        # The loop runs just before each timed round of the estimator, on the same frames.
        t = time.perf_counter()
        for i in range(0, len(greys), BATCH):
            _dis_loop(greys[i:i + BATCH])
        dis_s.append(time.perf_counter() - t)
        return (), {}

    def estimate():
        return np.concatenate([est.estimate_batch(blind[i:i + BATCH]) for i in range(0, len(blind), BATCH)])

    out = benchmark.pedantic(estimate, setup=run, rounds=ROUNDS if benchmark.enabled else 1, iterations=1)
    assert out.shape == (len(blind),)
    pred = out * np.array([p.dt for p in blind])
    assert np.mean(np.isfinite(pred)) > 0.95
    slow = truth < 5.0
    # NaN scored as 0 deg/s, as the harness does (the body-anchored lab has a few among slow pairs).
    assert np.median(np.abs(np.nan_to_num(pred[slow]) - truth[slow])) < 0.5, "median error below 5 degrees per Δt"
    if not benchmark.enabled:
        return
    ratio = benchmark.stats.stats.min / min(dis_s)
    benchmark.extra_info["pairs"] = len(blind)
    benchmark.extra_info["pairs_per_s"] = round(len(blind) / benchmark.stats.stats.min, 1)
    benchmark.extra_info["dis_loop_pairs_per_s"] = round(len(blind) / min(dis_s), 1)
    benchmark.extra_info["ratio_to_dis_loop"] = round(ratio, 2)
    assert ratio <= TARGET_RATIO, (f"kornia-rotation costs {ratio:.2f}x a bare DIS loop over the same lab pairs, "
                                   f"target {TARGET_RATIO}x")
