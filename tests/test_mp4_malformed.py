"""Cut and damaged MP4 files: an ``HmbenchError`` naming the file, or an open with only the whole samples.

Sources: a tiny MP4 built box by box here (always), the OpenCV + GPMF clips of
``test_gopro`` (always), and the real HERO5 clip in ``../shared/data/gopro/`` as the
camera wrote it (``moov`` after ``mdat``) and moved to "faststart" order (``moov`` first,
as ``ffmpeg -movflags +faststart`` writes it), when present. With ``moov`` last, any cut
loses the index and must raise; with ``moov`` first, a cut in ``mdat`` must still open and
give exactly the samples that lie whole in what is left.
"""

from __future__ import annotations

import logging
import re
import struct
from pathlib import Path

import numpy as np
import pytest

from hmbench.errors import HmbenchError
from hmbench.protocol import Protocol
from hmbench_datasets.gopro import gpmf
from hmbench_datasets.gopro.dataset import GoProDataset
from hmbench_datasets.gopro.telemetry import read_telemetry
from hmbench_datasets.recording import mp4
from hmbench_datasets.recording.frames import VideoFrames
from tests.test_gopro import SAMPLE, build_gopro_mp4, clip_frames, gyro_payloads, klv, nest, payload, shorts, text

PROTOCOL = Protocol(frame_step=5, width=64, height=36)
CONTAINERS = {b"moov", b"trak", b"mdia", b"minf", b"stbl", b"edts", b"dinf", b"udta"}
# Boxes whose fields read_tracks reads: cut to nothing, each must raise an error naming it.
READ_BOXES = {b"mvhd", b"tkhd", b"mdhd", b"hdlr", b"stsd", b"stts", b"ctts", b"stsc", b"stsz", b"stco",
              b"co64", b"elst"}
needs_sample = pytest.mark.skipif(not SAMPLE.is_file(), reason=f"{SAMPLE} not present")


# -- boxes as an editable tree ----------------------------------------------------------

def box(typ: bytes, body: bytes) -> bytes:
    return struct.pack(">I4s", 8 + len(body), typ) + body


def full(typ: bytes, body: bytes, version: int = 0) -> bytes:
    return box(typ, bytes([version, 0, 0, 0]) + body)


def parse_tree(data: bytes) -> list[list]:
    """[[type, payload bytes or child list], ...] for well-formed boxes (the inputs here)."""
    out, off = [], 0
    while off + 8 <= len(data):
        size, typ = struct.unpack_from(">I4s", data, off)
        body = data[off + 8:off + size]
        out.append([typ, parse_tree(body) if typ in CONTAINERS else body])
        off += size
    return out


def build_tree(nodes: list[list]) -> bytes:
    return b"".join(box(typ, build_tree(body) if isinstance(body, list) else body) for typ, body in nodes)


def leaf_nodes(nodes: list[list], trail: str = ""):
    """Yield ``(path, node)`` for every box that is not a container, e.g. ``("moov/trak/mdia/mdhd", node)``."""
    for node in nodes:
        path = f"{trail}/{node[0].decode('latin-1')}".lstrip("/")
        if isinstance(node[1], list):
            yield from leaf_nodes(node[1], path)
        else:
            yield path, node


def moov_first(data: bytes) -> bytes:
    """The file with ``moov`` moved to just after ``ftyp``, the chunk offsets it passes shifted to match."""
    top = parse_tree(data)
    moov = next(n for n in top if n[0] == b"moov")
    moov_was_at, shift = top_level(data)[b"moov"][0], len(build_tree([moov]))
    for _, node in leaf_nodes([moov]):
        if node[0] in (b"stco", b"co64"):
            fmt = ">I" if node[0] == b"stco" else ">Q"
            body = bytearray(node[1])
            for k in range(struct.unpack_from(">I", body, 4)[0]):
                pos = 8 + struct.calcsize(fmt) * k
                offset = struct.unpack_from(fmt, body, pos)[0]
                struct.pack_into(fmt, body, pos, offset + shift if offset < moov_was_at else offset)
            node[1] = bytes(body)
    order = [n for n in top if n[0] == b"ftyp"] + [moov] + [n for n in top if n[0] not in (b"ftyp", b"moov")]
    return build_tree(order)


def top_level(data: bytes) -> dict[bytes, tuple[int, int]]:
    """Type -> (offset, size) of the first top-level box of each type."""
    out, off = {}, 0
    while off + 8 <= len(data):
        size, typ = struct.unpack_from(">I4s", data, off)
        out.setdefault(typ, (off, size))
        off += size
    return out


