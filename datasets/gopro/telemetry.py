"""GoPro telemetry from an MP4: the GPMF payloads of the "GoPro MET" track, with sample times.

Timing: GPMF stores no per-sample time. Each payload is one sample of the MP4 ``meta`` track
(typically 1.001 s), and the track's ``stts`` gives its start time. The sensor's true rate
differs from its nominal one by up to ~1 %, so it is *fitted*: a straight line through
(samples delivered before payload k, start time of payload k) over all payloads gives the
time of every sample. The last payload is usually cut short by the end of the recording;
its samples get times from the fitted rate, not spread over the payload's nominal duration.

Axis order: the three channels of ``GYRO`` are stored in a model-specific order of GoPro's
IMU axes (``ORIN`` says so from HERO8 on; ``MODEL_AXIS_ORDER`` holds the documented orders
of earlier models). ``IMU_TO_CAMERA`` then maps GoPro's IMU axes to hmbench's camera axes.

Per-frame streams (``CORI``, ``IORI``: one sample per video frame) with exactly one sample
per frame take the frames' times instead: at 30 Hz a payload boundary shifts the fitted
rate by a sample in 30, the frames' own times are exact.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hmbench.errors import HmbenchError
from hmbench_datasets.gopro import gpmf
from hmbench_datasets.recording import mp4
from hmbench_datasets.recording.problems import note

PER_FRAME_KEYS = {"CORI", "IORI", "GRAV"}
# Firmware prefix (udta FIRM, e.g. "HD5.02.02.00.00") -> model name.
MODELS = {
    "HD5": "HERO5 Black", "HD6": "HERO6 Black", "HD7": "HERO7 Black", "HD8": "HERO8 Black",
    "HD9": "HERO9 Black", "H19": "GoPro MAX",  # MAX firmware is H19.*; HERO9's is HD9.*
    "H21": "HERO10 Black", "H22": "HERO11 Black", "H23": "HERO12 Black", "FS1": "Fusion",
}
# Documented GYRO/ACCL channel order of models without ORIN (GoPro's GPMF documentation);
# compact form: a letter per channel naming GoPro's IMU axis, lower case = negated.
MODEL_AXIS_ORDER = {
    "HERO5 Black": "ZXY",  # "Data order Z,X,Y"; also HERO5 Session
    "HERO6 Black": "YxZ",  # "Data order Y,-X,Z"
    "HERO7 Black": "YxZ",  # inherits HERO6
    "Fusion": "yXZ",       # "Data order -Y,X,Z"
}
# GoPro's IMU axes in hmbench's camera frame (x right, y down, z forward): camera = M @ imu.
# GoPro's HERO5 stream names say "(up/down, right/left, forward/back)" for channels Z,X,Y:
# Z up, X right, Y forward (right-handed). Checked on the HERO5 sample: the accelerometer's
# Z reads +9.7 m/s^2 with the camera level, and the image's yaw rate (fitted from optical
# flow) follows -Z with r = 0.996; that gimbal clip has too little pitch and roll to check X, Y.
IMU_TO_CAMERA = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@dataclass
class SensorStream:
    """One telemetry stream over the whole file.

    Attributes:
        key: the GPMF FourCC (``"GYRO"``).
        t_s: (K,) float64 sample times on the video clock, seconds.
        samples: (K, C) float64 values, divided by ``SCAL``, channels as stored.
        rate_hz: fitted sample rate.
        scale: (C,) the ``SCAL`` divisors.
        units: ``SIUN``/``UNIT`` text.
        name: ``STNM`` text.
        orin: ``ORIN`` text if the camera wrote it.
        payload_counts: (P,) samples in each payload.
        timing_residual_s: largest distance of a payload start from the fitted line.
        timing: ``"fitted rate"``, or ``"video frames"`` for a per-frame stream with one
            sample per frame (CORI, IORI): then sample n is frame n.
    """

    key: str
    t_s: np.ndarray
    samples: np.ndarray
    rate_hz: float
    scale: np.ndarray
    units: str
    name: str
    orin: str | None
    payload_counts: np.ndarray
    timing_residual_s: float
    timing: str = "fitted rate"


@dataclass
class Telemetry:
    """What ``read_telemetry`` found in one file.

    ``payloads`` is the number of GPMF payloads the MP4 index lists, ``payloads_in_file``
    how many of them lie whole inside the file (fewer when the file is truncated), and
    ``payloads_damaged`` how many of those were left out as malformed GPMF.
    """

    path: Path
    firmware: str
    model: str
    video_times_s: np.ndarray  # (N,) float64 presentation times of the video frames, seconds
    streams: dict[str, SensorStream] = field(default_factory=dict)
    payloads: int = 0
    payloads_in_file: int = 0
    payloads_damaged: int = 0

    @property
    def duration_s(self) -> float:
        if self.video_times_s.size <= 1:
            return 0.0
        return float(self.video_times_s[-1] + (self.video_times_s[1] - self.video_times_s[0]))


def fit_sample_times(counts: np.ndarray, payload_start_s: np.ndarray,
                     payload_end_s: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Sample times from per-payload sample counts and payload start times.

    Args:
        counts: (P,) samples in each payload.
        payload_start_s, payload_end_s: (P,) payload times from the MP4 sample table.

    Returns:
        (sum(counts),) float64 times, the fitted rate in Hz, and the largest residual (s).
    """
    counts = np.asarray(counts, dtype=np.int64)
    before = np.concatenate([[0], np.cumsum(counts)[:-1]])
    total = int(counts.sum())
    use = counts > 0
    if use.sum() >= 2:
        slope, intercept = np.polyfit(before[use].astype(float), payload_start_s[use], 1)
        residual = float(np.max(np.abs(intercept + slope * before[use] - payload_start_s[use])))
    else:  # one payload: all we know is its duration
        k = int(np.argmax(use))
        slope = (payload_end_s[k] - payload_start_s[k]) / max(counts[k], 1)
        intercept = payload_start_s[k] - slope * before[k]
        residual = 0.0
    if not slope > 0:
        raise ValueError("telemetry payload times do not increase")
    return intercept + slope * np.arange(total), 1.0 / slope, residual


