"""The ``gopro`` adapter: GPMF parsing, payload timing, axis orders, CORI/IORI, bad files, the real HERO5 clip.

Hand-made GoPro files are an mp4v video from OpenCV with a GPMF ``meta`` track appended
(``build_gopro_mp4``), so every path runs without camera footage; the real sample in
``../shared/data/gopro/`` checks the reader against the facts in its README.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

from hmbench.errors import HmbenchError
from hmbench.protocol import Protocol
from hmbench_datasets.gopro import gpmf
from hmbench_datasets.gopro.dataset import GoProDataset, load_gopro
from hmbench_datasets.gopro.lens import default_camera
from hmbench_datasets.gopro.telemetry import (
    IMU_TO_CAMERA,
    axis_order,
    channels_to_imu,
    fit_sample_times,
    read_telemetry,
)
from hmbench_datasets.recording.rotations import quat_from_rotvec

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT.parent / "shared" / "data" / "gopro" / "hero5-karma.mp4"
PROTOCOL = Protocol(frame_step=5, width=64, height=36)
FPS = 30.0


# -- writing GPMF and GoPro-like MP4 files ----------------------------------------------

def klv(key: str, type_char: str, struct_size: int, repeat: int, data: bytes) -> bytes:
    assert len(data) == struct_size * repeat
    return struct.pack(">4scBH", key.encode(), type_char.encode(), struct_size, repeat) + data + b"\0" * (-len(data) % 4)


def nest(key: str, *children: bytes) -> bytes:
    body = b"".join(children)
    return klv(key, "\0", 1, len(body), body)


def text(key: str, value: str) -> bytes:
    return klv(key, "c", 1, len(value), value.encode("latin-1"))


def shorts(key: str, rows: np.ndarray) -> bytes:
    rows = np.atleast_2d(np.asarray(rows, dtype=">i2"))
    return klv(key, "s", 2 * rows.shape[1], rows.shape[0], rows.tobytes())


def stream(key: str, raw: np.ndarray, scale: float, name: str = "", units: str = "", orin: str | None = None) -> bytes:
    parts = [klv("TSMP", "L", 4, 1, struct.pack(">I", len(raw)))]
    if name:
        parts.append(text("STNM", name))
    if orin:
        parts.append(text("ORIN", orin))
    if units:
        parts.append(text("SIUN", units))
    parts.append(shorts("SCAL", [[int(scale)]]))
    parts.append(shorts(key, raw))
    return nest("STRM", *parts)


def payload(*streams: bytes) -> bytes:
    return nest("DEVC", klv("DVID", "L", 4, 1, struct.pack(">I", 1)), text("DVNM", "Camera"), *streams)


def _box(typ: bytes, body: bytes) -> bytes:
    return struct.pack(">I4s", 8 + len(body), typ) + body


def _full(typ: bytes, body: bytes) -> bytes:
    return _box(typ, b"\0\0\0\0" + body)


def build_gopro_mp4(path: Path, frames_bgr: list[np.ndarray], payloads: list[bytes], *, firmware: str = "HD5.02.02.00.00",
                    payload_ms: int = 1001) -> Path:
    """An mp4v video with a GoPro-style 'GoPro MET' (gpmd) track of ``payloads`` appended."""
    h, w = frames_bgr[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (w, h))
    for f in frames_bgr:
        writer.write(f)
    writer.release()
    data = path.read_bytes()
    off, prefix, moov = 0, b"", b""
    while off < len(data):
        size, typ = struct.unpack_from(">I4s", data, off)
        if typ == b"moov":
            moov = data[off + 8:off + size]
        else:
            prefix += data[off:off + size]
        off += size
    n = len(payloads)

    def trak(chunk_offsets: list[int]) -> bytes:
        stbl = _box(b"stbl", b"".join([
            _full(b"stsd", struct.pack(">I", 1) + _box(b"gpmd", b"\0" * 6 + struct.pack(">H", 1))),
            _full(b"stts", struct.pack(">III", 1, n, payload_ms)),
            _full(b"stsc", struct.pack(">IIII", 1, 1, 1, 1)),
            _full(b"stsz", struct.pack(">II", 0, n) + b"".join(struct.pack(">I", len(p)) for p in payloads)),
            _full(b"stco", struct.pack(">I", n) + b"".join(struct.pack(">I", o) for o in chunk_offsets)),
        ]))
        mdia = _box(b"mdia", _full(b"mdhd", struct.pack(">IIIIHH", 0, 0, 1000, n * payload_ms, 0, 0))
                    + _full(b"hdlr", b"mhlr" + b"meta" + b"\0" * 12 + b"\x09GoPro MET")
                    + _box(b"minf", stbl))
        return _box(b"trak", _full(b"tkhd", struct.pack(">IIIII", 0, 0, 9, 0, n * payload_ms) + b"\0" * 60) + mdia)

    udta = _box(b"udta", _box(b"FIRM", firmware.encode()))
    moov_size = 8 + len(moov) + len(trak([0] * n)) + len(udta)
    base = len(prefix) + moov_size + 8
    offsets = list(np.cumsum([0] + [len(p) for p in payloads[:-1]]) + base)
    new_moov = _box(b"moov", moov + trak([int(o) for o in offsets]) + udta)
    path.write_bytes(prefix + new_moov + _box(b"mdat", b"".join(payloads)))
    return path


def yaw_rate(t: np.ndarray) -> np.ndarray:
    """rad/s about GoPro's Z axis (up) in the test clips."""
    return 0.6 + 0.5 * np.sin(2.0 * t)


