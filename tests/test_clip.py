"""The clip track: clips on pairs, frames stored once, kornia-rotation-clip, input_frames, compare."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from hmbench import geometry, plugins
from hmbench.clip import Clip, FrameStore
from hmbench.dataset import open_pairs
from hmbench.engine import executors, runner
from hmbench.engine.replay import TestPairs as Replay
from hmbench.pair import Pair
from hmbench.protocol import PAPER, Protocol
from hmbench.results import leaderboard
from hmbench.results.compare import track_warnings
from hmbench_datasets.recording.dataset import RecordingDataset
from hmbench_datasets.synthetic.dataset import SyntheticDataset
from hmbench_estimators.kornia_rotation_clip import KorniaRotationClipEstimator
from tests import run_fixtures
from tests.helpers_images import DT_S, RotatingScene
from tests.test_recording import PROTOCOL as RECORDING_PROTOCOL
from tests.test_recording import make_recording

SMALL = "lab:test_pairs=60:train_pairs=90"


def _check_clips(clipped, plain, step):
    """Every clip holds frames frame0..frame1 in order, equal to the pairs' own frames."""
    by_first = {p.meta["frame0"]: p.first for p in plain}
    assert clipped
    for p in clipped:
        f0, f1 = p.meta["frame0"], p.meta["frame1"]
        assert len(p.clip) == step + 1 and p.clip.indices == tuple(range(f0, f1 + 1))
        assert p.clip.sequence == p.meta["sequence"]
        np.testing.assert_array_equal(p.clip[0], p.first)
        np.testing.assert_array_equal(p.clip[-1], p.second)
        for k, i in enumerate(p.clip.indices):
            if i in by_first:
                np.testing.assert_array_equal(p.clip[k], by_first[i])
            assert p.clip[k].dtype == np.uint8 and p.clip[k].shape == p.first.shape
            assert not p.clip[k].flags.writeable


def test_synthetic_clips_hold_every_frame_in_order_and_share_them():
    ds = SyntheticDataset(SMALL)
    plain = list(ds.pairs("test", PAPER, limit=20, with_flow=False))
    clipped = list(open_pairs(ds, "test", PAPER, 14, with_clip=True))
    _check_clips(clipped, plain, PAPER.frame_step)
    assert all(p.clip is None for p in plain)  # asked for nothing, given nothing
    for a, b in zip(clipped, clipped[1:]):  # stride 1: the next clip is the same frames, shifted
        assert all(np.shares_memory(a.clip[k + 1], b.clip[k]) for k in range(PAPER.frame_step))
    sparse = Protocol(pair_stride=5)  # frames between pairs are rendered only for clips
    _check_clips(list(ds.pairs_range("test", sparse, 1, 3, with_clip=True)), plain, 5)


def test_recording_clips_hold_every_frame_in_order(tmp_path):
    ds = RecordingDataset(str(make_recording(tmp_path / "r")))
    plain = list(ds.pairs("test", RECORDING_PROTOCOL))
    _check_clips(list(ds.pairs("test", RECORDING_PROTOCOL, with_clip=True)), plain, 5)
    _check_clips(list(ds.pairs_range("test", RECORDING_PROTOCOL, 4, 9, with_clip=True)), plain, 5)


def test_the_replay_keeps_each_frame_once():
    ds = SyntheticDataset(SMALL)
    replay = Replay(ds, PAPER, 30, budget_mb=64, with_clip=True)
    first = list(replay)
    assert replay.store is not None and len(replay.store) == 30 + PAPER.frame_step  # frames 0..34, once each
    assert replay.store.nbytes == len(replay.store) * first[0].first.nbytes
    again = list(replay)
    for a, b in zip(first, again):
        assert a.pair_id == b.pair_id and b.truth_extra == {}
        assert all(np.array_equal(x, y) for x, y in zip(a.clip, b.clip))
    assert np.shares_memory(again[0].clip[1], again[1].clip[0]) and np.shares_memory(again[1].clip[0], again[1].first)
    small = Replay(ds, PAPER, 30, budget_mb=0, with_clip=True)
    assert len(list(small)) == 30 and small.store is None and small.kept is None


def test_frame_store_keeps_a_copy_once_per_key():
    store, frame = FrameStore(), np.zeros((4, 4, 3), np.uint8)
    kept = store.keep(("s", 0), frame)
    assert store.keep(("s", 0), np.ones_like(frame)) is kept and len(store) == 1
    assert not np.shares_memory(kept, frame) and store.nbytes == frame.nbytes
    with pytest.raises(ValueError):
        Clip("s", [0], [frame])


