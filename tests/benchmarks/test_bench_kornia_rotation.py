"""Pairs per second of ``kornia-rotation`` at 128x128, flow included, in batches of 64.

Two sets of 64 generated rotating pairs (``tests.helpers_images``):

- ``skewed``: speeds like the paper's distribution (exponential, mean 4 degrees per Δt,
  capped at 20): most pairs slow, a few fast head turns. Target on the 2-core reference
  machine: >= 300 pairs/s, checked on the fastest round when benchmarks are enabled.
- ``uniform-15``: random axes and angles up to 15 degrees per Δt, as the baselines'
  benchmark; recorded, not checked. It is the harder case for speed: random axes roll as
  much as they turn, and pairs rolling over ``refine_roll_deg`` take a second flow.

With ``--benchmark-disable`` each runs once, as a correctness check: the median relative
speed error. The estimator runs with its defaults, whose model is a head camera turning
about the neck (``scene_distance_m`` = 3 m); these scenes turn about the camera centre,
so its speeds come out ~2 % low (the rotation-only model gets 0.2 %).
"""

import numpy as np
import pytest

from hmbench_estimators.kornia_rotation import KorniaRotationEstimator
from tests.helpers_images import DT_S, RotatingScene, random_pairs, random_rotvec

N_PAIRS = 64
TARGET_PAIRS_S = 300.0


def _skewed_pairs(n: int, seed: int) -> list:
    """Speeds drawn from an exponential of mean 4 degrees per Δt, capped at 20."""
    rng = np.random.default_rng(seed)
    scenes = [RotatingScene(seed=seed * 10 + s) for s in range(4)]
    out = []
    for i in range(n):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = np.radians(min(20.0, rng.exponential(4.0)))
        out.append(scenes[i % 4].pair(axis * angle, base_rotvec_rad=random_rotvec(rng, 5.0)))
    return out


PAIR_SETS = {
    "uniform-15": lambda: random_pairs(N_PAIRS, max_deg_per_dt=15.0, seed=31),
    "skewed": lambda: _skewed_pairs(N_PAIRS, seed=32),
}
CHECKED = {"skewed"}


@pytest.fixture(scope="module")
def estimator():
    return KorniaRotationEstimator()


@pytest.mark.parametrize("pair_set", list(PAIR_SETS))
def test_bench_kornia_rotation(benchmark, estimator, pair_set):
    labelled = PAIR_SETS[pair_set]()
    pairs = [p.blind() for p in labelled]
    truth_deg_per_dt = np.array([p.truth for p in labelled]) * DT_S
    estimator.estimate_batch(pairs[:4])  # warm up the thread pool and DIS instances
    out = benchmark.pedantic(estimator.estimate_batch, args=(pairs,), rounds=5, warmup_rounds=1, iterations=1)
    assert out.shape == (N_PAIRS,)
    err = np.abs(out * DT_S - truth_deg_per_dt)
    relative = np.median(np.abs(out * DT_S / truth_deg_per_dt - 1.0))
    assert relative < 0.04, f"median relative error {relative:.3f}"
    if not benchmark.enabled:
        return
    pairs_s = N_PAIRS / benchmark.stats.stats.min
    benchmark.extra_info["pairs_per_s"] = round(pairs_s, 1)
    benchmark.extra_info["pairs_per_s_mean"] = round(N_PAIRS / benchmark.stats.stats.mean, 1)
    benchmark.extra_info["median_error_deg_per_dt"] = round(float(np.median(err)), 4)
    if pair_set in CHECKED:
        assert pairs_s >= TARGET_PAIRS_S, \
            f"kornia-rotation: {pairs_s:.0f} pairs/s at 128x128, target {TARGET_PAIRS_S:.0f}"