def inner_offset(data: bytes, path: str) -> int:
    """File offset of the first box at ``path`` (e.g. ``"moov/trak/mdia/minf/stbl/stsz"``)."""
    off, end = 0, len(data)
    for name in path.split("/"):
        while True:
            size, typ = struct.unpack_from(">I4s", data, off)
            if typ == name.encode():
                break
            off += size
        if name != path.rsplit("/", 1)[-1]:
            end, off = off + size, off + 8
    assert off < end
    return off


# -- a tiny MP4, box by box -------------------------------------------------------------

VIDEO_SIZES = [10, 20, 30, 40, 50, 60]  # two chunks: samples 0-1, then 2-5
META_SIZE, META_N = 16, 3  # uniform size, one sample per chunk


def _tkhd(track_id: int) -> bytes:
    return full(b"tkhd", b"\0" * 8 + struct.pack(">I", track_id) + b"\0" * 68)


def _hdlr(handler: bytes, name: bytes) -> bytes:
    return full(b"hdlr", b"\0" * 4 + handler + b"\0" * 12 + name)


def _video_trak(chunk_offsets: list[int]) -> bytes:
    """Track 1: 6 samples, mdhd v1 (600 Hz), a 0.5 s empty edit, ctts v1, two stsc runs, co64."""
    elst = full(b"elst", struct.pack(">I", 2) + struct.pack(">Iihh", 500, -1, 1, 0) + struct.pack(">Iihh", 3000, 0, 1, 0))
    stbl = box(b"stbl", b"".join([
        full(b"stsd", struct.pack(">I", 1) + box(b"avc1", b"\0" * 78)),
        full(b"stts", struct.pack(">I", 2) + struct.pack(">IIII", 4, 20, 2, 30)),
        full(b"ctts", struct.pack(">I", 1) + struct.pack(">Ii", 6, 10), version=1),
        full(b"stsc", struct.pack(">I", 2) + struct.pack(">IIIIII", 1, 2, 1, 2, 4, 1)),
        full(b"stsz", struct.pack(">II", 0, len(VIDEO_SIZES)) + struct.pack(">6I", *VIDEO_SIZES)),
        full(b"co64", struct.pack(">I", 2) + struct.pack(">QQ", *chunk_offsets)),
    ]))
    mdhd = full(b"mdhd", b"\0" * 16 + struct.pack(">IQ", 600, 3600) + b"\0" * 4, version=1)
    return box(b"trak", _tkhd(1) + box(b"edts", elst)
               + box(b"mdia", mdhd + _hdlr(b"vide", b"Tiny video\0") + box(b"minf", stbl)))


def _meta_trak(chunk_offsets: list[int]) -> bytes:
    """Track 2: 3 GPMF-like samples of one uniform size, one per chunk, stco."""
    stbl = box(b"stbl", b"".join([
        full(b"stsd", struct.pack(">I", 1) + box(b"gpmd", b"\0" * 8)),
        full(b"stts", struct.pack(">I", 1) + struct.pack(">II", META_N, 1000)),
        full(b"stsc", struct.pack(">I", 1) + struct.pack(">III", 1, 1, 1)),
        full(b"stsz", struct.pack(">II", META_SIZE, META_N)),
        full(b"stco", struct.pack(">I", META_N) + struct.pack(f">{META_N}I", *chunk_offsets)),
    ]))
    mdhd = full(b"mdhd", b"\0" * 8 + struct.pack(">II", 1000, 3000) + b"\0" * 4)
    return box(b"trak", _tkhd(2) + box(b"mdia", mdhd + _hdlr(b"meta", b"\x09GoPro MET") + box(b"minf", stbl)))