def yaw_angle(t0, t1):
    return 0.6 * (t1 - t0) - 0.25 * (np.cos(2.0 * t1) - np.cos(2.0 * t0))


def gyro_payloads(duration_s: float, rate_hz: float = 399.6, payload_s: float = 1.001, extra=None,
                  with_gyro: bool = True, orin: str | None = None) -> list[bytes]:
    """Payloads of a Z-only gyro (HERO5 channel order Z,X,Y), SCAL 1000, samples at exactly ``rate_hz``."""
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    out = []
    for k in range(int(np.ceil(duration_s / payload_s))):
        sel = (t >= k * payload_s) & (t < (k + 1) * payload_s)
        raw = np.zeros((int(sel.sum()), 3))
        raw[:, 0] = np.round(yaw_rate(t[sel]) * 1000)
        streams = []
        if with_gyro:
            streams.append(stream("GYRO", raw, 1000, "Gyroscope (z,x,y)", "rad/s", orin))
        else:
            streams.append(stream("ACCL", raw + 9800, 1000, "Accelerometer", "m/s²"))
        if extra is not None:
            streams.extend(extra(k))
        out.append(payload(*streams))
    return out


def clip_frames(n: int, w: int = 64, h: int = 36, seed: int = 1) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    base = cv2.resize(rng.random((h // 3, w // 3, 3)).astype(np.float32), (w * 2, h), interpolation=cv2.INTER_CUBIC)
    return [(np.roll(base, i, axis=1)[:, :w] * 255).astype(np.uint8) for i in range(n)]


@pytest.fixture
def clip(tmp_path) -> Path:
    """2.5 s: three payloads, the last cut short by the end of the video."""
    return build_gopro_mp4(tmp_path / "GOPR0001.MP4", clip_frames(75), gyro_payloads(2.5))


# -- GPMF -------------------------------------------------------------------------------

def test_gpmf_klv_nesting_types_padding_and_scale():
    body = payload(
        stream("GYRO", np.array([[1000, -2000, 3000], [4, 5, 6]]), 1000, "Gyroscope (z,x,y)", "rad/s"),
        nest("STRM", klv("TMPC", "f", 4, 1, struct.pack(">f", 41.5)), text("STNM", "x"),
             klv("VALS", "q", 4, 2, struct.pack(">ii", 3 << 16, -(1 << 15))),
             klv("FLTS", "f", 8, 1, struct.pack(">ff", 0.5, 2.0))),
    )
    entries = gpmf.parse(body)
    assert [e.key for e in entries] == ["DEVC"] and entries[0].find("DVNM").text() == "Camera"
    found = {s.key: s for s in gpmf.streams(entries)}
    np.testing.assert_allclose(found["GYRO"].samples, [[1, -2, 3], [0.004, 0.005, 0.006]])
    assert found["GYRO"].units == "rad/s" and found["GYRO"].name == "Gyroscope (z,x,y)" and found["GYRO"].tsmp == 2
    np.testing.assert_allclose(found["VALS"].samples, [[3.0], [-0.5]])  # Q15.16
    np.testing.assert_allclose(found["FLTS"].samples, [[0.5, 2.0]])
    assert "GYRO 's' 6x2" in gpmf.dump(entries)
    with pytest.raises(gpmf.GPMFError, match="declares"):
        gpmf.parse(body[:-8])
    with pytest.raises(gpmf.GPMFError, match="bad FourCC"):
        gpmf.parse(b"\x01\x02\x03\x04" + body[4:])


def test_sample_times_come_from_the_fitted_rate_not_the_last_payloads_duration():
    rate = 397.2
    true_t = 0.008 + np.arange(4795) / rate
    starts = np.arange(13) * 1.001
    counts = np.array([int(np.sum((true_t >= s) & (true_t < s + 1.001))) for s in starts])
    counts[-1] = 4795 - counts[:-1].sum()
    t, fitted, residual = fit_sample_times(counts, starts, starts + 1.001)
    assert fitted == pytest.approx(rate, rel=2e-3)
    assert residual < 0.01
    assert abs(t[-1] - true_t[-1]) < 0.01  # not stretched to the payload's nominal end (13.013 s)


def test_axis_orders_orin_then_model_then_stream_name():
    assert axis_order("HERO9 Black", "Gyroscope", "YxZ") == ("YxZ", "ORIN")
    assert axis_order("HERO5 Black", "Gyroscope (z,x,y)", None)[0] == "ZXY"
    assert axis_order("HERO6 Black", "", None)[0] == "YxZ"
    assert axis_order("", "Gyroscope (-y,x,z)", None)[0] == "yXZ"
    np.testing.assert_array_equal(channels_to_imu("YxZ") @ [1.0, 2.0, 3.0], [-2.0, 1.0, 3.0])
    # GoPro IMU: X right, Y forward, Z up -> camera x right, y down, z forward (a proper rotation).
    np.testing.assert_array_equal(IMU_TO_CAMERA @ [0, 0, 1.0], [0, -1.0, 0])
    assert np.linalg.det(IMU_TO_CAMERA) == pytest.approx(1.0)


# -- hand-made GoPro files --------------------------------------------------------------

def test_gyro_truth_timing_axes_and_defaults_on_a_hand_made_clip(clip):
    tel = read_telemetry(clip)
    gyro = tel.streams["GYRO"]
    assert tel.model == "HERO5 Black" and gyro.rate_hz == pytest.approx(399.6, rel=1e-3)
    assert gyro.payload_counts.tolist()[:2] == [400, 400] and gyro.payload_counts[2] < 200
    assert gyro.t_s[-1] == pytest.approx(2.5, abs=0.01)
    ds = GoProDataset(str(clip))
    pairs = list(ds.pairs("test", PROTOCOL))
    assert len(pairs) == 70
    for p in pairs:
        t0, t1 = p.meta["t0_s"], p.meta["t1_s"]
        assert np.degrees(yaw_angle(t0, t1)) / (t1 - t0) == pytest.approx(p.truth, abs=0.05)
        # Stored channel 0 is GoPro Z (up): the camera turns about -y (its y points down).
        np.testing.assert_allclose(p.angular_velocity / np.linalg.norm(p.angular_velocity), [0, -1, 0], atol=1e-6)
    rec = ds.config()["recordings"][0]
    assert rec["truth_source"] == "gopro-gyro" and rec["axis_order"] == "ZXY"
    # A HERO5 at 16:9 that names no lens mode: the database's best HERO5 profile undistorts it.
    assert rec["intrinsics"] == "lens profile" and rec["lens_profile"].startswith("GoPro_HERO5 Black")
    assert pairs[0].pair_id == "GOPR0001:000000-000005"
    plain = GoProDataset(f"{clip}?lens_profile=none").config()["recordings"][0]
    assert plain["camera_from"] == "default for lens mode 'wide'" and plain["intrinsics"] == "lens default"
    assert plain["lens_profile"] is None and plain["lens_profile_why"] == "lens_profile=none"
    assert next(GoProDataset(f"{clip}?lens_profile=none").pairs("test", PROTOCOL)).camera.fx == \
        pytest.approx(default_camera(64, 36).fx * PROTOCOL.width / 64)


def test_camera_json_beside_the_file_and_the_lens_option(clip):
    (clip.parent / "camera.json").write_text(json.dumps({"width": 64, "height": 36, "fx": 50, "fy": 50, "cx": 31.5, "cy": 17.5}))
    rec = load_gopro(clip, "c")
    assert rec.camera.fx == 50 and rec.info["camera_from"].endswith("camera.json")
    assert rec.info["intrinsics"] == "given"
    fitted = {"width": 64, "height": 36, "fx": 52, "fy": 52, "cx": 31.5, "cy": 17.5,
              "source": "fitted from the gyro by hmbench sync --fit-camera (9 pairs, 30 degrees of pitch and yaw)"}
    clip.with_suffix(".camera.json").write_text(json.dumps(fitted))  # the file's own wins over the folder's
    rec = load_gopro(clip, "c")
    assert rec.camera.fx == 52 and rec.info["intrinsics"] == "fitted"
    linear = GoProDataset(f"{clip}?lens=linear").recordings[0]
    assert linear.camera.hfov_deg == pytest.approx(86.0)
    with pytest.raises(HmbenchError, match="unknown lens mode"):
        GoProDataset(f"{clip}?lens=fisheye")


def test_stabilized_clip_uses_the_image_orientation_cori_x_iori(tmp_path):
    """CORI turns with the body; IORI undoes 80% of it (HyperSmooth): the image turns at 20%."""
    def orientations(k):
        t = np.arange(0.0, 2.5, 1 / FPS)
        t = t[(t >= k * 1.001) & (t < (k + 1) * 1.001)]
        theta = yaw_angle(0.0, t)
        axis = np.array([0.0, 0.0, 1.0])  # stored in the GYRO's channel order Z,X,Y: channel 0 is Z
        cori = quat_from_rotvec(theta[:, None] * axis)
        iori = quat_from_rotvec(-0.8 * theta[:, None] * axis)
        return [stream("CORI", np.round(cori * 32767), 32767), stream("IORI", np.round(iori * 32767), 32767)]

    clip = build_gopro_mp4(tmp_path / "GX010001.MP4", clip_frames(75), gyro_payloads(2.5, extra=orientations),
                           firmware="HD8.01.02.51.00")
    ds = GoProDataset(str(clip))
    assert ds.config()["recordings"][0]["truth_source"] == "gopro-cori-iori"
    pairs = list(ds.pairs("test", PROTOCOL))
    assert pairs and all(p.meta["truth_source"] == "gopro-cori-iori" for p in pairs)
    for p in pairs:
        t0, t1 = p.meta["t0_s"], p.meta["t1_s"]
        assert p.truth == pytest.approx(0.2 * np.degrees(yaw_angle(t0, t1)) / (t1 - t0), abs=0.1)
    gyro = GoProDataset(f"{clip}?truth=gyro")
    assert gyro.config()["recordings"][0]["truth_source"] == "gopro-gyro"


def test_orin_sets_the_axis_order(tmp_path):
    clip = build_gopro_mp4(tmp_path / "G.MP4", clip_frames(40), gyro_payloads(1.3, orin="yXZ"),
                           firmware="H19.01.50.00.00")
    rec = load_gopro(clip, "g")
    assert rec.info["axis_order"] == "yXZ" and rec.info["axis_order_from"] == "ORIN"
    # Channel 0 is now -Y (GoPro Y is forward): the camera rolls about -z.
    rv = rec.track.relative_rotvec(np.array([0.2]), np.array([0.4]))[0]
    np.testing.assert_allclose(rv / np.linalg.norm(rv), [0, 0, -1], atol=1e-6)


@pytest.mark.parametrize("firmware,model", [("H19.03.02.00.00", "GoPro MAX"), ("HD9.01.01.60.00", "HERO9 Black"),
                                            ("HD5.02.02.00.00", "HERO5 Black")])
def test_the_firmware_names_the_model(tmp_path, firmware, model):
    clip = build_gopro_mp4(tmp_path / "G.MP4", clip_frames(20), gyro_payloads(0.7, orin="ZXY"), firmware=firmware)
    assert load_gopro(clip, "g").info["model"] == model


def test_gpmf_without_gyro(tmp_path):
    clip = build_gopro_mp4(tmp_path / "G.MP4", clip_frames(40), gyro_payloads(1.3, with_gyro=False))
    with pytest.raises(HmbenchError, match="no GYRO samples") as info:
        GoProDataset(str(clip))
    assert "G.MP4" in str(info.value) and info.value.hint


def test_mp4_without_telemetry_truncated_and_missing_files(tmp_path):
    plain = tmp_path / "plain.mp4"
    writer = cv2.VideoWriter(str(plain), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (64, 36))
    for f in clip_frames(10):
        writer.write(f)
    writer.release()
    with pytest.raises(HmbenchError, match="no GPMF telemetry track"):
        GoProDataset(str(plain))
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(plain.read_bytes()[:2000])
    with pytest.raises(HmbenchError, match="truncated"):
        GoProDataset(str(cut))
    with pytest.raises(HmbenchError, match="does not exist"):
        GoProDataset(str(tmp_path / "nope.mp4"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(HmbenchError, match="no .MP4 files"):
        GoProDataset(str(tmp_path / "empty"))


def test_a_folder_of_clips_with_splits(tmp_path):
    for name in ("day1/GOPR0001.MP4", "day2/GOPR0002.MP4"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        build_gopro_mp4(tmp_path / name, clip_frames(40), gyro_payloads(1.4))
    ds = GoProDataset(f"{tmp_path}?train=day1/*")
    assert [(r.name, r.split) for r in ds.recordings] == [("day1/GOPR0001", "train"), ("day2/GOPR0002", "test")]
    assert ds.count("train", PROTOCOL) == 35 and ds.count("test", PROTOCOL) == 35


# -- the real HERO5 sample --------------------------------------------------------------

needs_sample = pytest.mark.skipif(not SAMPLE.is_file(), reason=f"{SAMPLE} not present")


@needs_sample
def test_hero5_sample_matches_its_readme():
    tel = read_telemetry(SAMPLE)
    gyro = tel.streams["GYRO"]
    assert tel.model == "HERO5 Black" and tel.firmware.startswith("HD5.02.02")
    assert gyro.scale.tolist() == [3755.0, 3755.0, 3755.0] and gyro.units == "rad/s"
    assert gyro.name == "Gyroscope (z,x,y)" and axis_order(tel.model, gyro.name, gyro.orin)[0] == "ZXY"
    assert 396.0 < gyro.rate_hz < 398.5
    assert tel.video_times_s.size == 362 and tel.video_times_s[1] == pytest.approx(1 / 29.97, rel=1e-4)
    assert tel.duration_s == pytest.approx(12.08, abs=0.05)
    assert gyro.t_s[-1] == pytest.approx(tel.duration_s, abs=0.05)  # the cut last payload is not stretched
    assert gyro.samples.shape == (4795, 3)


@needs_sample
def test_hero5_sample_truth_follows_the_gyro_and_the_image():
    from hmbench.flow import dense_flow
    from hmbench_datasets.recording.sync import flow_rotation

    ds = GoProDataset(str(SAMPLE))
    protocol = Protocol(frame_step=5, width=128, height=128)
    pairs = list(ds.pairs("test", protocol))
    assert len(pairs) == 356 and ds.skipped["test"]["not_covered"] == 1  # frame 0 precedes the first gyro sample
    truth = np.array([p.truth for p in pairs])
    # Independently: sum the raw samples over each pair's interval (small-angle rotation vector).
    gyro = read_telemetry(SAMPLE).streams["GYRO"]
    naive = []
    for p in pairs:
        sel = (gyro.t_s >= p.meta["t0_s"]) & (gyro.t_s < p.meta["t1_s"])
        naive.append(np.degrees(np.linalg.norm(gyro.samples[sel].sum(axis=0) / gyro.rate_hz)) / p.dt)
    naive = np.array(naive)
    assert np.max(np.abs(truth - naive) * pairs[0].dt) < 0.1  # degrees per Δt
    # README: mostly slow (< 5 degrees per 5 frames), a turn of ~40 deg/s near the end.
    deg_per_dt = truth * np.array([p.dt for p in pairs])
    assert np.mean(deg_per_dt < 5) > 0.95
    peak = int(np.argmax(truth))
    assert 25 < truth[peak] < 60 and pairs[peak].meta["t0_s"] > 10.0
    # The image's rotation (fitted to optical flow) follows the truth: README says r ~ 0.99.
    image = np.array([np.linalg.norm(flow_rotation(dense_flow(p.first, p.second), p.camera)) for p in pairs])
    assert np.corrcoef(image, truth)[0, 1] > 0.97
