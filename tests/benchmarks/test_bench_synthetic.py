"""Generation speed of the synthetic dataset: pairs per second at 128x128 on one core.

OpenCV is limited to one thread while these run, and the timer is the process's CPU time
(``time.process_time``), so the numbers mean "on one core" and other programs competing for
the CPUs slow them down less; the fastest round's wall-clock rate is recorded next to it.
Each round streams ``N_PAIRS`` pairs of the test split at the paper's protocol (frame step
5, stride 1: one new frame per pair) from a dataset whose textures and motion are already
built. ``pairs_per_s`` (CPU time) and ``wall_pairs_per_s`` (fastest round) land in the
benchmark's ``extra_info``.

``default`` is what ``hmbench run`` streams: the lab preset at its defaults (anti-aliased,
all imaging effects), with the label images the exact flow is computed from, the flow
itself not read. ``default+flow`` also reads the flow (pretraining, export). ``fast``
draws textures at the output resolution, turns the imaging effects off and asks for no
flow.

The target, 2,000 pairs/s, is checked for the fast configuration only (about 3,000 on the
2-core reference machine). The default one comes close but does not reach it there:
about 1,500-1,900 pairs/s of CPU time, depending on what else runs, of which the JPEG
round trip alone takes 0.15-0.2 ms per frame.
"""

import time

import cv2
import pytest

from hmbench.protocol import PAPER
from hmbench_datasets.synthetic.dataset import SyntheticDataset

N_PAIRS = 200
TARGET_PAIRS_S = 2000.0
# name -> (dataset arg, with_flow, read the flow, pairs/s to reach)
CASES = {
    "default": ("lab", True, False, None),
    "default+flow": ("lab", True, True, None),
    "fast": ("lab:supersample=1:effects=0", False, False, TARGET_PAIRS_S),
}


@pytest.fixture
def one_thread():
    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    yield
    cv2.setNumThreads(before)


@pytest.mark.benchmark(timer=time.process_time, min_rounds=5)
@pytest.mark.parametrize("case", list(CASES))
def test_bench_synthetic_generation(benchmark, one_thread, case):
    arg, with_flow, read_flow, target = CASES[case]
    dataset = SyntheticDataset(arg)
    next(iter(dataset.pairs("test", PAPER, limit=1, with_flow=with_flow)))  # build textures and motion
    wall_s = []

    def generate():
        start = time.perf_counter()
        n = 0
        for pair in dataset.pairs("test", PAPER, limit=N_PAIRS, with_flow=with_flow):
            if read_flow:
                pair.truth_extra["flow"]  # computed on first access
            n += 1
        wall_s.append(time.perf_counter() - start)
        return n, pair

    n, last = benchmark(generate)
    assert n == N_PAIRS and last.first.shape == (128, 128, 3)
    assert ("flow" in last.truth_extra) == with_flow
    if not benchmark.enabled:
        return
    pairs_s = N_PAIRS / benchmark.stats.stats.min
    benchmark.extra_info["pairs_per_s"] = round(pairs_s, 1)
    benchmark.extra_info["wall_pairs_per_s"] = round(N_PAIRS / min(wall_s), 1)
    benchmark.extra_info["config"] = arg
    if target is not None:
        assert pairs_s >= target, f"synthetic {arg}: {pairs_s:.0f} pairs/s at 128x128 on one core, target {target:.0f}"