def tiny_mp4(moov_last: bool = False) -> bytes:
    """ftyp, moov (``_video_trak``, ``_meta_trak``, udta/FIRM ended by QuickTime's 4 zero bytes), mdat.

    Sample k of the video is ``VIDEO_SIZES[k]`` bytes of ``chr(65 + k)``, of the meta track
    ``META_SIZE`` bytes of ``chr(97 + k)``.
    """
    ftyp = box(b"ftyp", b"isom\0\0\0\0isom")
    video = [bytes([65 + i]) * s for i, s in enumerate(VIDEO_SIZES)]
    meta = [bytes([97 + i]) * META_SIZE for i in range(META_N)]
    # Interleaved as a camera writes them: video chunk 1, meta 0, video chunk 2, meta 1, meta 2.
    pieces = [b"".join(video[:2]), meta[0], b"".join(video[2:]), meta[1], meta[2]]
    starts = np.cumsum([0] + [len(p) for p in pieces[:-1]]).tolist()

    def moov(mdat_payload_at: int) -> bytes:
        at = [s + mdat_payload_at for s in starts]
        mvhd = full(b"mvhd", b"\0" * 8 + struct.pack(">II", 1000, 3000) + b"\0" * 80)
        udta = box(b"udta", box(b"FIRM", b"HD5.02.02.00.00") + b"\0" * 4)
        return box(b"moov", mvhd + _video_trak([at[0], at[2]]) + _meta_trak([at[1], at[3], at[4]]) + udta)

    mdat = box(b"mdat", b"".join(pieces))
    if moov_last:
        return ftyp + mdat + moov(len(ftyp) + 8)
    return ftyp + moov(len(ftyp) + len(moov(0)) + 8) + mdat


@pytest.fixture(scope="module")
def sources() -> dict[str, bytes]:
    """Name -> file bytes: the tiny MP4 in both orders, and the HERO5 clip in both when present."""
    out = {"tiny": tiny_mp4(), "tiny-moov-last": tiny_mp4(moov_last=True)}
    if SAMPLE.is_file():
        out["hero5"] = SAMPLE.read_bytes()
        out["hero5-faststart"] = moov_first(out["hero5"])
    return out


SOURCES = ["tiny", "tiny-moov-last", pytest.param("hero5", marks=needs_sample),
           pytest.param("hero5-faststart", marks=needs_sample)]


def check_error(error: HmbenchError, path: Path) -> str:
    """The message, after checking it names the file and comes with a hint."""
    assert path.name in str(error), str(error)
    assert error.hint
    return str(error)


def open_or_error(read, path: Path):
    """``read(path)``, or the HmbenchError it raised (checked); anything else escapes and fails the test."""
    try:
        return read(path)
    except HmbenchError as e:
        check_error(e, path)
        return e


def cut_points(data: bytes) -> list[int]:
    """Cuts inside ftyp, at several points inside moov and mdat, and 1 byte before the end."""
    boxes = top_level(data)
    cuts = [1, 4, 7, 9, boxes[b"ftyp"][1] - 1]
    for typ in (b"moov", b"mdat"):
        off, size = boxes[typ]
        cuts += [off + 3, off + 8, off + 12] + [off + int(size * f) for f in (0.1, 0.25, 0.5, 0.75, 0.9)] + [off + size - 1]
    return sorted(set(cuts + [len(data) - 1]))


def whole_prefix(track: mp4.Track, file_size: int) -> int:
    """How many of the track's first samples lie whole inside a file of ``file_size`` bytes."""
    whole = track.offsets + track.sizes <= file_size
    return int(np.argmin(whole)) if not whole.all() else track.n


# -- the low-level parser ---------------------------------------------------------------

@pytest.mark.parametrize("moov_last", [False, True])
def test_the_tiny_mp4_reads_back(tmp_path, moov_last):
    """The hand-built file is what the cut tests below rely on: check the parser reads it right."""
    path = tmp_path / "tiny.mp4"
    path.write_bytes(tiny_mp4(moov_last))
    video, meta = mp4.read_tracks(path)
    assert (video.handler, video.sample_format, video.track_id, video.timescale) == ("vide", "avc1", 1, 600)
    assert video.sizes.tolist() == VIDEO_SIZES
    assert [s for _, s in mp4.read_samples(path, video)] == [bytes([65 + i]) * s for i, s in enumerate(VIDEO_SIZES)]
    assert video.durations.tolist() == [20, 20, 20, 20, 30, 30] and video.cts_offsets.tolist() == [10] * 6
    assert video.edit_delay_s == pytest.approx(0.5) and video.presentation_s()[0] == pytest.approx(0.5 + 10 / 600)
    assert (meta.handler_name, meta.sample_format, meta.n) == ("GoPro MET", "gpmd", 3)
    assert [s for _, s in mp4.read_samples(path, meta)] == [bytes([97 + i]) * META_SIZE for i in range(3)]
    assert mp4.read_udta(path)["FIRM"] == b"HD5.02.02.00.00"