def _rotating_clips(n_pairs, seed=0, step=5):
    """Pairs with clips of a camera turning at a constant rate, 2-8 degrees per frame."""
    rng = np.random.default_rng(seed)
    pairs = []
    for i in range(n_pairs):
        scene = RotatingScene(seed=seed * 10 + i % 3)
        axis = rng.normal(size=3) * np.array([1.0, 1.0, 0.3])
        axis /= np.linalg.norm(axis)
        per_frame = axis * np.radians(rng.uniform(2.0, 8.0))
        start = -per_frame * step / 2  # the views stay on the scene's canvas
        frames = [scene.render(geometry.rotvec_to_matrix(start) @ geometry.rotvec_to_matrix(per_frame * k))
                  for k in range(step + 1)]
        R = geometry.rotvec_to_matrix(per_frame * step)
        pairs.append(Pair(first=frames[0], second=frames[-1], dt=DT_S, camera=scene.camera,
                          truth=float(np.degrees(np.linalg.norm(per_frame * step)) / DT_S),
                          angular_velocity=geometry.matrix_to_rotvec(R) / DT_S, pair_id=f"r{i}",
                          clip=Clip(f"r{i}", range(step + 1), frames)))
    return pairs


def test_kornia_rotation_clip_recovers_known_rotations():
    pairs = _rotating_clips(12)
    est = KorniaRotationClipEstimator(scene_distance_m=None)  # the scene is a pure rotation
    omega = est.estimate_angular_velocity_batch([p.blind() for p in pairs])
    truth = np.stack([p.angular_velocity for p in pairs])
    err_deg = np.degrees(np.linalg.norm(omega - truth, axis=1)) * DT_S  # degrees per Δt
    assert np.all(np.isfinite(err_deg))
    assert np.median(err_deg) < 0.5 and np.mean(err_deg < 1.5) >= 0.9, err_deg
    speeds = est.estimate_batch([p.blind() for p in pairs[:3]])
    np.testing.assert_allclose(speeds, np.degrees(np.linalg.norm(omega[:3], axis=1)))
    # Without a clip it is the two-frame fit; a step of NaN falls back to it too.
    alone = est.estimate_angular_velocity_batch([pairs[0].blind()])
    two_frame = est.estimate_angular_velocity_batch([Pair(pairs[0].first, pairs[0].second, DT_S, pairs[0].camera)])
    assert np.all(np.isfinite(alone)) and np.all(np.isfinite(two_frame))
    blank = np.zeros_like(pairs[0].first)
    frames = [pairs[0].clip[0], blank, *list(pairs[0].clip)[2:]]
    holed = Pair(pairs[0].first, pairs[0].second, DT_S, pairs[0].camera, clip=Clip("h", range(6), frames))
    np.testing.assert_array_equal(est.estimate_angular_velocity_batch([holed]), two_frame)


def _plan(tmp_path, name, estimators, dataset=f"synthetic:{SMALL}", **kw):
    registry, datasets = plugins.estimator_registry(), plugins.dataset_registry()
    return runner.RunPlan(estimators=registry.select(estimators),
                          datasets=[(datasets.get(n), a) for n, a in runner.parse_dataset_specs(dataset)],
                          protocol=PAPER, out_dir=tmp_path / name, **kw)


def test_input_frames_in_run_json_and_the_leaderboard_and_a_dataset_without_clips_skips(tmp_path):
    status, jobs = runner.run(_plan(tmp_path, "run", "zero,kornia-rotation-clip", limit=16, batch_size=16))
    assert status == "complete" and [j.input_frames for j in jobs] == [2, 6]
    meta = json.loads((tmp_path / "run" / "run.json").read_text())
    assert [j["input_frames"] for j in meta["results"]] == [2, 6]
    table = leaderboard.markdown_table(meta, f"synthetic:{SMALL}")
    header = next(line for line in table.splitlines() if line.startswith("| Estimator"))
    assert "| Input frames |" in header
    rows = {line.split("|")[1].strip(): line.split("|") for line in table.splitlines() if line.startswith("| ")}
    column = header.split("|").index(" Input frames ")
    assert rows["kornia-rotation-clip"][column].strip() == "6" and rows["zero"][column].strip() == "2"
    assert "clip estimators see all 6 frames" in table

    name = run_fixtures.register_rotating_dataset()
    try:
        _, jobs = runner.run(_plan(tmp_path, "toy", "kornia-rotation-clip", dataset="rotating-toy:8"))
    finally:
        plugins.unregister_plugin(name)
    assert jobs[0].status == "skipped" and jobs[0].error == "needs clip, which rotating-toy:8 does not provide"


def test_compare_warns_across_the_two_tracks():
    def meta(*jobs):
        return {"results": [{"estimator": e, "dataset": "d", "input_frames": n} for e, n in jobs]}

    assert track_warnings(meta(("a", 2)), meta(("a", 2), ("b", None))) == []
    both = track_warnings(meta(("kornia-rotation", 2)), meta(("kornia-rotation-clip", 6)))
    assert len(both) == 1 and "both tracks" in both[0] and "kornia-rotation-clip" in both[0]
    changed = track_warnings(meta(("x", 2)), meta(("x", 6)))
    assert any("changed track" in w for w in changed)


