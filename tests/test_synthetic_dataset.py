"""The synthetic dataset's contract: pairs, truth, determinism, counts, streaming, the frame cache."""

import numpy as np
import pytest

from hmbench import Camera, Dataset, Protocol, geometry
from hmbench.errors import HmbenchError
from hmbench.protocol import PAPER
from hmbench_datasets.synthetic.dataset import SyntheticDataset
from hmbench_datasets.synthetic.sequence import FrameRenderer

SMALL = "lab:test_pairs=60:train_pairs=90"


@pytest.fixture(scope="module")
def pairs():
    return list(SyntheticDataset(SMALL).pairs("test", PAPER, limit=12))


def test_class_contract():
    ds = SyntheticDataset()
    assert isinstance(ds, Dataset) and ds.name == "synthetic"
    assert ds.provides == frozenset({"camera", "angular_velocity", "flow", "clip"})
    assert ds.splits == ("train", "test")
    assert len(ds.fingerprint()) == 16 and ds.config()["preset"] == "lab"


def test_paper_split_sizes_and_sequences():
    ds = SyntheticDataset()
    assert ds.count("train", PAPER) == 24950 and ds.count("test", PAPER) == 8797
    assert len(ds.sequences("train")) == 3 and len(ds.sequences("test")) == 1
    assert len(ds.truths("test", PAPER)) == 8797


def test_pair_fields(pairs):
    cam = Camera.from_fov(128, 128, 70.0)
    for k, p in enumerate(pairs):
        assert p.first.shape == p.second.shape == (128, 128, 3)
        assert p.first.dtype == p.second.dtype == np.uint8
        assert p.dt == pytest.approx(5 / 30)
        assert p.camera == cam
        assert p.pair_id == f"test/s0/{k:06d}"
        assert p.meta == {"sequence": "test/s0", "frame0": k, "frame1": k + 5,
                          "t0_s": pytest.approx(k / 30), "t1_s": pytest.approx((k + 5) / 30)}
        extra = p.truth_extra
        assert extra["flow"].shape == (128, 128, 2) and extra["flow"].dtype == np.float32
        assert extra["hand_mask"].shape == (128, 128) and extra["hand_mask"].dtype == bool
        assert np.isfinite(extra["flow"]).all()
    assert len({p.pair_id for p in pairs}) == len(pairs)


def test_truth_is_the_angle_of_the_relative_rotation():
    ds = SyntheticDataset(SMALL)
    R = ds.sequences("test")[0].motion.orientations
    truths = ds.truths("test", PAPER)
    for p in ds.pairs("test", PAPER, limit=8, with_flow=False):
        R_rel = geometry.relative_rotation(R[p.meta["frame0"]], R[p.meta["frame1"]])
        expected = np.degrees(geometry.rotation_angle(R_rel)) / p.dt
        assert p.truth == pytest.approx(expected, rel=1e-9, abs=1e-9)
        assert np.degrees(np.linalg.norm(p.angular_velocity)) == pytest.approx(p.truth, rel=1e-6, abs=1e-6)
        assert geometry.rotvec_to_matrix(p.angular_velocity * p.dt) == pytest.approx(R_rel, abs=1e-9)
        assert truths[p.meta["frame0"]] == pytest.approx(p.truth, rel=1e-9)


def test_flow_of_a_pure_rotation_matches_the_angular_velocity():
    """With no translation, hands or partner, the exact flow is the rotation's flow."""
    ds = SyntheticDataset("lab:test_pairs=400:translation=0:hands=0:partner=0:effects=0")
    speeds = ds.truths("test", PAPER)
    index = int(np.argmin(np.abs(speeds[:400] * 5 / 30 - 10.0)))  # about 10° per Δt
    p = ds.pair("test", PAPER, index)
    R_rel = geometry.rotvec_to_matrix(p.angular_velocity * p.dt)
    expected = geometry.rotation_flow(p.camera.K, R_rel, 128, 128)
    visible = ~p.truth_extra["occlusion_mask"]
    assert p.truth * p.dt > 5.0 and visible.mean() > 0.3
    assert np.abs(p.truth_extra["flow"] - expected)[visible].max() < 1e-3


