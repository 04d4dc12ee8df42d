"""The synthetic dataset's pixels stay what they were: speed-ups of the render path must not change them.

A changed frame would change every estimator's scores under an unchanged dataset version
(and so an unchanged fingerprint, which keys the caches of trained estimators). The hashes
pin OpenCV's and libjpeg's exact arithmetic, which may differ in another build or on a CPU
with other vector instructions, so each set is compared only in the environment it was
recorded in; elsewhere the test skips and says so (recompute them there with this file's
``_stream_digests`` and ``_other_digests`` from a checkout of the recorded commit). A
change that alters frames on purpose bumps ``SyntheticDataset.version`` and records new
hashes.

- ``hand_anchor=screen`` is dataset version 2's world, frame for frame: its hashes on the
  AMD machine were recorded with the renderer of commit f2a3c05 (before the generator was
  sped up, version 2's ``lab``), and those on the Intel machine with main at 5794892
  (version 2's ``lab``, before ``hand_anchor`` existed): the two machines gave the same.
- ``hand_anchor=body`` (version 3's default) was recorded on the Intel machine only.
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

_AMD = {"opencv": "5.1.0", "numpy": "2.4.6", "simplejpeg": "1.9.0", "machine": "x86_64",
        "vendor": "AuthenticAMD", "avx2": True, "fma": True, "avx512f": False}
_INTEL = {**_AMD, "vendor": "GenuineIntel", "avx512f": True}
SCREEN_LAB = "lab:hand_anchor=screen"
# Per environment: (dataset arg, split, pairs) -> sha256 prefix of their frames (first,
# second), then of the flow, hand and occlusion masks of every 8th pair; and per dataset
# arg, the frames and labels drawn together, at another resolution, and pairs read at
# random (``_other_digests``).
# Version 2's world: the same on both machines.
SCREEN_STREAMS = {
    (SCREEN_LAB, "test", 96): ("56672814106fa082", "44da9e970fb60bd8"),
    (SCREEN_LAB, "train", 32): ("4aabe87baf69fafe", "95405e1e3bf993b6"),
    ("lab:supersample=1:effects=0:hand_anchor=screen", "test", 48): ("7b603bb4116ebfc0", "2b69d5e2c21f55f3"),
    ("textured:hand_count=4:hand_scale=1.5:hand_anchor=screen", "test", 48): ("92a52eda31dd202d", "32a9331f35358774"),
}
SCREEN_OTHERS = {SCREEN_LAB: ("db000374bc5fd923", "f169ada1e7e21fc4", "266b5008419e68e0")}
BODY_STREAMS = {
    ("lab", "test", 96): ("e0812fcfa8470019", "7d466abe4990924f"),
    ("lab", "train", 160): ("7dbc09e189dc152c", "ff6b8a04738f6ed9"),  # the first hand enters at frame 95
    ("lab:supersample=1:effects=0", "test", 48): ("13b72bb64e544f8a", "8ef0f9dd2f3d599a"),
    ("textured:hand_count=4:hand_scale=1.5", "test", 48): ("dd885465b5572425", "7ed15d4e7cb5df5a"),
    ("varied:train_pairs=90:test_pairs=60:sequence_pairs=30", "test", 60): ("60d5e8c940127ab9", "80e2337df77493f8"),
}
BODY_OTHERS = {"lab": ("58ad776d288fdcd0", "f9f95300855b10ca", "b997f26476071e8c")}
RECORDINGS = [
    (_AMD, SCREEN_STREAMS, SCREEN_OTHERS),
    (_INTEL, {**SCREEN_STREAMS, **BODY_STREAMS}, {**SCREEN_OTHERS, **BODY_OTHERS}),
]
STREAMS = sorted({key for _, streams, _ in RECORDINGS for key in streams})
OTHERS = sorted({arg for _, _, others in RECORDINGS for arg in others})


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


@pytest.fixture
def recorded():
    """This environment's recording: (stream hashes, other hashes); skips where there is none."""
    env = _environment()
    mine = next(((streams, others) for recorded_in, streams, others in RECORDINGS if env == recorded_in), None)
    if mine is None:
        closest = min(RECORDINGS, key=lambda r: sum(env.get(k) != v for k, v in r[0].items()))[0]
        differ = ", ".join(f"{k} {env.get(k)} (recorded with {v})" for k, v in closest.items() if env.get(k) != v)
        pytest.skip(f"frame hashes were recorded in other environments: {differ}")
    streams, others = mine
    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    yield streams, others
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


def _other_digests(arg: str) -> tuple[str, str, str]:
    """Frames and labels drawn together, pairs at another resolution, and pairs read at random."""
    ds = _dataset(arg)
    renderer = ds.sequences("test")[0].renderer(128, 128)
    with_labels = _digest(*(a for drawn in renderer.render_frames(list(range(100, 124)), with_labels=True)
                            for a in drawn))
    pairs = ds.pairs("test", Protocol(width=96, height=64), limit=24, with_flow=True)
    other_resolution = _digest(*(a for p in pairs for a in (p.first, p.truth_extra["occlusion_mask"])))
    random_access = _digest(*(a for i in (0, 1206, 8796) for p in [ds.pair("test", PAPER, i)]
                              for a in (p.second, p.truth_extra["flow"])))
    return with_labels, other_resolution, random_access


@pytest.mark.parametrize("stream", STREAMS, ids=lambda s: f"{s[0]}-{s[1]}-{s[2]}")
def test_streamed_frames_and_truth_are_unchanged(stream, recorded):
    streams, _ = recorded
    if stream not in streams:
        pytest.skip("not recorded in this environment")
    assert _stream_digests(*stream) == streams[stream]


@pytest.mark.parametrize("arg", OTHERS)
def test_frames_drawn_with_labels_at_another_resolution_and_at_random_are_unchanged(arg, recorded):
    _, others = recorded
    if arg not in others:
        pytest.skip("not recorded in this environment")
    assert _other_digests(arg) == others[arg]


def test_the_screen_anchored_lab_is_the_version_2_lab_and_the_body_lab_differs():
    """The recorded screen hashes stand for version 2's lab only while the screen world draws
    the same frames; the default (body) must show other hands in the same stream."""
    screen, body = SyntheticDataset(SCREEN_LAB), SyntheticDataset("lab")
    assert screen.settings.hand_anchor == "screen" and body.settings.hand_anchor == "body"
    assert np.array_equal(screen.truths("test", PAPER), body.truths("test", PAPER))  # the same head
    a = list(screen.pairs("test", PAPER, limit=40, with_flow=False))
    b = list(body.pairs("test", PAPER, limit=40, with_flow=False))
    assert sum(not np.array_equal(p.first, q.first) for p, q in zip(a, b)) >= 10
