"""Generation speed of the synthetic dataset: pairs per second at 128x128 on one core.

OpenCV is limited to one thread while these run, and the timer is the process's CPU time
(``time.process_time``), so the numbers mean "on one core" and other programs competing for
the CPUs slow them down less; the fastest round's wall-clock rate is recorded next to it.
Each round streams ``N_PAIRS`` pairs of the test split at the paper's protocol (frame step
5, stride 1: one new frame per pair) from a dataset whose textures and motion are already
built: a long stream, as ``hmbench run`` reads the split in one pass, so that a stream's
set-up (a few ms: exposure tables, the first batch) is spread as it is there; over 200
pairs it costs about 10%. ``pairs_per_s`` (CPU time) and ``wall_pairs_per_s`` (fastest round) land in the
benchmark's ``extra_info``.

``default`` is what ``hmbench run`` streams: the lab preset at its defaults (anti-aliased,
all imaging effects), with the label images the exact flow is computed from, the flow
itself not read. ``default+flow`` also reads the flow (pretraining, export). ``fast``
draws textures at the output resolution, turns the imaging effects off and asks for no
flow.

The target, 2,500 pairs/s, is checked for ``default`` and ``fast``. Before the generator was
sped up (commit f2a3c05) the 2-core reference machine with nothing else running measured
2,050-2,200 (default; the whole test split streams at 2,066) and 3,500-3,600 (fast). The
speed-up changed no pixel (``tests/test_synthetic_frames.py``): four-channel warps of the
room, fewer and cheaper OpenCV and numpy calls per layer, the hands' homographies and the
noise cuts worked out once. Measured only on the shared machine (load average 4-6, so
every rate is about half an idle one): against the old generator, in 250-pair chunks
alternating between the two in one process, 1.08-1.10x (default, three runs) and 1.14x
(fast); four alternating runs of this benchmark spread too much to tell them apart
(default 1,271-1,490 pairs/s against 1,016-1,291 before; fast 1,943-2,379 against
1,773-2,141). So ``fast`` should meet 2,500 when the machine is idle, while ``default`` is
likely to miss it (about 2,250-2,450 if the idle rate rose as much). Most of what is left runs inside OpenCV
and libjpeg (about 70% of the drawing: warps and compositing; most of the effects: blur and
the JPEG round trip, at about 0.1 ms per frame the largest single cost).
"""

import time

import cv2
import pytest

from hmbench.protocol import PAPER
from hmbench_datasets.synthetic.dataset import SyntheticDataset

N_PAIRS = 2000
QUICK_PAIRS = 20  # with --benchmark-disable: one round, as a check
TARGET_PAIRS_S = 2500.0
# name -> (dataset arg, with_flow, read the flow, pairs/s to reach)
CASES = {
    "default": ("lab", True, False, TARGET_PAIRS_S),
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
    n_pairs = N_PAIRS if benchmark.enabled else QUICK_PAIRS

    def generate():
        start = time.perf_counter()
        n = 0
        for pair in dataset.pairs("test", PAPER, limit=n_pairs, with_flow=with_flow):
            if read_flow:
                pair.truth_extra["flow"]  # computed on first access
            n += 1
        wall_s.append(time.perf_counter() - start)
        return n, pair

    n, last = benchmark(generate)
    assert n == n_pairs and last.first.shape == (128, 128, 3)
    assert ("flow" in last.truth_extra) == with_flow
    if not benchmark.enabled:
        return
    pairs_s = N_PAIRS / benchmark.stats.stats.min
    benchmark.extra_info["pairs_per_s"] = round(pairs_s, 1)
    benchmark.extra_info["wall_pairs_per_s"] = round(N_PAIRS / min(wall_s), 1)
    benchmark.extra_info["config"] = arg
    if target is not None:
        assert pairs_s >= target, f"synthetic {arg}: {pairs_s:.0f} pairs/s at 128x128 on one core, target {target:.0f}"