def test_same_seed_same_frames_other_seed_other_frames():
    a = list(SyntheticDataset("lab:test_pairs=30").pairs("test", PAPER, limit=4, with_flow=False))
    b = list(SyntheticDataset("lab:test_pairs=30").pairs("test", PAPER, limit=4, with_flow=False))
    c = list(SyntheticDataset("lab:test_pairs=30:seed=1").pairs("test", PAPER, limit=4, with_flow=False))
    for pa, pb, pc in zip(a, b, c):
        assert np.array_equal(pa.first, pb.first) and np.array_equal(pa.second, pb.second)
        assert pa.truth == pb.truth
        assert not np.array_equal(pa.first, pc.first)


def test_train_and_test_differ():
    ds = SyntheticDataset(SMALL)
    train, test = ds.sequences("train")[0], ds.sequences("test")[0]
    assert not np.allclose(train.motion.orientations[:30], test.motion.orientations[:30])


def test_a_shorter_split_starts_like_the_full_one():
    short = SyntheticDataset("lab:test_pairs=100").truths("test", PAPER)
    full = SyntheticDataset().truths("test", PAPER)
    assert np.array_equal(short, full[:100])


def test_limit_truncates_to_the_same_first_pairs():
    ds = SyntheticDataset(SMALL)
    ids = [p.pair_id for p in ds.pairs("test", PAPER, limit=7, with_flow=False)]
    assert ids == [f"test/s0/{k:06d}" for k in range(7)]
    assert ds.count("test", PAPER, limit=7) == 7 and ds.count("test", PAPER, limit=10**6) == 60
    assert list(ds.pairs("test", PAPER, limit=0)) == []


def test_counts_and_pairs_agree_under_other_protocols():
    ds = SyntheticDataset("lab:test_pairs=40:train_pairs=30")
    protocol = Protocol(frame_step=3, width=96, height=64, pair_stride=4)
    pairs = list(ds.pairs("train", protocol, with_flow=False))
    assert len(pairs) == ds.count("train", protocol) == len(ds.truths("train", protocol))
    # Three sequences of 10 pairs at the paper's protocol: 15 frames each, pairs start at 0, 4, 8.
    assert [p.meta["frame0"] for p in pairs] == [0, 4, 8] * 3
    assert {p.meta["sequence"] for p in pairs} == {"train/s0", "train/s1", "train/s2"}
    p = pairs[1]
    assert p.first.shape == (64, 96, 3) and p.dt == pytest.approx(3 / 30)
    assert p.camera == Camera.from_fov(96, 64, 70.0)
    assert p.meta["frame1"] - p.meta["frame0"] == 3


@pytest.mark.parametrize("split,protocol,limit", [
    ("test", Protocol(width=16, height=16), None),
    ("train", Protocol(width=16, height=16, frame_step=3, pair_stride=2), 50),  # across two sequences
    ("test", Protocol(width=16, height=16, frame_step=10), 7),
])
def test_pair_truths_are_the_pairs_own_bit_for_bit_without_rendering(monkeypatch, split, protocol, limit):
    ds = SyntheticDataset(SMALL)
    streamed = [(p.pair_id, p.dt, p.truth, p.angular_velocity)
                for p in ds.pairs(split, protocol, limit, with_flow=False)]
    monkeypatch.setattr(FrameRenderer, "render_frames", lambda *a, **k: pytest.fail("pair_truths rendered"))
    truths = [(t.pair_id, t.dt_s, t.truth_deg_s, t.angular_velocity_rad_s) for t in ds.pair_truths(split, protocol,
                                                                                                   limit)]
    assert len(truths) == len(streamed) == ds.count(split, protocol, limit)
    for (a_id, a_dt, a_speed, a_omega), (b_id, b_dt, b_speed, b_omega) in zip(truths, streamed):
        assert (a_id, a_dt, a_speed) == (b_id, b_dt, b_speed) and np.array_equal(a_omega, b_omega)


def test_each_frame_is_rendered_once(monkeypatch):
    calls = []
    original = FrameRenderer.render_frames

    def counting(self, frames, *args, **kwargs):
        calls.extend(frames)
        return original(self, frames, *args, **kwargs)

    monkeypatch.setattr(FrameRenderer, "render_frames", counting)
    n = sum(1 for _ in SyntheticDataset(SMALL).pairs("test", PAPER, limit=20))
    assert n == 20 and sorted(calls) == list(range(25))


