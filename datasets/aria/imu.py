"""Truth from an Aria IMU's gyro: rectified with the factory calibration, on the camera's clock and axes.

The VRS file stores the gyro as the sensor read it. The factory calibration's linear model
rectifies it, ``omega = M^-1 (raw - bias)`` (what ``ImuCalibration.raw_to_rectified_gyro``
computes, here for all samples at once), in the IMU's own frame. The IMU stamps a sample
``TimeOffsetSec_Device_Gyro`` after the instant it measured (about 4 ms on the right IMU),
so that offset is taken off its times. The samples are integrated on SO(3) by
``recording.rotations.track_from_gyro``, under the same gap rules as a ``recording``.

Convention: ``axes = R_camera_device @ R_device_imu`` turns the IMU frame's rotations into the
camera's frame (x right, y down, z forward in the rectified, upright frame).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hmbench_datasets.aria.streams import IMU, gyro_raw_rad_s, stream_labels, times_s
from hmbench_datasets.recording.problems import fail
from hmbench_datasets.recording.rotations import OrientationTrack, track_from_gyro


def rectified_gyro(imu_calibration: Any, raw_rad_s: np.ndarray) -> np.ndarray:
    """(K, 3) raw gyro samples -> (K, 3) rectified angular velocity in the IMU frame, rad/s."""
    model = imu_calibration.get_gyro_model()
    M = np.asarray(model.get_rectification(), dtype=np.float64).reshape(3, 3)
    bias = np.asarray(model.get_bias(), dtype=np.float64).ravel()
    return np.linalg.solve(M, (np.asarray(raw_rad_s, dtype=np.float64) - bias).T).T


def gyro_track(path: Path, provider: Any, device_calibration: Any,
               R_device_camera: np.ndarray) -> tuple[OrientationTrack, dict[str, Any]]:
    """The right IMU's gyro as an orientation track, and what it was made of (for the config).

    Args:
        path: the VRS file (for messages).
        provider: its open ``VrsDataProvider``.
        device_calibration: its ``DeviceCalibration``.
        R_device_camera: (3, 3) the chosen camera's rotation into the device frame.

    Raises:
        HmbenchError: no IMU stream, no calibration for it, or fewer than two samples.
    """
    stream = stream_labels(provider).get(IMU)
    if stream is None:
        raise fail(path, f"has no {IMU} stream, so no gyro to take truth from",
                   "put the recording's MPS closed_loop_trajectory.csv beside it (see docs/aria.md)")
    calib = device_calibration.get_imu_calib(IMU)
    if calib is None:
        raise fail(path, f"its factory calibration has no {IMU}", "use the recording as the device wrote it")
    t = times_s(provider, stream)
    if t.size < 2:
        raise fail(path, f"its {IMU} stream has {t.size} sample(s); truth needs at least two",
                   "put the recording's MPS closed_loop_trajectory.csv beside it, or use a longer recording")
    offset_s = float(calib.get_time_offset_sec_device_gyro())
    omega = rectified_gyro(calib, gyro_raw_rad_s(provider, stream))
    R_device_imu = np.asarray(calib.get_transform_device_imu().rotation().to_matrix(), dtype=np.float64).reshape(3, 3)
    axes = np.asarray(R_device_camera, dtype=np.float64).T @ R_device_imu
    order = np.argsort(t, kind="stable")
    t, omega = t[order], omega[order]
    keep = np.concatenate([[True], np.diff(t) > 0])
    track = track_from_gyro(t[keep] - offset_s, omega[keep], axes=axes, source="gyro")
    info = {"imu": IMU, "imu_stream": str(stream), "gyro_samples": int(keep.sum()),
            "gyro_rate_hz": round(float(1.0 / np.median(np.diff(t[keep]))), 3),
            "gyro_time_offset_s": offset_s}
    return track, info
