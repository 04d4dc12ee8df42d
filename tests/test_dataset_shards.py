"""``Dataset.pairs_range``: a shard gives exactly the pairs ``pairs()`` gives at those indices,
reading only the frames it needs where the dataset can seek."""

from __future__ import annotations

import numpy as np
import pytest

from hmbench.protocol import Protocol
from hmbench_datasets.recording import frames as frame_sources
from hmbench_datasets.recording.dataset import RecordingDataset
from hmbench_datasets.synthetic.dataset import SyntheticDataset
from hmbench_datasets.synthetic.sequence import FrameRenderer
from tests.fakes import TinyDataset
from tests.test_recording import PROTOCOL as RECORDING_PROTOCOL
from tests.test_recording import make_recording

SMALL = Protocol(width=32, height=32)


def _same(a, b):
    assert [p.pair_id for p in a] == [p.pair_id for p in b]
    for p, q in zip(a, b):
        assert np.array_equal(p.first, q.first) and np.array_equal(p.second, q.second)
        assert p.truth == q.truth and p.dt == q.dt and p.meta == q.meta
        assert np.array_equal(p.angular_velocity, q.angular_velocity)


def test_a_synthetic_shard_across_sequences_renders_only_its_frames(monkeypatch):
    ds = SyntheticDataset("lab:train_pairs=45:test_pairs=10")  # three train sequences of 15 pairs
    everything = list(ds.pairs("train", SMALL, with_flow=False))
    rendered: list[int] = []
    render_frames = FrameRenderer.render_frames
    monkeypatch.setattr(FrameRenderer, "render_frames",
                        lambda self, frames, *a, **kw: rendered.extend(frames) or render_frames(self, frames, *a, **kw))
    shard = list(SyntheticDataset("lab:train_pairs=45:test_pairs=10").pairs_range("train", SMALL, 12, 33,
                                                                                 with_flow=False))
    _same(shard, everything[12:33])
    assert {p.meta["sequence"] for p in shard} == {"train/s0", "train/s1", "train/s2"}
    assert len(rendered) == len(set(shard_frames(shard))) < 2 * len(shard)
    assert ds.seekable


def shard_frames(pairs):
    return [(p.meta["sequence"], f) for p in pairs for f in (p.meta["frame0"], p.meta["frame1"])]


def test_a_synthetic_shard_past_the_end_is_cut_short():
    ds = SyntheticDataset("lab:train_pairs=30:test_pairs=20")
    assert [p.pair_id for p in ds.pairs_range("test", SMALL, 15, 40, with_flow=False)] == \
        [p.pair_id for p in list(ds.pairs("test", SMALL, with_flow=False))[15:]]


def test_a_recording_shard_reads_only_the_image_files_its_pairs_need(tmp_path, monkeypatch):
    root = tmp_path / "recs"
    make_recording(root / "a", n=20)
    make_recording(root / "b", n=16)
    ds = RecordingDataset(str(root))
    everything = list(ds.pairs("test", RECORDING_PROTOCOL))
    read: list[int] = []
    original = frame_sources.ImageFrames._read
    monkeypatch.setattr(frame_sources.ImageFrames, "_read", lambda self, k: read.append(k) or original(self, k))
    shard = list(ds.pairs_range("test", RECORDING_PROTOCOL, 10, 19))
    _same(shard, everything[10:19])
    assert {p.meta["sequence"] for p in shard} == {"a", "b"}
    assert len(read) == len(set(shard_frames(shard)))
    assert ds.seekable


def test_a_video_recording_shard_gives_the_same_pairs_and_is_not_called_seekable(tmp_path):
    ds = RecordingDataset(str(make_recording(tmp_path / "v", n=24, kind="video")))
    everything = list(ds.pairs("test", RECORDING_PROTOCOL))
    _same(list(ds.pairs_range("test", RECORDING_PROTOCOL, 7, 15)), everything[7:15])
    assert not ds.seekable


@pytest.mark.parametrize("start,stop", [(0, 5), (5, 17), (30, 40)])
def test_a_dataset_that_cannot_seek_falls_back_to_streaming(start, stop):
    ds = TinyDataset("30")
    assert not ds.seekable
    assert [p.pair_id for p in ds.pairs_range("test", SMALL, start, stop)] == \
        [p.pair_id for p in list(ds.pairs("test", SMALL))[start:stop]]
