"""The synthetic dataset's pixels stay what they were: speed-ups of the render path must not change them.

A changed frame would change every estimator's scores under an unchanged dataset version
(and so an unchanged fingerprint, which keys the caches of trained estimators). The hashes
below were recorded with the renderer of commit f2a3c05 (before the generator was sped up)
and checked against the faster one. They pin OpenCV's and libjpeg's exact arithmetic, which
may differ in another build or on a CPU with other vector instructions, so they are only
compared where the environment is the one they were recorded in; elsewhere the test skips
and says so (recompute them there with this file's ``_digest`` from a checkout of the
recorded commit). A change that alters frames on purpose bumps ``SyntheticDataset.version``
and records new hashes.
"""

import functools
import hashlib
import platform
from pathlib import Path

import cv2
import numpy as np
import pytest
import simplejpeg

from hmbench.protocol import PAPER, Protocol
from hmbench_datasets.synthetic.dataset import SyntheticDataset

RECORDED_IN = {"opencv": "5.1.0", "numpy": "2.4.6", "simplejpeg": "1.9.0", "machine": "x86_64",
               "vendor": "AuthenticAMD", "avx2": True, "fma": True, "avx512f": False}
# (dataset arg, split, pairs) -> sha256 prefix of their frames (first, second), then of the
# flow, hand and occlusion masks of every 8th pair.
STREAMS = {
    ("lab", "test", 96): ("56672814106fa082", "44da9e970fb60bd8"),
    ("lab", "train", 32): ("4aabe87baf69fafe", "95405e1e3bf993b6"),
    ("lab:supersample=1:effects=0", "test", 48): ("7b603bb4116ebfc0", "2b69d5e2c21f55f3"),
    ("textured:hand_count=4:hand_scale=1.5", "test", 48): ("92a52eda31dd202d", "32a9331f35358774"),
}
# Frames and labels drawn together, at another resolution, and pairs read at random.
RENDERED_WITH_LABELS = "db000374bc5fd923"
OTHER_RESOLUTION = "f169ada1e7e21fc4"
RANDOM_ACCESS = "266b5008419e68e0"


def _environment() -> dict:
    flags: set[str] = set()
    vendor = None  # the same instructions can round differently on another maker's CPU
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("vendor_id") and vendor is None:
                vendor = line.split(":", 1)[1].strip()
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                break
    return {"opencv": cv2.__version__, "numpy": np.__version__, "simplejpeg": simplejpeg.__version__,
            "machine": platform.machine(), "vendor": vendor,
            **{flag: flag in flags for flag in ("avx2", "fma", "avx512f")}}


@pytest.fixture(autouse=True)
def _recorded_environment():
    env = _environment()
    if env != RECORDED_IN:
        differ = ", ".join(f"{k} {env.get(k)} (recorded with {v})" for k, v in RECORDED_IN.items() if env.get(k) != v)
        pytest.skip(f"frame hashes were recorded in another environment: {differ}")
    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    yield
    cv2.setNumThreads(before)


@functools.cache
def _dataset(arg: str) -> SyntheticDataset:
    """One dataset per configuration for the whole module (its textures take a while to build)."""
    return SyntheticDataset(arg)


def _digest(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def _stream_digests(arg: str, split: str, n: int) -> tuple[str, str]:
    frames, truth = hashlib.sha256(), hashlib.sha256()
    for i, pair in enumerate(_dataset(arg).pairs(split, PAPER, limit=n, with_flow=True)):
        frames.update(pair.first.tobytes())
        frames.update(pair.second.tobytes())
        if i % 8 == 0:
            for key in ("flow", "hand_mask", "occlusion_mask"):
                truth.update(pair.truth_extra[key].tobytes())
    return frames.hexdigest()[:16], truth.hexdigest()[:16]


def _rendered_with_labels() -> str:
    renderer = _dataset("lab").sequences("test")[0].renderer(128, 128)
    return _digest(*(a for drawn in renderer.render_frames(list(range(100, 124)), with_labels=True) for a in drawn))


def _other_resolution() -> str:
    pairs = _dataset("lab").pairs("test", Protocol(width=96, height=64), limit=24, with_flow=True)
    return _digest(*(a for p in pairs for a in (p.first, p.truth_extra["occlusion_mask"])))


def _random_access() -> str:
    ds = _dataset("lab")
    return _digest(*(a for i in (0, 1206, 8796) for p in [ds.pair("test", PAPER, i)] for a in (p.second, p.truth_extra["flow"])))


@pytest.mark.parametrize("stream", list(STREAMS), ids=lambda s: f"{s[0]}-{s[1]}-{s[2]}")
def test_streamed_frames_and_truth_are_unchanged(stream):
    assert _stream_digests(*stream) == STREAMS[stream]


def test_frames_drawn_with_labels_at_another_resolution_and_at_random_are_unchanged():
    assert (_rendered_with_labels(), _other_resolution(), _random_access()) == (
        RENDERED_WITH_LABELS, OTHER_RESOLUTION, RANDOM_ACCESS)
