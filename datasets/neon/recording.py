"""One Neon recording folder as ``Recording``s: one per part with a scene video, truth from the gyro.

Read with pupil-labs-neon-recording (``library.neon().open``): ``.imu`` (``time`` in ns,
``angular_velocity`` in deg/s) and ``.calibration`` (the scene camera's matrix and its eight
distortion coefficients, OpenCV's rational model). The scene video is decoded by hmbench's
video reader (``recording.frames.VideoFrames``), each frame at its ``.time`` timestamp, and
undistorted with that calibration before the protocol's resize (``lens.undistort``): the
pairs' camera is the calibration's pinhole (its own matrix, the frame size kept).

Mounting: Pupil Labs documents the IMU as turned 102° about its x axis against the scene
camera (a 90° turn from the IMU's y-forward, z-up axes to the camera's z-forward, y-down
ones, and the camera pitched 12° down; their "IMU transformations" guide:
``scene_to_imu = Rx(-102°)``). So ``v_camera = Rx(+102°) v_imu`` (``IMU_TO_CAMERA``).

Convention: camera axes x right, y down, z forward (the undistorted scene camera's), as for
every hmbench dataset. Times are seconds from the first scene frame of the folder.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from hmbench_datasets.lens.profile import STANDARD
from hmbench_datasets.lens.undistort import UndistortedFrames, Undistorter
from hmbench_datasets.neon.files import NeonFolder, read_times, scan
from hmbench_datasets.neon.library import neon
from hmbench_datasets.recording.frames import VideoFrames
from hmbench_datasets.recording.problems import fail, warn
from hmbench_datasets.recording.recording import Recording
from hmbench_datasets.recording.rotations import OrientationTrack, track_from_gyro

MOUNT_DEG = 102.0


def rotation_x(angle_deg: float) -> np.ndarray:
    """(3, 3) rotation by ``angle_deg`` about x (right-handed)."""
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


#: ``v_camera = IMU_TO_CAMERA @ v_imu`` (see the module docstring).
IMU_TO_CAMERA = rotation_x(MOUNT_DEG)
_FIX = "copy the recording folder again from the Companion device or Pupil Cloud (native format)"


def load_neon(folder: Path, name: str) -> list[Recording]:
    """The parts of one Neon folder that have a scene video, as recordings named ``name``
    (``name/psN`` when there are several).

    Raises:
        HmbenchError: a missing or damaged IMU, time or calibration file (see
            ``files.scan``), or one the library cannot read (the message names it).
    """
    found = scan(folder)
    library = neon()
    try:
        rec = library.open(folder)
    except (OSError, ValueError) as exc:
        raise fail(folder, f"pupil-labs-neon-recording cannot open it ({exc})", _FIX) from None
    t_imu_ns, omega_deg_s = read_gyro(found, rec)
    K, D = read_calibration(found, rec)
    origin_ns = int(read_times(found.parts[min(found.parts)].video_time)[0])
    track = gyro_track(t_imu_ns, omega_deg_s, origin_ns)
    out = []
    for n, part in sorted(found.parts.items()):
        frames = VideoFrames(part.video, f"the Neon folder {folder}")
        t_ns = read_times(part.video_time)
        if t_ns.size != frames.times_s.size:
            warn(part.video_time, f"has {t_ns.size} timestamps for {frames.times_s.size} frames of {part.video.name}",
                 f"the first {min(t_ns.size, frames.times_s.size)} are paired")
        m = min(t_ns.size, frames.times_s.size)
        if m < 2:
            raise fail(part.video, f"has {m} frame(s) with a timestamp; a pair needs two", _FIX)
        frames.times_s = (t_ns[:m] - origin_ns) * 1e-9
        frames.timing = f"{part.video_time.name} (Neon timestamps)"
        undistort = Undistorter(_at_size(K, frames.size, found.calibration), D, STANDARD, frames.size,
                                {"calibration": str(found.calibration)})
        info = {"neon_folder": str(folder), "part": n, "video_time": str(part.video_time),
                "imu_files": [str(p) for p in found.imu_files],
                "imu_samples": int(t_imu_ns.size), "imu_mount_deg": MOUNT_DEG,
                "gyro_rate_hz": round(float(1e9 / np.median(np.diff(t_imu_ns))), 3),
                "device": rec.info.get("android_device_model"), "module_serial": rec.info.get("module_serial_number"),
                "data_format": rec.info.get("data_format_version")}
        label = name if len(found.parts) == 1 else f"{name}/ps{n}"
        out.append(Recording(name=label, frames=UndistortedFrames(frames, undistort), track=track,
                             camera=undistort.camera, info=info))
    return out


def read_gyro(found: NeonFolder, rec: Any) -> tuple[np.ndarray, np.ndarray]:
    """(K,) int64 ns times and (K, 3) float64 deg/s angular velocity of every IMU sample, in time order.

    Raises:
        HmbenchError: the library cannot read the IMU files, or reads another count of
            samples than their timestamps.
    """
    imu_files = ", ".join(p.name for p in found.imu_files)
    try:
        imu = rec.imu
        t = np.asarray(imu.time, dtype=np.int64)
        omega = np.asarray(imu.angular_velocity, dtype=np.float64).reshape(-1, 3)
    except Exception as exc:  # the library wraps every failure in its SensorError
        cause = exc.__cause__ or exc
        raise fail(found.path, f"pupil-labs-neon-recording cannot read its IMU ({imu_files}): {cause}", _FIX) from None
    expected = sum(v.size for v in found.imu_times_ns.values())
    if t.size != expected or omega.shape[0] != t.size:
        raise fail(found.path, f"the library reads {omega.shape[0]} IMU samples with {t.size} timestamps from "
                               f"{imu_files}, whose .time files hold {expected}", _FIX)
    if not np.all(np.isfinite(omega)):
        raise fail(found.path, f"{int((~np.isfinite(omega)).any(axis=1).sum())} IMU samples are not numbers",
                   _FIX)
    order = np.argsort(t, kind="stable")
    t, omega = t[order], omega[order]
    keep = np.concatenate([[True], np.diff(t) > 0])  # a repeated timestamp adds nothing to integrate
    if keep.sum() < 2:
        raise fail(found.path, "its IMU has fewer than two samples", "record with the IMU on")
    return t[keep], omega[keep]


def read_calibration(found: NeonFolder, rec: Any) -> tuple[np.ndarray, np.ndarray]:
    """The scene camera's (3, 3) matrix and (8,) distortion coefficients.

    Raises:
        HmbenchError: the calibration cannot be read or is not a camera.
    """
    try:
        calibration = rec.calibration
        K = np.asarray(calibration.scene_camera_matrix, dtype=np.float64).reshape(3, 3)
        D = np.asarray(calibration.scene_distortion_coefficients, dtype=np.float64).ravel()
    except Exception as exc:  # a short or damaged file fails inside numpy
        raise fail(found.calibration, f"cannot be read as a Neon calibration ({exc})", _FIX) from None
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(D)) and K[0, 0] > 0 and K[1, 1] > 0 and D.size == 8
            and K[2, 2] == 1.0):
        raise fail(found.calibration, f"does not hold a camera (matrix {K.tolist()}, {D.size} coefficients)", _FIX)
    return K, D


def _at_size(K: np.ndarray, size: tuple[int, int], calibration: Path) -> np.ndarray:
    """The calibration (made at Neon's 1600x1200) for frames of ``size``, scaled when they differ."""
    native = (1600, 1200)
    if tuple(size) == native:
        return K
    warn(calibration, f"is for {native[0]}x{native[1]} scene frames; these are {size[0]}x{size[1]}",
         "it is scaled to them")
    out = K.copy()
    out[0] *= size[0] / native[0]
    out[1] *= size[1] / native[1]
    out[2] = [0.0, 0.0, 1.0]
    return out


def gyro_track(t_ns: np.ndarray, omega_deg_s: np.ndarray, origin_ns: int) -> OrientationTrack:
    """The gyro integrated on SO(3), times in seconds from ``origin_ns``, rotations in camera axes.

    Gaps (a step longer than five median sample intervals, e.g. between parts) are not
    integrated across; no pair may span one.
    """
    t_s = (t_ns - origin_ns) * 1e-9
    return track_from_gyro(t_s, np.radians(omega_deg_s), axes=IMU_TO_CAMERA, source="neon-gyro")
