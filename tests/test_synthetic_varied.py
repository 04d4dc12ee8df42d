"""The ``varied`` synthetic preset: every sequence draws its own camera, effects, scene,
textures and head-motion statistics, reproducibly, with exact truth for its own camera.

(The other presets' frames are pinned by ``test_synthetic_frames``' hashes.)
"""

import hashlib

import numpy as np

from hmbench.pair import Camera
from hmbench.protocol import PAPER
from hmbench_datasets.synthetic import variation
from hmbench_datasets.synthetic.config import SyntheticConfig, parse_arg
from hmbench_datasets.synthetic.dataset import SyntheticDataset
from hmbench_datasets.synthetic.sequence import SyntheticSequence
from tests.test_synthetic_truth import _photometric_error

SMALL = "varied:train_pairs=90:test_pairs=30:sequence_pairs=30"


def _digest(pairs):
    h = hashlib.sha256()
    for p in pairs:
        h.update(p.first.tobytes())
        h.update(p.second.tobytes())
    return h.hexdigest()


def test_parse_arg_accepts_varied_and_options():
    cfg = parse_arg("varied")
    assert cfg.preset == "varied" and cfg.vary and cfg.pinned == () and cfg.sequence_pairs == 600
    cfg = parse_arg("varied:seed=3:train_pairs=5000:fov_deg=90:hands=0")
    assert (cfg.seed, cfg.train_pairs, cfg.fov_deg, cfg.hands) == (3, 5000, 90.0, False)
    assert cfg.pinned == ("fov_deg",)
    assert parse_arg("lab:vary=1").vary and not parse_arg("lab").vary
    assert SyntheticDataset("varied:seed=3:train_pairs=5000").count("train", PAPER) == 5000


def test_other_presets_keep_their_configuration_and_fingerprint_keys():
    old = {"preset", "seed", "train_pairs", "test_pairs", "fov_deg", "fps", "translation", "hands", "hand_count",
           "hand_scale", "hand_speed", "hand_anchor", "partner", "toys", "noise", "blur", "exposure", "compression",
           "supersample"}
    for preset in ("lab", "textured", "blank"):
        assert set(SyntheticDataset(preset).config()) == old
    varied = SyntheticDataset("varied").config()
    assert varied["vary"] and varied["sequence_pairs"] == 600 and "photos" in varied
    assert SyntheticDataset("varied").fingerprint() != SyntheticDataset("varied:fov_deg=70").fingerprint()


def test_the_fingerprint_names_the_photos_or_their_absence(monkeypatch):
    with_photos = SyntheticDataset("varied").fingerprint()
    photos = variation.sample_photos()
    if photos:
        assert [p["sha256"] for p in SyntheticDataset("varied").config()["photos"]] == [p.sha256 for p in photos]
    monkeypatch.setattr(variation, "sample_photos", lambda: ())
    without = SyntheticDataset("varied")
    assert "procedural" in without.config()["photos"]
    assert (without.fingerprint() != with_photos) == bool(photos)
    assert not variation.draw(without.settings, np.random.SeedSequence(1)).look.photo_surfaces


def test_draws_cover_their_ranges():
    cfg = parse_arg("varied")
    draws = [variation.draw(cfg, np.random.SeedSequence(0, spawn_key=(k,))) for k in range(300)]
    fov = np.array([d.fov_deg for d in draws])
    assert 50.0 <= fov.min() < 55.0 and 115.0 < fov.max() <= 120.0
    for name, (lo, hi) in [("noise_sigma", variation.NOISE_SIGMA), ("jpeg_quality", variation.JPEG_QUALITY),
                           ("gain_amplitude", variation.GAIN_AMPLITUDE), ("hand_scale", variation.HAND_SCALE),
                           ("exposure_fraction", variation.EXPOSURE_FRACTION), ("hand_speed", variation.HAND_SPEED),
                           ("speed_scale", variation.SPEED_SCALE), ("fixation_scale", variation.FIXATION_SCALE)]:
        values = np.array([getattr(d, name) for d in draws])
        assert lo <= values.min() < lo + 0.2 * (hi - lo) and hi - 0.2 * (hi - lo) < values.max() <= hi, name
    assert {d.toys for d in draws} == set(range(21)) and {d.hand_count for d in draws} == {0, 1, 2, 3}
    assert 0.6 < np.mean([d.partner for d in draws]) < 0.8
    assert len({tuple(sorted(d.look.styles.values())) for d in draws}) > 10
    if variation.sample_photos():
        assert 0.3 < np.mean([bool(d.look.photo_surfaces) for d in draws]) < 0.5
    pinned = parse_arg("varied:fov_deg=90:toys=3:partner=0:hands=0")
    d = variation.draw(pinned, np.random.SeedSequence(0, spawn_key=(5,)))
    assert (d.fov_deg, d.toys, d.partner, d.hand_count) == (90.0, 3, False, 0)
    assert d.noise_sigma == draws[5].noise_sigma  # pinning leaves the other draws as they were


def test_the_same_seed_gives_the_same_frames_and_another_seed_others():
    a = list(SyntheticDataset(SMALL).pairs("train", PAPER, with_flow=False))
    b = list(SyntheticDataset(SMALL).pairs("train", PAPER, with_flow=False))
    c = list(SyntheticDataset(SMALL + ":seed=1").pairs("train", PAPER, with_flow=False))
    assert len(a) == 90 and _digest(a) == _digest(b) != _digest(c)
    ds = SyntheticDataset(SMALL)
    assert _digest([ds.pair("train", PAPER, 47)]) == _digest(a[47:48])  # random access, same pixels