def test_frame_cache_gives_the_same_frames_without_rendering(monkeypatch, tmp_path):
    monkeypatch.setenv("HMBENCH_CACHE_DIR", str(tmp_path))
    plain = list(SyntheticDataset("lab:test_pairs=20").pairs("test", PAPER, limit=6))
    first = list(SyntheticDataset("lab:test_pairs=20:cache=1").pairs("test", PAPER, limit=6))
    assert any((tmp_path / "synthetic-frames").iterdir())

    def fail(*args, **kwargs):
        raise AssertionError("rendered a cached frame")

    monkeypatch.setattr(FrameRenderer, "render_frames", fail)
    again = list(SyntheticDataset("lab:test_pairs=20:cache=1").pairs("test", PAPER, limit=6))
    for a, b, c in zip(plain, first, again):
        assert np.array_equal(a.first, c.first) and np.array_equal(b.second, c.second)
        assert np.array_equal(a.truth_extra["flow"], c.truth_extra["flow"])
        assert np.array_equal(a.truth_extra["hand_mask"], c.truth_extra["hand_mask"])


def test_a_batch_of_frames_renders_like_single_frames():
    renderer = SyntheticDataset(SMALL).sequences("test")[0].renderer(128, 128)
    batch = renderer.render_frames([3, 4, 9], with_labels=True)
    for frame, (image, labels) in zip([3, 4, 9], batch):
        alone, alone_labels = renderer.render(frame, with_labels=True)
        assert np.array_equal(image, alone) and np.array_equal(labels, alone_labels)
        # Labels drawn on their own, as when a pair's flow is first read.
        assert np.array_equal(renderer.render_labels(renderer.homographies(frame)), labels)


def test_random_access_pair_equals_the_streamed_one(pairs):
    p = SyntheticDataset(SMALL).pair("test", PAPER, 9)
    assert p.pair_id == pairs[9].pair_id and np.array_equal(p.second, pairs[9].second)
    assert np.array_equal(p.truth_extra["flow"], pairs[9].truth_extra["flow"])


def test_bad_split_limit_and_index():
    ds = SyntheticDataset(SMALL)
    with pytest.raises(HmbenchError, match="split"):
        ds.count("validation", PAPER)
    with pytest.raises(HmbenchError, match="limit"):
        list(ds.pairs("test", PAPER, limit=-1))
    with pytest.raises(HmbenchError, match="0 to 59"):
        ds.pair("test", PAPER, 60)


@pytest.mark.parametrize("arg", ["textured:test_pairs=20", "blank:test_pairs=20"])
def test_other_presets_render(arg):
    p = next(iter(SyntheticDataset(arg).pairs("test", PAPER, limit=1)))
    assert p.first.shape == (128, 128, 3) and p.first.std() > 1.0


def test_a_layer_clipped_to_one_pixel_renders():
    # Pair 1206 of the default test split clips a hand to a single pixel at the frame's
    # edge; cv2.compare once turned its mask into a 4x1 array and crashed the run.
    from hmbench.protocol import Protocol
    from hmbench_datasets.synthetic.dataset import SyntheticDataset

    pair = SyntheticDataset().pair("test", Protocol(), 1206)
    assert pair.first.shape == (128, 128, 3)


def test_the_fast_jpeg_decoder_gives_opencvs_pixels():
    """The compression effect decodes with simplejpeg; a decoder that rounded differently would
    change every frame while the dataset's fingerprint stayed the same."""
    import cv2

    from hmbench_datasets.synthetic.effects import decode_jpeg_rgb

    frames = [p.first for p in SyntheticDataset("lab:compression=0:test_pairs=40").pairs("test", PAPER,
                                                                                          with_flow=False)]
    for i, rgb in enumerate(frames):
        quality = 20 + 2 * i  # the effect's range of qualities
        ok, data = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
        assert ok and np.array_equal(decode_jpeg_rgb(data), cv2.imdecode(data, cv2.IMREAD_COLOR_RGB)), quality