def axis_order(model: str, stream_name: str, orin: str | None) -> tuple[str, str]:
    """The channel order of a GYRO stream and where it came from (``ORIN``, model table, ``STNM``)."""
    if orin and re.fullmatch(r"[XYZxyz]{3}", orin) and len({c.lower() for c in orin}) == 3:
        return orin, "ORIN"
    if model in MODEL_AXIS_ORDER:
        return MODEL_AXIS_ORDER[model], f"documented order for {model}"
    m = re.search(r"\((-?[xyz]),\s*(-?[xyz]),\s*(-?[xyz])\)", stream_name, re.IGNORECASE)
    if m:
        order = "".join(t[1].lower() if t.startswith("-") else t.upper() for t in m.groups())
        return order, f"stream name {stream_name!r}"
    return "ZXY", "assumed (HERO5 order; unknown model without ORIN)"


def channels_to_imu(order: str) -> np.ndarray:
    """(3, 3) ``M`` with ``v_imu = M @ v_stored`` for a compact order such as ``"ZXY"`` or ``"YxZ"``."""
    M = np.zeros((3, 3))
    for i, c in enumerate(order):
        M["XYZ".index(c.upper()), i] = 1.0 if c.isupper() else -1.0
    return M


def has_telemetry(path: str | Path) -> bool:
    """True when ``path`` is an MP4 with a GPMF track (read from its index only; False for any unreadable file)."""
    try:
        tracks = mp4.read_tracks(Path(path))
    except (HmbenchError, OSError):
        return False
    return any(t.sample_format == "gpmd" or (t.handler == "meta" and "MET" in t.handler_name) for t in tracks)