def test_process_executor_gives_the_local_predictions_for_a_clip_estimator(tmp_path):
    def plan(name, **kw):
        return _plan(tmp_path, name, "kornia-rotation-clip", limit=48, batch_size=16, **kw)

    assert runner.run(plan("local"))[0] == "complete"
    with executors.ProcessExecutor(workers=2) as pool:
        status, jobs = runner.run(plan("process", shard_size=16), executor=pool)
    assert status == "complete" and jobs[0].tasks["count"] == 3
    read = lambda n: pd.read_csv(tmp_path / n / "predictions.csv", dtype={"pair_id": str})  # noqa: E731
    pd.testing.assert_frame_equal(read("process"), read("local"), check_exact=True)


def test_kornia_rotation_clip_is_total_on_degenerate_clips():
    rng = np.random.default_rng(3)
    shape = (32, 32, 3)
    clips = [
        [np.zeros(shape, np.uint8)] * 6,                                         # blank
        [rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(6)],         # noise
        [np.full(shape, 255, np.uint8), *[rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(5)]],
    ]
    cam = RotatingScene().camera.scaled(32, 32)
    pairs = [Pair(c[0], c[-1], DT_S, cam, clip=Clip(f"d{i}", range(6), c)) for i, c in enumerate(clips)]
    out = KorniaRotationClipEstimator().estimate_angular_velocity_batch(pairs)
    assert out.shape == (3, 3) and out.dtype == np.float64
    assert np.all(np.isfinite(out) | np.isnan(out))


def test_border_share_counts_the_views_top_and_sides():
    """A rotation's flow everywhere but a blob at the bottom (a hand that stays put): the
    rotation owns the border ring, the blob's motion (none) owns none of it."""
    from hmbench_estimators.kornia_rotation_clip import border_share
    cam = RotatingScene().camera
    H_world = geometry.rotation_homography(cam.K, geometry.rotvec_to_matrix(np.radians([0.0, 3.0, 0.0])))
    h, w = cam.height, cam.width
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    q = H_world @ np.stack([xx.ravel(), yy.ravel(), np.ones(h * w)])
    flow = np.stack([(q[0] / q[2]).reshape(h, w) - xx, (q[1] / q[2]).reshape(h, w) - yy], axis=-1).astype(np.float32)
    flow[int(0.6 * h):, int(0.3 * w):int(0.7 * w)] = 0.0  # the blob
    assert border_share(flow, H_world, 4, 1.5) > 0.95
    assert border_share(flow, np.eye(3), 4, 1.5) < 0.05
    assert border_share(flow, None, 4, 1.5) == 0.0


def _clips_with_a_patch(n_pairs, turn_deg, patch_shift_px, seed=0, step=5):
    """Clips of a textured view turning ``turn_deg`` per frame about the vertical, with a
    textured patch over the lower middle of every frame that moves ``patch_shift_px`` per
    frame to the right in the image (0: it moves with the head)."""
    rng = np.random.default_rng(seed)
    pairs = []
    for i in range(n_pairs):
        scene, patch_scene = RotatingScene(seed=seed * 10 + i), RotatingScene(seed=100 + seed * 10 + i)
        per_frame = np.radians([0.0, turn_deg * rng.uniform(0.8, 1.2), 0.0])
        start = -per_frame * step / 2
        patch = patch_scene.render(np.eye(3))[:56, :48]
        frames = []
        for k in range(step + 1):
            frame = scene.render(geometry.rotvec_to_matrix(start) @ geometry.rotvec_to_matrix(per_frame * k)).copy()
            x = 30 + int(round(patch_shift_px * k))
            frame[72:128, x:x + 48] = patch[:, :max(0, min(48, 128 - x))]
            frames.append(frame)
        R = geometry.rotvec_to_matrix(per_frame * step)
        pairs.append(Pair(first=frames[0], second=frames[-1], dt=DT_S, camera=scene.camera,
                          angular_velocity=geometry.matrix_to_rotvec(R) / DT_S, pair_id=f"p{i}",
                          clip=Clip(f"p{i}", range(step + 1), frames)))
    return pairs


def _errors_deg(est, pairs):
    omega = est.estimate_angular_velocity_batch([p.blind() for p in pairs])
    truth = np.stack([p.angular_velocity for p in pairs])
    return np.degrees(np.linalg.norm(np.nan_to_num(omega) - truth, axis=1)) * DT_S  # degrees per Δt


def test_kornia_rotation_clip_follows_the_world_past_what_moves_with_the_head_and_what_moves_on_its_own():
    """An object fixed in the image during a turn, and one moving over a still view: both
    times the view's motion is the head's (version 4's rules took the larger for the world,
    and so the moving patch's motion over a still view)."""
    est = KorniaRotationClipEstimator(scene_distance_m=None)
    held = _errors_deg(est, _clips_with_a_patch(8, turn_deg=4.0, patch_shift_px=0.0))
    assert np.median(held) < 1.0, held
    moving = _clips_with_a_patch(8, turn_deg=0.0, patch_shift_px=6.0, seed=1)
    assert np.median(_errors_deg(est, moving)) < 0.5
    old = KorniaRotationClipEstimator(scene_distance_m=None, track_world=False, pair_fit=False, border_share=2.0,
                                      second_min_coverage=0.15, second_min_gain_deg=2.0)
    assert np.median(_errors_deg(old, moving)) > 2.0