@pytest.mark.parametrize("source", SOURCES)
def test_a_cut_file_raises_naming_it_or_reads_exactly_the_whole_samples(sources, source, tmp_path):
    data = sources[source]
    whole = tmp_path / "whole.mp4"
    whole.write_bytes(data)
    tracks = mp4.read_tracks(whole)
    moov_off, moov_size = top_level(data)[b"moov"]
    for cut in cut_points(data):
        path = tmp_path / f"{source}-cut{cut}.mp4"
        path.write_bytes(data[:cut])
        got = open_or_error(mp4.read_tracks, path)
        udta = open_or_error(mp4.read_udta, path)
        if cut < moov_off + moov_size:  # the index is cut: nothing can be read
            assert isinstance(got, HmbenchError) and isinstance(udta, HmbenchError), cut
            assert "truncated" in str(got) or "not an MP4" in str(got)
            continue
        assert not isinstance(got, HmbenchError) and len(got) == len(tracks) and "FIRM" in udta
        for track in got:
            indices = [i for i, _ in mp4.read_samples(path, track)]
            assert indices == list(range(whole_prefix(track, cut))), (cut, track.handler)
        path.unlink()


@pytest.mark.parametrize("source", ["tiny", pytest.param("hero5", marks=needs_sample)])  # both orders give one file here
def test_every_box_in_moov_cut_short_raises_naming_the_file_and_the_box(sources, source, tmp_path):
    # moov first, then only mdat's header: small files with a complete index. mdat declares
    # its size plus moov's, so the chunk offsets stay inside the file however much moov shrinks.
    data = moov_first(sources[source])
    (mdat_off, mdat_size), (_, moov_size) = top_level(data)[b"mdat"], top_level(data)[b"moov"]
    top = parse_tree(data[:mdat_off])
    mdat_header = struct.pack(">I4s", mdat_size + moov_size, b"mdat")
    moov = next(n for n in top if n[0] == b"moov")
    path = tmp_path / f"{source}.mp4"
    errors = 0
    for name, node in list(leaf_nodes([moov])):
        whole = node[1]
        for length in sorted({0, 1, 4, 7, 11, len(whole) // 2, len(whole) - 1}):
            if length >= len(whole):
                continue
            node[1] = whole[:length]
            path.write_bytes(build_tree(top) + mdat_header)
            got = open_or_error(mp4.read_tracks, path)
            if isinstance(got, HmbenchError):
                errors += 1
                assert f"/{name.rsplit('/', 1)[-1]}'" in str(got), (name, length, str(got))
            elif length == 0:
                assert node[0] not in READ_BOXES, f"{name} cut to 0 bytes was read without an error"
        node[1] = whole
    assert errors > 10


STSZ = "moov/trak/mdia/minf/stbl/stsz"
SIZE_CASES = {
    # name: (box path, new 32-bit size, 64-bit size when the 32-bit one is 1, what the message says)
    "mdat past the end": ("mdat", 0xFFFFFFF0, None, "box 'mdat' runs past the end of the file"),
    "mdat zero (to the end)": ("mdat", 0, None, "truncated before its index"),
    "mdat smaller than its header": ("mdat", 4, None, "box 'mdat' at byte .* declares 4 bytes"),
    "mdat 64-bit past the end": ("mdat", 1, 1 << 40, "box 'mdat' runs past the end of the file"),
    "moov past the end": ("moov", 0x7FFFFFF0, None, "box 'moov' runs past the end of the file"),
    "moov too small": ("moov", 5, None, "box 'moov' at byte .* declares 5 bytes"),
    "moov 64-bit smaller than its header": ("moov", 1, 12, "box 'moov' at byte .* declares 12 bytes"),
    "stsz past its parent": (STSZ, 0x10000, None, "box 'stsz' at byte .* in 'moov/trak.1./mdia/minf/stbl'"),
    "stsz zero (to the end of stbl)": (STSZ, 0, None, r"'moov/trak\[1\]' \(track 1\) has no chunk offsets"),
    "stsz smaller than its header": (STSZ, 3, None, "box 'stsz' at byte .* declares 3 bytes"),
    "stsz 64-bit smaller than its header": (STSZ, 1, 15, "box 'stsz' at byte .* declares 15 bytes"),
    "trak past moov": ("moov/trak", 0x7FFFFFF0, None, "box 'trak' at byte .* in 'moov' declares"),
}


@pytest.mark.parametrize("case", SIZE_CASES)
@pytest.mark.parametrize("source", SOURCES)
def test_a_damaged_size_field_raises_naming_the_file_and_the_box(sources, source, case, tmp_path):
    """Except a last mdat whose size runs past the end or to it: that file only looks cut, and opens."""
    where, size, large, message = SIZE_CASES[case]
    data = bytearray(sources[source])
    off = inner_offset(bytes(data), where)
    struct.pack_into(">I", data, off, size)
    if large is not None:
        struct.pack_into(">Q", data, off + 8, large)
    path = tmp_path / f"{source}.mp4"
    path.write_bytes(bytes(data))
    got = open_or_error(mp4.read_tracks, path)
    moov_is_first = top_level(sources[source])[b"moov"][0] < top_level(sources[source])[b"mdat"][0]
    if where == "mdat" and size in (0, 1, 0xFFFFFFF0) and moov_is_first:
        assert not isinstance(got, HmbenchError)  # mdat is last: it only looks truncated
    else:
        assert isinstance(got, HmbenchError), case
        assert re.search(message, str(got)), str(got)


@pytest.mark.parametrize("source", SOURCES)
def test_garbage_bytes_raise_naming_the_file_or_parse(sources, source, tmp_path):
    data = sources[source]
    moov_off, moov_size = top_level(data)[b"moov"]
    rng = np.random.default_rng(14)
    path = tmp_path / f"{source}.mp4"
    errors = 0
    for _ in range(60):
        damaged = bytearray(data)
        pos = int(rng.integers(moov_off, moov_off + moov_size - 8))
        damaged[pos:pos + 8] = rng.integers(0, 256, 8, dtype=np.uint8).tobytes()
        path.write_bytes(bytes(damaged))
        errors += isinstance(open_or_error(mp4.read_tracks, path), HmbenchError)
        open_or_error(mp4.read_udta, path)
    # The whole index replaced by noise, a file of noise, a text file, an empty file: errors.
    noise = rng.integers(0, 256, moov_size - 8, dtype=np.uint8).tobytes()
    for junk in (data[:moov_off + 8] + noise + data[moov_off + moov_size:], noise[:4096], b"hello\n" * 100, b""):
        path.write_bytes(junk)
        assert isinstance(open_or_error(mp4.read_tracks, path), HmbenchError)
    assert errors > 0


def test_damaged_sample_tables_raise_before_allocating(tmp_path):
    """Counts of billions in a damaged table: an error naming the box, not a MemoryError or a hang."""
    data = tiny_mp4()
    cases = {  # box path -> byte offset in its payload, new 32-bit value
        "stsz sample count": ("moov/trak/mdia/minf/stbl/stsz", 16, 0xFFFFFFFF),
        "stsc samples per chunk": ("moov/trak/mdia/minf/stbl/stsc", 16 + 4, 0xFFFFFFFF),
        "stsc first chunk 0": ("moov/trak/mdia/minf/stbl/stsc", 16, 0),
        "stts run length": ("moov/trak/mdia/minf/stbl/stts", 16, 0xFFFFFFFF),
        "ctts run length": ("moov/trak/mdia/minf/stbl/ctts", 16, 0xFFFFFFFF),
        "co64 chunk offset high word": ("moov/trak/mdia/minf/stbl/co64", 16, 0x80000000),
        "elst entry count": ("moov/trak/edts/elst", 12, 0xFFFFFFFF),
        "mdhd timescale": ("moov/trak/mdia/mdhd", 8 + 20, 0),
    }
    outcomes = {}
    for name, (where, at, value) in cases.items():
        damaged = bytearray(data)
        struct.pack_into(">I", damaged, inner_offset(data, where) + at, value)
        path = tmp_path / "tiny.mp4"
        path.write_bytes(bytes(damaged))
        got = open_or_error(mp4.read_tracks, path)
        outcomes[name] = "error" if isinstance(got, HmbenchError) else got[0].n
    # Run lengths past the sample count are clipped to it; the others are damage.
    assert outcomes == {"stsz sample count": "error", "stsc samples per chunk": 6, "stsc first chunk 0": "error",
                        "stts run length": 6, "ctts run length": 6, "co64 chunk offset high word": "error",
                        "elst entry count": "error", "mdhd timescale": "error"}


# -- what a user opens: the gopro dataset and the recording adapter's video frames ------

def test_a_gopro_clip_cut_in_its_last_telemetry_payload_opens_with_the_whole_payloads(tmp_path):
    clip = build_gopro_mp4(tmp_path / "GOPR0001.MP4", clip_frames(75), gyro_payloads(2.5))
    data = clip.read_bytes()
    cut = tmp_path / "GOPR0002.MP4"
    cut.write_bytes(data[:len(data) - 100])  # the last mdat holds the three GPMF payloads
    tel = read_telemetry(cut)
    assert (tel.payloads, tel.payloads_in_file) == (3, 2)
    assert tel.streams["GYRO"].samples.shape == (800, 3)
    ds = GoProDataset(str(cut))
    assert ds.recordings[0].track.t_s[-1] < 2.01
    pairs = list(ds.pairs("test", PROTOCOL))
    assert pairs and max(p.meta["t1_s"] for p in pairs) <= ds.recordings[0].track.t_s[-1]
    assert ds.skipped["test"]["not_covered"] > 0  # the frames after the last whole payload have no truth


@pytest.mark.parametrize("where", ["ftyp", "moov", "video mdat"])
def test_a_gopro_clip_cut_before_its_index_ends_raises(tmp_path, where):
    clip = build_gopro_mp4(tmp_path / "GOPR0001.MP4", clip_frames(40), gyro_payloads(1.3))
    data = clip.read_bytes()
    boxes = top_level(data)
    at = {"ftyp": 10, "moov": boxes[b"moov"][0] + boxes[b"moov"][1] // 2, "video mdat": boxes[b"mdat"][0] + 100}[where]
    cut = tmp_path / "GOPR0002.MP4"
    cut.write_bytes(data[:at])
    with pytest.raises(HmbenchError) as info:
        GoProDataset(str(cut))
    assert "truncated" in check_error(info.value, cut)


def test_damaged_telemetry_payloads_are_left_out_or_raise(tmp_path, caplog):
    caplog.set_level(logging.WARNING, logger="hmbench.datasets")
    good = gyro_payloads(2.5)
    bad_tsmp = payload(nest("STRM", text("TSMP", "x"), shorts("SCAL", [[1000]]), shorts("GYRO", np.zeros((400, 3)))))
    clip = build_gopro_mp4(tmp_path / "G1.MP4", clip_frames(75), [good[0], bad_tsmp, good[2]])
    tel = read_telemetry(clip)
    assert tel.payloads_damaged == 1 and tel.streams["GYRO"].payload_counts.tolist()[1] == 0
    assert "telemetry payload 1 (at 1.001 s) is damaged (property TSMP" in caplog.text
    assert GoProDataset(str(clip)).recordings[0].track.t_s.size == tel.streams["GYRO"].t_s.size

    all_bad = build_gopro_mp4(tmp_path / "G2.MP4", clip_frames(40), [bad_tsmp, bad_tsmp])
    with pytest.raises(HmbenchError, match="of its 2 telemetry payloads, 2 are damaged") as info:
        GoProDataset(str(all_bad))
    check_error(info.value, all_bad)

    two_channels = payload(nest("STRM", shorts("SCAL", [[1000]]), shorts("GYRO", np.zeros((400, 2)))))
    clip = build_gopro_mp4(tmp_path / "G3.MP4", clip_frames(40), [two_channels, two_channels])
    with pytest.raises(HmbenchError, match="2 channels, not 3") as info:
        GoProDataset(str(clip))
    check_error(info.value, clip)

    stalled = build_gopro_mp4(tmp_path / "G4.MP4", clip_frames(40), gyro_payloads(1.3), payload_ms=0)
    with pytest.raises(HmbenchError, match="do not increase") as info:
        GoProDataset(str(stalled))
    check_error(info.value, stalled)


def test_a_video_ffmpeg_opens_without_a_picture_size_raises(tmp_path):
    """A first video sample of 2 GB: FFmpeg opens the file but reports 0x0, which no lens default can use."""
    clip = build_gopro_mp4(tmp_path / "G.MP4", clip_frames(40), gyro_payloads(1.3))
    data = bytearray(clip.read_bytes())
    struct.pack_into(">I", data, inner_offset(bytes(data), "moov/trak/mdia/minf/stbl/stsz") + 8 + 12, 0x7FFFFFFF)
    clip.write_bytes(bytes(data))
    with pytest.raises(HmbenchError, match="reports a 0x0 frame size") as info:
        GoProDataset(str(clip))
    check_error(info.value, clip)


def test_gpmf_nesting_past_the_limit_is_a_gpmf_error():
    deep = klv("GYRO", "s", 6, 1, b"\0" * 6)
    for _ in range(gpmf.MAX_DEPTH + 2):
        deep = nest("DEVC", deep)
    with pytest.raises(gpmf.GPMFError, match="nest more than"):
        gpmf.parse(deep)


@needs_sample
@pytest.mark.parametrize("where", ["ftyp", "moov", "mdat", "last byte"])
def test_the_hero5_clip_cut_anywhere_raises_naming_it(tmp_path, where):
    data = SAMPLE.read_bytes()
    boxes = top_level(data)
    at = {"ftyp": 10, "moov": boxes[b"moov"][0] + 5000, "mdat": boxes[b"mdat"][0] + 2_000_000,
          "last byte": len(data) - 1}[where]
    cut = tmp_path / "hero5-cut.mp4"
    cut.write_bytes(data[:at])
    with pytest.raises(HmbenchError) as info:
        GoProDataset(str(cut))
    assert "truncated" in check_error(info.value, cut)


@needs_sample
def test_the_faststart_hero5_clip_cut_in_mdat_opens_with_the_whole_frames_and_gyro(sources, tmp_path):
    data = sources["hero5-faststart"]
    whole = tmp_path / "whole.mp4"
    whole.write_bytes(data)
    video, meta = [next(t for t in mp4.read_tracks(whole) if t.handler == h) for h in ("vide", "meta")]
    mdat_off, mdat_size = top_level(data)[b"mdat"]
    at = mdat_off + mdat_size // 2
    cut = tmp_path / "hero5-half.mp4"
    cut.write_bytes(data[:at])
    frames_whole, payloads_whole = whole_prefix(video, at), whole_prefix(meta, at)
    assert 0 < frames_whole < video.n and 1 < payloads_whole < meta.n

    frames = VideoFrames(cut)  # what the recording adapter opens
    assert frames.timing == "MP4 sample table" and frames.times_s.size == video.n
    decoded = [i for i, _ in frames.iter_frames(range(video.n), 32, 18)]
    assert decoded == list(range(len(decoded))) and 0 < len(decoded) <= frames_whole
    assert frames.decoded_until == len(decoded)

    ds = GoProDataset(str(cut))
    track = ds.recordings[0].track
    assert meta.start_s()[payloads_whole - 1] < track.t_s[-1] <= meta.end_s()[payloads_whole - 1] + 0.01
    pairs = list(ds.pairs("test", PROTOCOL))
    assert pairs and max(p.meta["frame1"] for p in pairs) < frames_whole
    assert sum(ds.skipped["test"].values()) > 0


@needs_sample
def test_the_faststart_hero5_clip_cut_just_after_its_index_says_it_is_truncated(sources, tmp_path):
    data = sources["hero5-faststart"]
    moov_off, moov_size = top_level(data)[b"moov"]
    cut = tmp_path / "hero5-empty.mp4"
    cut.write_bytes(data[:moov_off + moov_size + 100])
    with pytest.raises(HmbenchError, match=r"of its 13 telemetry payloads, 13 lie past the end of the file") as info:
        GoProDataset(str(cut))
    check_error(info.value, cut)


@needs_sample
def test_a_damaged_audio_track_falls_back_to_the_container_frame_rate(tmp_path):
    """Our parser refuses the index; FFmpeg still plays the video: its frame rate gives the times."""
    top = parse_tree(SAMPLE.read_bytes())
    moov = next(n for n in top if n[0] == b"moov")
    sound = [n for n in moov[1] if n[0] == b"trak"][1]
    mdhd = next(node for name, node in leaf_nodes([sound]) if name.endswith("mdhd"))
    mdhd[1] = b""
    path = tmp_path / "hero5-no-mdhd.mp4"
    path.write_bytes(build_tree(top))
    with pytest.raises(HmbenchError, match=r"'moov/trak\[2\]/mdia/mdhd' is 0 bytes"):
        mp4.read_tracks(path)
    frames = VideoFrames(path)
    assert frames.timing == "container frame rate" and frames.times_s.size == 362
    assert np.diff(frames.times_s) == pytest.approx(1 / 29.97, rel=1e-3)
    with pytest.raises(HmbenchError) as info:  # the gopro adapter needs the index for its telemetry
        GoProDataset(str(path))
    assert "mdhd" in check_error(info.value, path)
