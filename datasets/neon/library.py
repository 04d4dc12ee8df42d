"""pupil-labs-neon-recording, imported on first use.

The reader is an optional extra (``pip install 'hmbench[neon]'``; ``make setup`` installs it):
nothing imports it at module level, so every other dataset works without it, and ``neon:``
fails with one line saying what to install.
"""

from __future__ import annotations

from typing import Any

from hmbench.errors import HmbenchError

INSTALL = "pip install 'hmbench[neon]'"


def neon() -> Any:
    """The ``pupil_labs.neon_recording`` module.

    Raises:
        HmbenchError: the package is not installed (or does not import).
    """
    try:
        import pupil_labs.neon_recording as module
    except ImportError as exc:
        raise HmbenchError(f"neon: reading Pupil Labs Neon recordings needs pupil-labs-neon-recording ({exc})",
                           hint=f"{INSTALL} (or pip install pupil-labs-neon-recording)") from None
    return module


def raw_packets(data: bytes) -> list[Any]:
    """The IMU packets of one ``extimu psN.raw`` file, parsed by the library's own reader.

    Raises:
        ValueError: the bytes are not a sequence of length-prefixed IMU packets.
    """
    neon()
    from google.protobuf.message import DecodeError
    from pupil_labs.neon_recording.timeseries.imu.imu_timeseries import parse_neon_imu_raw_packets

    try:
        return list(parse_neon_imu_raw_packets(data))
    except (DecodeError, ValueError, IndexError) as exc:
        raise ValueError(str(exc) or type(exc).__name__) from None
