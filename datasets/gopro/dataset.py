"""The ``gopro`` dataset: GoPro MP4 files with their own telemetry as ground truth.

``--datasets gopro:FILE_OR_DIR[?OPTIONS]``: one MP4, or every MP4 in a folder (and below).
Options as for ``recording`` (``train=``, ``test=``, ``train_fraction=``) plus
``lens=wide|medium|narrow|linear|superview`` (these default intrinsics and nothing else),
``lens_profile=FILE_OR_NAME|none`` (a Gyroflow lens profile; by default one is looked up from
the file's model, lens mode and stabilisation, see docs/lens-profiles.md), ``truth=gyro`` (use
GYRO even when the file has CORI/IORI image orientations), and ``intrinsics=FILE`` or ``hfov=DEG``
(intrinsics over all of these, as for ``recording``). ``hmbench predict FILE`` opens a GoPro file with telemetry as
this dataset.

Truth: from ``GYRO`` (integrated on SO(3)) for unstabilized clips. When the file carries
``CORI`` (camera orientation) and ``IORI`` (image orientation relative to the body), as
HERO8+ and MAX do, the image orientation ``CORI x IORI`` is used instead: with HyperSmooth
the picture no longer turns with the body, and the gyro would overstate the image's motion.
Each recording's ``truth_source`` in the results says which was used. The quaternions'
vector parts are read in the GYRO's channel order (not checked on a stabilized sample);
the truth's speed does not depend on that, only ``angular_velocity``'s direction does.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hmbench.errors import HmbenchError
from hmbench_datasets.gopro.lens import camera_for
from hmbench_datasets.gopro.settings import camera_query, read_settings
from hmbench_datasets.gopro.telemetry import (
    IMU_TO_CAMERA,
    Telemetry,
    axis_order,
    channels_to_imu,
    has_telemetry,
    read_telemetry,
)
from hmbench_datasets.recording.dataset import RecordingDataset
from hmbench_datasets.recording.frames import FrameSource, VideoFrames
from hmbench_datasets.recording.problems import fail
from hmbench_datasets.recording.recording import Recording
from hmbench_datasets.recording.rotations import quat_multiply, track_from_gyro, track_from_quaternions

VIDEO_SUFFIXES = (".mp4", ".MP4", ".mov", ".MOV")


def load_gopro(path: Path, name: str, lens: str | None = None, truth: str | None = None,
               lens_profile: str | None = None, profiles: bool = True) -> Recording:
    """One GoPro file as a recording (frames from the video track, truth from its telemetry).

    ``lens_profile`` names a Gyroflow lens profile (``lens.choice``); ``profiles=False`` keeps the
    frames as stored (the user names the camera of those).

    A file cut inside its media data opens with the frames and gyro samples that are whole.

    Raises:
        HmbenchError: unreadable, damaged or truncated file, no telemetry track, a track
            without gyro, or orientation streams of the wrong shape.
    """
    telemetry: Telemetry = read_telemetry(path)
    frames: FrameSource = VideoFrames(path)
    streams = telemetry.streams
    gyro = streams.get("GYRO")
    if gyro is None or gyro.t_s.size < 2:
        raise _no_gyro(path, telemetry)
    if gyro.samples.shape[1] != 3:
        raise fail(path, f"its GYRO samples have {gyro.samples.shape[1]} channels, not 3",
                   "the telemetry is damaged; re-copy the file from the camera")
    order, order_from = axis_order(telemetry.model, gyro.name, gyro.orin)
    axes = IMU_TO_CAMERA @ channels_to_imu(order)
    info = {"model": telemetry.model or "unknown", "firmware": telemetry.firmware,
            "gyro_rate_hz": round(gyro.rate_hz, 3), "gyro_scale": gyro.scale.tolist(), "gyro_units": gyro.units,
            "axis_order": order, "axis_order_from": order_from,
            "timing_residual_s": round(gyro.timing_residual_s, 6)}
    if gyro.units and gyro.units not in ("rad/s",):
        raise fail(path, f"GYRO is in {gyro.units!r}, not rad/s", "report the camera model to hmbench")
    cori, iori = streams.get("CORI"), streams.get("IORI")
    if truth not in (None, "gyro"):
        raise HmbenchError(f"gopro: truth={truth!r}", hint="the only choice is truth=gyro (the default picks "
                                                            "CORI x IORI when present)")
    if cori is not None and iori is not None and truth != "gyro":
        for q_stream in (cori, iori):
            if q_stream.samples.shape[1] < 4:
                raise fail(path, f"its {q_stream.key} samples have {q_stream.samples.shape[1]} channels, not a "
                                 "quaternion's 4", "the telemetry is damaged; add ?truth=gyro to use the gyro")
        n = min(cori.t_s.size, iori.t_s.size)
        q = quat_multiply(cori.samples[:n, :4], iori.samples[:n, :4])
        # CORI/IORI are (w, x, y, z) in the same axis order as GYRO.
        track = track_from_quaternions(cori.t_s[:n], q, axes=axes, source="gopro-cori-iori")
    else:
        track = track_from_gyro(gyro.t_s, gyro.samples, axes=axes, source="gopro-gyro")
    if min(frames.size) <= 0:  # FFmpeg opened the file but found no picture size: no intrinsics either
        raise fail(path, f"its video track reports a {frames.size[0]}x{frames.size[1]} frame size",
                   "the file is damaged; re-copy it from the camera's card, or re-encode it with ffmpeg")
    settings = read_settings(path)
    info["settings"] = {k: settings[k] for k in sorted(settings)}
    if profiles:
        fps = 1.0 / float(np.median(np.diff(frames.times_s)))
        query = camera_query(telemetry.model, settings, frames.size, fps)
        choice = camera_for(path, frames.size[0], frames.size[1], lens, query, lens_profile)
        frames, camera = choice.frames(frames), choice.camera
        info.update(choice.provenance)
    else:
        camera = None
    return Recording(name=name, frames=frames, track=track, camera=camera, info=info)


def _no_gyro(path: Path, telemetry: Telemetry) -> HmbenchError:
    """The error for a file whose telemetry yields fewer than two GYRO samples: cut or damaged, or none recorded."""
    lost = telemetry.payloads - telemetry.payloads_in_file
    why = ([f"{lost} lie past the end of the file (it is truncated)"] if lost else []) + \
          ([f"{telemetry.payloads_damaged} are damaged"] if telemetry.payloads_damaged else [])
    if why:
        return fail(path, f"fewer than two GYRO samples are readable: of its {telemetry.payloads} telemetry "
                          f"payloads, {' and '.join(why)}",
                    "re-copy the file from the camera's card (a copy cut short or damaged in transfer loses "
                    "its telemetry)")
    return fail(path, "its GPMF telemetry has no GYRO samples",
                "use a GoPro HERO5 or later recording straight from the camera (GPS-only or "
                "exported files carry no gyro)")


class GoProDataset(RecordingDataset):
    """GoPro MP4 files; truth from the embedded GPMF gyro (or CORI x IORI when stabilized)."""

    name = "gopro"
    version = "2"  # 2: frames undistorted with a Gyroflow lens profile when one fits
    options = ("train", "test", "train_fraction", "lens", "lens_profile", "truth", "intrinsics", "hfov")

    @classmethod
    def opens(cls, path: Path) -> int:
        """2 for an MP4 with a GPMF telemetry track (``Dataset.opens``); a plain video is ``video``'s."""
        return 2 if path.is_file() and path.suffix in VIDEO_SUFFIXES and has_telemetry(path) else 0

    def _discover(self, root: Path) -> list[Recording]:
        lens, truth = self.opts.get("lens"), self.opts.get("truth")
        # A camera the user names describes the frames as stored: no profile then.
        lens_profile = self.opts.get("lens_profile")
        profiles = not ({"intrinsics", "hfov"} & set(self.opts))
        if root.is_file():
            return [load_gopro(root, root.stem, lens, truth, lens_profile, profiles)]
        if not root.exists():
            raise HmbenchError(f"gopro: {root} does not exist", hint="give a GoPro MP4 file or a folder of them")
        files = sorted(p for p in root.rglob("*") if p.suffix in VIDEO_SUFFIXES and p.is_file())
        if not files:
            raise HmbenchError(f"gopro: no .MP4 files in {root}", hint="give a GoPro MP4 file or a folder of them")
        return [load_gopro(p, p.relative_to(root).with_suffix("").as_posix(), lens, truth, lens_profile, profiles)
                for p in files]
