"""One recording: frames with times, an orientation track on the same clock, intrinsics.

``plan_pairs`` decides which pairs exist for a frame step and stride, and their truth, from
timestamps alone (nothing is decoded): a pair is kept only when the sensor covers both of
its frame times without a gap in between; the others are counted by reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hmbench.pair import Camera
from hmbench_datasets.recording.frames import FrameSource, ImageFrames, VideoFrames
from hmbench_datasets.recording.manifest import Manifest, load_manifest
from hmbench_datasets.recording.problems import fail, warn
from hmbench_datasets.recording.rotations import OrientationTrack, track_from_gyro, track_from_quaternions
from hmbench_datasets.recording.tables import read_gyro, read_orientation

SKIP_REASONS = ("not_covered", "sensor_gap", "split_boundary", "truncated")


@dataclass
class Recording:
    """Frames, their sensor track on the video clock, and what identifies them.

    Attributes:
        name: unique within a dataset (the folder or file name); prefixes pair ids.
        frames: the picture source.
        track: orientations with times already on the video clock
            (``t_video = t_sensor - time_offset_s``); None for footage without a sensor.
        camera: intrinsics at ``camera.width x camera.height``, or None.
        split: ``"train"``, ``"test"`` or None (decided by the dataset).
        time_offset_s: the offset applied to the sensor times.
        info: files, sizes, sources: goes into the dataset's config and fingerprint.
    """

    name: str
    frames: FrameSource
    track: OrientationTrack | None
    camera: Camera | None
    split: str | None = None
    time_offset_s: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)

    def describe(self) -> dict[str, Any]:
        """Protocol-independent summary: sources, coverage, gaps."""
        t = self.frames.times_s
        track = self.track
        outside = int(t.size if track is None else np.sum(track.segment(t) < 0))
        return {"name": self.name, "split": self.split, "truth_source": None if track is None else track.source,
                "time_offset_s": self.time_offset_s, "frames": int(t.size),
                "duration_s": round(float(t[-1] - t[0]), 6),
                "frames_outside_sensor": outside, "sensor_gaps": 0 if track is None else int(len(track.gaps)),
                "camera": None if self.camera is None else [self.camera.fx, self.camera.fy, self.camera.cx,
                                                             self.camera.cy, self.camera.width, self.camera.height],
                **self.frames.info(), **self.info}


@dataclass
class PairPlan:
    """The pairs of one recording under one frame step and stride.

    Arrays are (M,): frame indices ``i0``, ``i1``; times ``t0_s``, ``t1_s``; ``truth_deg_s``
    (NaN where the sensor does not cover the pair, see ``plan_pairs``' ``every``);
    ``omega_rad_s`` is (M, 3) in the first camera's frame. ``skipped`` counts dropped
    candidates by reason (``SKIP_REASONS``).
    """

    i0: np.ndarray
    i1: np.ndarray
    t0_s: np.ndarray
    t1_s: np.ndarray
    truth_deg_s: np.ndarray
    omega_rad_s: np.ndarray
    skipped: dict[str, int]

    def select(self, keep: np.ndarray) -> PairPlan:
        return PairPlan(self.i0[keep], self.i1[keep], self.t0_s[keep], self.t1_s[keep], self.truth_deg_s[keep],
                        self.omega_rad_s[keep], dict(self.skipped))

    @property
    def n(self) -> int:
        return int(self.i0.size)


def plan_pairs(rec: Recording, frame_step: int, stride: int, every: bool = False) -> PairPlan:
    """Candidate pairs ``(i, i + frame_step)`` every ``stride`` frames, kept where the sensor covers them.

    ``every`` keeps the others too, with NaN truth (what ``hmbench predict`` reads: truth is
    never needed there); nothing is then counted as skipped.
    """
    t = rec.frames.times_s
    i0 = np.arange(0, max(t.size - frame_step, 0), stride, dtype=np.int64)
    i1 = i0 + frame_step
    t0, t1 = t[i0], t[i1]
    if rec.track is None:
        not_covered, gap = np.ones(i0.size, dtype=bool), np.zeros(i0.size, dtype=bool)
    else:
        s0, s1 = rec.track.segment(t0), rec.track.segment(t1)
        not_covered = (s0 < 0) | (s1 < 0)
        gap = ~not_covered & (s0 != s1)
    known = ~not_covered & ~gap
    keep = np.ones(i0.size, dtype=bool) if every else known
    i0, i1, t0, t1, known = i0[keep], i1[keep], t0[keep], t1[keep], known[keep]
    rotvec = np.full((i0.size, 3), np.nan)
    if rec.track is not None and known.any():  # without a track nothing is known
        rotvec[known] = rec.track.relative_rotvec(t0[known], t1[known])
    dt = t1 - t0
    omega = rotvec / dt[:, None]
    truth = np.degrees(np.linalg.norm(rotvec, axis=1)) / dt
    skipped = {"not_covered": 0, "sensor_gap": 0} if every else \
        {"not_covered": int(not_covered.sum()), "sensor_gap": int(gap.sum())}
    return PairPlan(i0, i1, t0, t1, truth, omega, skipped)


def _stat(path: Path) -> dict[str, Any]:
    st = path.stat()
    return {"file": str(path), "bytes": st.st_size, "mtime": st.st_mtime}


def load_recording(manifest_path: str | Path, name: str | None = None) -> Recording:
    """Open the recording a ``recording.json`` describes.

    Ground truth comes from the gyro when the manifest has one (``truth_source`` may choose
    the orientation instead): raw angular rate gives the rotation over a short interval
    without the smoothing and lag of a fused orientation.

    Raises:
        HmbenchError: any missing or malformed file, or no overlap between frames and sensor.
    """
    m: Manifest = load_manifest(manifest_path, name)
    named = f"in {m.path}"
    if m.video is not None:
        frames: FrameSource = VideoFrames(m.video, f'"video" {named}')
    else:
        # load_manifest sets both when there is no video
        assert m.frames_times is not None and m.frames_dir is not None
        frames = ImageFrames(m.frames_times, m.frames_dir, f'"frames" {named}')
    source = m.truth_source or ("gyro" if m.gyro is not None else "orientation")
    spec = m.gyro if source == "gyro" else m.orientation
    if spec is None:  # load_manifest refuses a manifest without the sensor truth_source names
        raise fail(m.path, f'names no "{source}" sensor', f'add "{source}": {{"file": "{source}.csv"}}')
    if source == "gyro":
        t, w, _ = read_gyro(spec.file, f'"gyro" {named}')
        if t.size < 2:
            raise fail(spec.file, "needs at least two samples", "record the gyro over the whole video")
        track = track_from_gyro(t - m.time_offset_s, w, max_gap_s=spec.max_gap_s, axes=spec.axes, source="gyro")
    else:
        t, q, _ = read_orientation(spec.file, f'"orientation" {named}')
        if t.size < 2:
            raise fail(spec.file, "needs at least two samples", "record the orientation over the whole video")
        track = track_from_quaternions(t - m.time_offset_s, q, max_gap_s=spec.max_gap_s, axes=spec.axes,
                                       source="orientation")
    rec = Recording(name=m.name, frames=frames, track=track, camera=m.camera, split=m.split,
                    time_offset_s=m.time_offset_s, info={"manifest": str(m.path), "sensor": _stat(spec.file),
                                                         **({"intrinsics": m.camera_kind} if m.camera else {})})
    ft = frames.times_s
    if track.t_s[-1] < ft[0] or track.t_s[0] > ft[-1]:
        raise fail(spec.file, f"sensor times {track.t_s[0]:.3f}..{track.t_s[-1]:.3f} s (after time_offset_s "
                   f"{m.time_offset_s:g}) do not overlap the frames' {ft[0]:.3f}..{ft[-1]:.3f} s",
                   "check the units (seconds) and time_offset_s (t_video = t_sensor - offset); "
                   "`hmbench sync` estimates the offset")
    outside = int(np.sum(track.segment(ft) < 0))
    if outside > 0.2 * ft.size:
        warn(spec.file, f"the sensor covers only {ft.size - outside} of {ft.size} frame times",
             "pairs outside it are skipped; check time_offset_s")
    # The camera is checked against the frames' size where every source's camera is
    # (RecordingDataset, intrinsics.camera_at_frames).
    return rec