def test_sequences_differ_in_camera_and_pairs_carry_their_sequences_camera():
    ds = SyntheticDataset(SMALL)
    seqs = ds.sequences("train")
    assert len(seqs) == 3 and len(ds.sequences("test")) == 1
    fovs = [s.fov_deg for s in seqs]
    assert len(set(fovs)) == 3 and all(50.0 <= f <= 120.0 for f in fovs)
    for pair in ds.pairs("train", PAPER, with_flow=False):
        seq = seqs[int(pair.meta["sequence"].split("/s")[1])]
        expected = Camera.from_fov(PAPER.width, PAPER.height, seq.fov_deg)
        assert np.allclose(pair.camera.K, expected.K)
        assert np.isclose(np.degrees(2 * np.arctan(pair.camera.width / 2 / pair.camera.fx)), seq.fov_deg)
    pinned = SyntheticDataset(SMALL + ":fov_deg=90")
    assert [s.fov_deg for s in pinned.sequences("train")] == [90.0] * 3


def test_more_sequences_with_sequence_pairs():
    ds = SyntheticDataset("varied:train_pairs=24950:test_pairs=8797")
    assert len(ds.sequences("train")) == 42 and len(ds.sequences("test")) == 15
    assert ds.count("train", PAPER) == 24950 and ds.count("test", PAPER) == 8797


def _rotation_flow(K, R0, R1, height, width):
    """(H, W, 2) flow of a pure rotation seen by a camera ``K``: the homography K R1^T R0 K^-1."""
    H = K @ R1.T @ R0 @ np.linalg.inv(K)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    p = H @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    return np.stack([(p[0] / p[2]).reshape(height, width) - u, (p[1] / p[2]).reshape(height, width) - v], axis=-1)


def test_exact_flow_follows_each_sequences_camera():
    """Without translation, partner or hands, the exact flow is the rotation homography of the
    sequence's own camera (another camera's would be off by pixels)."""
    ds = SyntheticDataset("varied:train_pairs=240:test_pairs=10:sequence_pairs=80:translation=0:partner=0:hands=0")
    seqs = ds.sequences("train")
    checked = 0
    for index in (10, 40, 95, 130, 170, 220):
        pair = ds.pair("train", PAPER, index)
        seq = seqs[int(pair.meta["sequence"].split("/s")[1])]
        R = seq.motion.orientations
        R0, R1 = R[pair.meta["frame0"]], R[pair.meta["frame1"]]
        flow = pair.truth_extra["flow"]
        ok = ~pair.truth_extra["occlusion_mask"]
        assert ok.mean() > 0.3
        expected = _rotation_flow(pair.camera.K, R0, R1, PAPER.height, PAPER.width)
        assert np.abs(flow - expected)[ok].max() < 0.05, pair.pair_id
        if np.abs(expected[ok]).max() > 2.0:  # a visible rotation: another camera's flow is clearly off
            other = Camera.from_fov(PAPER.width, PAPER.height, 70.0 if seq.fov_deg > 85 else 105.0)
            wrong = _rotation_flow(other.K, R0, R1, PAPER.height, PAPER.width)
            assert np.abs(flow - wrong)[ok].mean() > 0.1, pair.pair_id
            checked += 1
    assert checked >= 1


def test_flow_warps_the_second_frame_back_onto_the_first():
    """With effects off, the exact flow explains the rendered motion on every look (hands
    and the partner included); textured looks are the strictest check."""
    ds = SyntheticDataset("varied:effects=0:train_pairs=600:test_pairs=10:sequence_pairs=100")
    errors = []
    for index in range(7, 600, 50):
        pair = ds.pair("train", PAPER, index)
        exact = _photometric_error(pair)
        assert exact < 6.0, pair.pair_id
        errors.append((exact, _photometric_error(pair, 0.5), _photometric_error(pair, -0.5)))
    errors = np.array(errors)
    assert errors[:, 0].sum() < 0.8 * errors[:, 1].sum() and errors[:, 0].sum() < 0.8 * errors[:, 2].sum()


def test_sequences_differ_in_head_motion_statistics():
    cfg = parse_arg("varied:train_pairs=3000")
    speeds = []
    for index in range(12):
        seq = SyntheticSequence(cfg, "train", index, 1800)
        R = seq.motion.orientations
        rel = np.einsum("nji,njk->nik", R[:-5], R[5:])
        angle = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)))
        speeds.append((seq.variation.speed_scale, np.percentile(angle, 95)))
    speeds.sort()
    assert speeds[0][0] < 0.7 and speeds[-1][0] > 1.1
    slow = np.mean([s for _, s in speeds[:4]])
    fast = np.mean([s for _, s in speeds[-4:]])
    assert fast > 1.3 * slow, speeds


def test_the_varied_preset_is_not_lab_with_another_name():
    """Its streams are new: the lab's sequences render unchanged, the varied ones differently."""
    lab = SyntheticConfig()
    assert SyntheticSequence(lab, "train", 0, 30).variation is None
    varied = SyntheticDataset(SMALL)
    lab_ds = SyntheticDataset("lab:train_pairs=90:test_pairs=30")
    assert _digest([varied.pair("train", PAPER, 0)]) != _digest([lab_ds.pair("train", PAPER, 0)])
    assert np.array_equal(SyntheticSequence(lab, "train", 0, 30).motion.orientations,
                          SyntheticSequence(parse_arg("lab:fov_deg=90"), "train", 0, 30).motion.orientations)