def read_telemetry(path: str | Path, keys: tuple[str, ...] = ("GYRO", "CORI", "IORI")) -> Telemetry:
    """Read the GPMF streams ``keys`` of a GoPro MP4, with fitted sample times.

    A file cut short keeps the payloads that lie whole inside it (with a warning); a damaged
    payload is left out (with a warning).

    Raises:
        HmbenchError: the file is unreadable or damaged (see ``mp4.read_tracks``), has no
            video track, no GPMF track, or telemetry payload times that do not increase.
    """
    path = Path(path)
    tracks = mp4.read_tracks(path)
    video = next((t for t in tracks if t.handler == "vide"), None)
    meta = next((t for t in tracks if t.sample_format == "gpmd"), None)
    if meta is None:
        meta = next((t for t in tracks if t.handler == "meta" and "MET" in t.handler_name), None)
    if meta is None:
        raise HmbenchError(f"{path}: no GPMF telemetry track ('GoPro MET', format 'gpmd')",
                           hint="hmbench reads GoPro HERO5 and later files straight from the camera; "
                                "re-exported or edited copies usually lose the telemetry")
    if video is None:
        raise HmbenchError(f"{path}: no video track", hint="pass a GoPro video file (MP4)")
    video_times = video.presentation_s()
    udta = mp4.read_udta(path)
    firmware = udta.get("FIRM", b"").split(b"\0")[0].decode("latin-1").strip()
    model = MODELS.get(firmware[:3], "")
    per_key: dict[str, list[tuple[int, gpmf.Stream]]] = {k: [] for k in keys}
    counts = {k: np.zeros(meta.n, dtype=np.int64) for k in keys}
    starts, ends = meta.start_s(), meta.end_s()
    n_read = n_damaged = 0
    for i, payload in mp4.read_samples(path, meta):
        n_read += 1
        try:
            found = gpmf.streams(gpmf.parse(payload), set(keys))
        except gpmf.GPMFError as exc:
            n_damaged += 1
            note(f"{path}: telemetry payload {i} (at {starts[i]:.3f} s) is damaged ({exc}); its samples are "
                 "left out and the pairs around it skipped")
            continue
        seen: set[str] = set()
        for s in found:
            if s.key in seen:
                continue  # a second device with the same key (e.g. a drone): keep the first (camera)
            seen.add(s.key)
            per_key[s.key].append((i, s))
            counts[s.key][i] = s.samples.shape[0]
    if n_read < meta.n:
        note(f"{path}: only {n_read} of {meta.n} telemetry payloads are inside the file (truncated?)")
    out: dict[str, SensorStream] = {}
    for key, items in per_key.items():
        if not items:
            continue
        # The most common channel count, so one damaged payload cannot set it for the rest.
        widths = [s.samples.shape[1] for _, s in items]
        width = max(set(widths), key=widths.count)
        items = [(i, s) for i, s in items if s.samples.shape[1] == width]
        used = np.zeros(meta.n, dtype=bool)
        used[[i for i, _ in items]] = True
        c = np.where(used, counts[key], 0)
        try:
            t_all, rate, residual = fit_sample_times(c, starts, ends)
        except ValueError as exc:  # zero payload durations in a damaged sample table
            raise HmbenchError(f"{path}: {key} telemetry: {exc}", hint=mp4.DAMAGED_HINT) from None
        samples = np.concatenate([s.samples for _, s in items], axis=0)
        first = items[0][1]
        timing = "fitted rate"
        if key in PER_FRAME_KEYS and video_times.size == t_all.size and t_all.size > 1:
            t_all, rate, timing = video_times.copy(), 1.0 / float(np.median(np.diff(video_times))), "video frames"
        out[key] = SensorStream(key=key, t_s=t_all, samples=samples, rate_hz=rate, scale=first.scale,
                                units=first.units, name=first.name, orin=first.orin,
                                payload_counts=c, timing_residual_s=residual, timing=timing)
    return Telemetry(path=path, firmware=firmware, model=model, video_times_s=video_times, streams=out,
                     payloads=meta.n, payloads_in_file=n_read, payloads_damaged=n_damaged)
