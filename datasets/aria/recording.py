"""One Aria VRS file as a ``recording.Recording``: the chosen camera's rectified frames and their truth.

Truth comes from the MPS trajectory when one is found (or named), else from the right
IMU's gyro (``truth=`` forces either). Both are rotated into the rectified camera's frame
with the factory calibration, so ``Pair.angular_velocity`` is in hmbench's camera frame;
the pairs themselves are planned by ``recording.recording.plan_pairs``, which keeps a pair
only where the track covers both frames without a gap.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from hmbench.errors import HmbenchError
from hmbench_datasets.aria.frames import AriaFrames
from hmbench_datasets.aria.imu import gyro_track
from hmbench_datasets.aria.library import open_vrs
from hmbench_datasets.aria.rectify import DEFAULT_FOV_DEG, rectifier
from hmbench_datasets.aria.streams import CAMERAS, stream_labels, times_s
from hmbench_datasets.aria.trajectory import find_trajectory, lone_vrs, read_trajectory, trajectory_candidates
from hmbench_datasets.recording.problems import fail, warn
from hmbench_datasets.recording.recording import Recording
from hmbench_datasets.recording.rotations import OrientationTrack

TRUTHS = ("trajectory", "gyro")


def load_aria(path: Path, name: str, camera: str = "camera-rgb", truth: str | None = None,
              trajectory: Path | None = None, fov_deg: float = DEFAULT_FOV_DEG) -> Recording:
    """Open one VRS file.

    Args:
        path: the ``.vrs`` file.
        name: the recording's name in pair ids.
        camera: the camera's sensor label (``CAMERAS``' values).
        truth: ``"trajectory"``, ``"gyro"`` or None (the trajectory when there is one).
        trajectory: an MPS trajectory CSV named by the user, over the ones found beside the file.
        fov_deg: the rectified pinhole's horizontal field of view.

    Raises:
        HmbenchError: an unreadable file, no such camera (or too few frames), no
            calibration, a trajectory asked for but absent, or truth that misses the video.
    """
    check_truth(truth)
    provider = open_vrs(path)
    streams = stream_labels(provider)
    stream = streams.get(camera)
    if stream is None:
        have = [key for key, label in CAMERAS.items() if label in streams]
        raise fail(path, f"has no {camera} stream (camera={_choice(camera)})",
                   f"its cameras: {', '.join('camera=' + k for k in have)}" if have else
                   "it holds no camera streams (e.g. Ego-Exo4D's *_noimagestreams.vrs); "
                   "use the recording's full VRS file")
    t = times_s(provider, stream)
    if t.size < 2:
        raise fail(path, f"its {camera} stream has {t.size} frame(s); a pair needs at least two",
                   "the file may be cut short: re-download it, or choose another camera=")
    if np.any(np.diff(t) <= 0):
        raise fail(path, f"its {camera} frame times do not increase", "the file is damaged; re-download it")
    device = provider.get_device_calibration()
    source = device.get_camera_calib(camera) if device is not None else None
    if source is None:
        raise fail(path, f"has no factory calibration for {camera}",
                   "use the recording as the device wrote it (the calibration sits in the VRS file)")
    rect = rectifier(source, fov_deg)
    if rect.valid_fraction < 0.999:
        warn(path, f"the {camera} lens sees only {rect.valid_fraction:.0%} of a {fov_deg:g} deg pinhole; "
             "the rest of every frame is black", "choose a smaller fov_deg=")
    frames = AriaFrames(path, provider, stream, camera, t, rect)
    track, info = _truth(path, provider, device, rect.R_device_camera, truth, trajectory)
    _check_overlap(info.get("truth_file") or path, track, t)
    info = {"camera_time_offset_s": float(source.get_time_offset_sec_device_camera()), **info}
    return Recording(name=name, frames=frames, track=track, camera=rect.camera, info=info)


def _choice(label: str) -> str:
    return next((k for k, v in CAMERAS.items() if v == label), label)


def check_truth(truth: str | None) -> str | None:
    """``truth=`` as given: ``"trajectory"``, ``"gyro"`` or None.

    Raises:
        HmbenchError: anything else.
    """
    if truth not in (None, *TRUTHS):
        raise HmbenchError(f"aria: truth={truth!r} is not a source of truth",
                           hint="choose truth=trajectory or truth=gyro (by default the trajectory when there "
                                "is one, else the gyro)")
    return truth


def _truth(path: Path, provider: Any, device: Any, R_device_camera: np.ndarray, truth: str | None,
           named: Path | None) -> tuple[OrientationTrack, dict[str, Any]]:
    """The track the pairs' truth comes from, and its description."""
    found = named if named is not None else find_trajectory(path)
    if named is not None and not named.is_file():
        raise fail(named, "trajectory not found", "check the path given as trajectory=")
    if truth == "trajectory" and found is None:
        looked = ", ".join(os.path.relpath(p, path.parent) for p in trajectory_candidates(path))
        shared = "" if lone_vrs(path) else \
            "; the shared names (closed_loop_trajectory.csv, mps/slam/...) count only beside a lone .vrs file"
        raise fail(path, f"truth=trajectory, but no MPS trajectory sits beside it (looked for {looked}{shared})",
                   f"put {path.stem}.closed_loop_trajectory.csv beside it, name it with trajectory=FILE, "
                   "or use truth=gyro")
    if found is not None and truth != "gyro":
        axes = R_device_camera.T  # v_camera = R_camera_device v_device
        return read_trajectory(found, axes), {"truth_file": str(found), "truth_bytes": found.stat().st_size}
    return gyro_track(path, provider, device, R_device_camera)


def _check_overlap(where: Path | str, track: OrientationTrack, frame_t_s: np.ndarray) -> None:
    """Raise when the track misses the frames entirely; warn when it covers less than 80 % of them."""
    t = track.t_s
    if t[-1] < frame_t_s[0] or t[0] > frame_t_s[-1]:
        raise fail(where, f"its {track.source} times {t[0]:.3f}..{t[-1]:.3f} s do not overlap the frames' "
                   f"{frame_t_s[0]:.3f}..{frame_t_s[-1]:.3f} s (device clock)",
                   "use the trajectory MPS made for this very recording, or truth=gyro"
                   if track.source == "trajectory" else "the file is damaged; re-download it")
    outside = int(np.sum(track.segment(frame_t_s) < 0))
    if outside > 0.2 * frame_t_s.size:
        warn(where, f"the {track.source} covers only {frame_t_s.size - outside} of {frame_t_s.size} frame times",
             "pairs outside it are skipped")
