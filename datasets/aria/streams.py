"""Which VRS streams hold the chosen camera and IMU, and their sample times.

A Project Aria (Gen1) VRS file names its streams by sensor label: the RGB camera
(``camera-rgb``, stream 214-1), the two SLAM cameras (``camera-slam-left`` 1201-1 and
``camera-slam-right`` 1201-2), the two IMUs (``imu-right`` 1202-1 at 1 kHz and ``imu-left``
1202-2 at 800 Hz), plus eye-tracking cameras, microphones, magnetometer and barometer.
The factory calibration uses the same labels.

Times are the device clock's capture timestamps, in seconds: for a camera the middle of
the exposure (for the rolling-shutter RGB camera, of its middle row), for an IMU the time
it stamped the sample.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hmbench.errors import HmbenchError
from hmbench_datasets.aria.library import aria

#: ``camera=`` choices -> the sensor label of their stream and calibration.
CAMERAS = {"rgb": "camera-rgb", "slam-left": "camera-slam-left", "slam-right": "camera-slam-right"}
#: The IMU whose gyro gives truth without a trajectory: the right one samples at 1 kHz.
IMU = "imu-right"


def camera_label(choice: str | None) -> str:
    """The sensor label for a ``camera=`` choice (default ``rgb``).

    Raises:
        HmbenchError: an unknown choice, with the valid ones.
    """
    key = "rgb" if choice is None else choice
    if key not in CAMERAS:
        raise HmbenchError(f"aria: camera={choice!r} is not an Aria camera",
                           hint=f"choose camera={', camera='.join(CAMERAS)} (the RGB camera is the default)")
    return CAMERAS[key]


def stream_labels(provider: Any) -> dict[str, Any]:
    """Sensor label -> ``StreamId`` of every stream in the file (``"camera-rgb"`` -> 214-1)."""
    return {provider.get_label_from_stream_id(s): s for s in provider.get_all_streams()}


def times_s(provider: Any, stream: Any) -> np.ndarray:
    """(N,) float64 capture times of a stream's samples on the device clock, seconds."""
    lib = aria()
    ns = np.asarray(provider.get_timestamps_ns(stream, lib.TimeDomain.DEVICE_TIME), dtype=np.int64)
    return ns.astype(np.float64) * 1e-9


def gyro_raw_rad_s(provider: Any, stream: Any) -> np.ndarray:
    """(K, 3) float64 gyro samples of an IMU stream as stored (before the factory rectification), rad/s.

    One library call per sample (about 5 us): an hour at 1 kHz takes some 20 s.
    """
    n = int(provider.get_num_data(stream))
    out = np.empty((n, 3), dtype=np.float64)
    for k in range(n):
        out[k] = provider.get_imu_data_by_index(stream, k).gyro_radsec
    return out
