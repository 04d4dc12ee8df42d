"""A small reader for the ISO-BMFF (MP4/MOV) box structure: tracks and their sample tables.

Only ``moov`` is read into memory; sample payloads are read on demand by byte offset, so a
file of many gigabytes costs a few megabytes. Used for exact video frame times (``stts``,
``ctts``, ``elst``) and, by the GoPro adapter, to locate GPMF payloads in the ``meta`` track.

Box layout (ISO/IEC 14496-12): 32-bit big-endian size, 4-byte type; size 1 means a 64-bit
size follows, size 0 means "to the end of the file". Full boxes start with version (1 byte)
and flags (3 bytes).

Damaged files: box headers are decoded in one place (``_box_header``) and box fields read
through bounds-checked ``Fields``, so a file cut short or a damaged size or count raises
``HmbenchError`` naming the file and the box, never ``struct.error`` or ``IndexError``;
counts are checked before arrays are sized by them. A file cut inside its media data, with
``moov`` whole, still reads: ``read_samples`` stops at the first sample not wholly inside.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from hmbench.errors import HmbenchError

_CONTAINERS = {b"moov", b"trak", b"mdia", b"minf", b"stbl", b"edts", b"dinf", b"udta"}


@dataclass
class Box:
    """One top-level box: its type, where its payload starts (after the header), its payload size.

    ``size`` is -1 for a box cut off by the end of the file. ``end`` is the byte after the box
    as its size field declares it (past the end of the file for a cut box), None when the
    file ends inside the box's header so that its size is unknown.
    """

    type: bytes
    start: int
    size: int
    end: int | None


@dataclass
class Track:
    """One ``trak`` of the movie, with per-sample byte positions and times.

    Attributes:
        track_id: the ``tkhd`` track id.
        handler: ``hdlr`` subtype, e.g. ``"vide"``, ``"soun"``, ``"meta"``.
        handler_name: ``hdlr`` component name, e.g. ``"GoPro MET"``.
        sample_format: first ``stsd`` entry's format, e.g. ``"avc1"``, ``"gpmd"``.
        timescale: ``mdhd`` ticks per second.
        offsets: (N,) int64 byte offset of each sample in the file.
        sizes: (N,) int64 byte size of each sample.
        dts: (N,) int64 decode time of each sample, ticks.
        durations: (N,) int64 duration of each sample, ticks.
        cts_offsets: (N,) int64 composition offset of each sample, ticks (0 without ``ctts``).
        edit_media_time: media time (ticks) where the first non-empty edit starts, 0 without ``elst``.
        edit_delay_s: presentation delay from leading empty edits, seconds.
    """

    track_id: int
    handler: str
    handler_name: str
    sample_format: str
    timescale: int
    offsets: np.ndarray
    sizes: np.ndarray
    dts: np.ndarray
    durations: np.ndarray
    cts_offsets: np.ndarray
    edit_media_time: int = 0
    edit_delay_s: float = 0.0

    @property
    def n(self) -> int:
        return int(self.sizes.size)

    def start_s(self) -> np.ndarray:
        """(N,) float64 decode start time of each sample on the movie timeline, seconds."""
        return (self.dts - self.edit_media_time) / self.timescale + self.edit_delay_s

    def end_s(self) -> np.ndarray:
        """(N,) float64 decode end time of each sample, seconds."""
        return (self.dts + self.durations - self.edit_media_time) / self.timescale + self.edit_delay_s

    def presentation_s(self) -> np.ndarray:
        """(N,) float64 presentation times in presentation order (what a decoder outputs), seconds."""
        pts = (self.dts + self.cts_offsets - self.edit_media_time) / self.timescale + self.edit_delay_s
        return np.sort(pts)


# What a user can do about a box that is cut short or whose numbers do not add up.
DAMAGED_HINT = ("the file is damaged or truncated; re-copy it from the camera or card, or re-mux it "
                "with: ffmpeg -i IN -c copy OUT.mp4")


def _fourcc(typ: bytes) -> str:
    """A box type for messages: the four letters, or hex when they are not printable (garbage)."""
    return typ.decode("latin-1") if all(32 <= c < 127 for c in typ) else "0x" + typ.hex()


def _box_header(head: bytes, off: int, end: int) -> tuple[bytes, int, int] | None:
    """Decode the box header at the start of ``head``, for a box at byte ``off`` of a region ending at ``end``.

    Returns ``(type, header bytes, declared size in bytes)``, size 0 resolved to "until
    ``end``"; None when ``head`` is too short to hold the header (the region ends inside it).
    The caller checks the size against the region: here it may be too small or run past ``end``.
    """
    if len(head) < 8:
        return None
    size, typ = struct.unpack_from(">I4s", head, 0)
    if size == 1:
        if len(head) < 16:
            return None
        return typ, 16, struct.unpack_from(">Q", head, 8)[0]
    if size == 0:
        return typ, 8, end - off
    return typ, 8, size


def _iter_boxes(buf: bytes, start: int, end: int, where: str, parent: str,
                base: int = 0) -> Iterator[tuple[bytes, int, int]]:
    """Yield ``(type, payload start, payload size)`` for the boxes in ``buf[start:end]``.

    ``parent`` names the enclosing box and ``base`` is the file offset of ``buf[0]``, both for
    messages. Fewer than 8 bytes left at the end are padding (QuickTime ends ``udta`` with
    four zero bytes), not a box.

    Raises:
        HmbenchError: a box's size is smaller than its header or runs past ``parent``.
    """
    off = start
    while off + 8 <= end:
        decoded = _box_header(buf[off:min(off + 16, end)], off, end)
        if decoded is None:
            raise HmbenchError(f"{where}: the box at byte {base + off} in '{parent}' has a 64-bit size that is "
                               f"cut off by the end of '{parent}'", hint=DAMAGED_HINT)
        typ, header, size = decoded
        if size < header or off + size > end:
            raise HmbenchError(f"{where}: box '{_fourcc(typ)}' at byte {base + off} in '{parent}' declares "
                               f"{size} bytes, but '{parent}' has {end - off} left from there",
                               hint=DAMAGED_HINT)
        yield typ, off + header, size - header
        off += size


class Fields:
    """The payload of one box with bounds-checked big-endian reads.

    Every fixed field and table of every box is read through here, so a box cut short or a
    count that points past the box's end raises one ``HmbenchError`` naming the file, the box
    and the field, never ``struct.error`` or ``IndexError``.
    """

    def __init__(self, data: bytes, where: str, box: str):
        self.data, self.where, self.box = data, where, box

    def need(self, offset: int, nbytes: int, what: str) -> None:
        """Raise HmbenchError unless the payload holds ``nbytes`` from byte ``offset`` (for ``what``)."""
        if offset + nbytes > len(self.data):
            raise HmbenchError(f"{self.where}: box '{self.box}' is {len(self.data)} bytes, too short for its "
                               f"{what} ({offset + nbytes} bytes needed)", hint=DAMAGED_HINT)

    def unpack(self, fmt: str, offset: int, what: str) -> tuple[Any, ...]:
        """``struct.unpack_from(fmt)`` at byte ``offset`` of the payload."""
        self.need(offset, struct.calcsize(fmt), what)
        return struct.unpack_from(fmt, self.data, offset)

    def array(self, dtype: str, count: int, offset: int, what: str) -> np.ndarray:
        """(count,) int64: ``count`` big-endian numbers of ``dtype`` from byte ``offset``."""
        dt = np.dtype(dtype)
        self.need(offset, count * dt.itemsize, what)
        return np.frombuffer(self.data, dtype=dt, count=count, offset=offset).astype(np.int64)

    def version(self) -> int:
        """A full box's version byte (flags, the next 3 bytes, are not used here)."""
        return self.unpack(">B", 0, "version")[0]

    def table(self, dtype: str, width: int = 1) -> np.ndarray:
        """A full box's entry table: 32-bit entry count, then entries of ``width`` numbers; (count, width) int64."""
        (count,) = self.unpack(">I", 4, "entry count")
        return self.array(dtype, count * width, 8, f"{count} entries").reshape(count, width)


def top_level_boxes(f: BinaryIO, path: Path) -> list[Box]:
    """The file's top-level boxes, without reading their payloads.

    A last box cut by the end of the file (its size, or even its header, runs past it) is
    kept with ``size`` -1; nothing after it can be found.

    Raises:
        HmbenchError: a box's size field is smaller than its header (not an MP4/MOV, or damaged).
    """
    f.seek(0, 2)
    file_size = f.tell()
    boxes = []
    off = 0
    while off < file_size:
        f.seek(off)
        head = f.read(16)
        decoded = _box_header(head, off, file_size)
        if decoded is None:  # the file ends inside this box's header
            boxes.append(Box(head[4:8], off + len(head), -1, None))
            break
        typ, header, size = decoded
        if size < header:
            raise HmbenchError(f"{path}: not an MP4/MOV file, or damaged: box '{_fourcc(typ)}' at byte {off} "
                               f"declares {size} bytes, less than its own {header}-byte header",
                               hint="hmbench reads MP4/MOV containers; check the file plays, convert or re-mux "
                                    "it with ffmpeg")
        if off + size > file_size:
            boxes.append(Box(typ, off + header, -1, off + size))
            break
        boxes.append(Box(typ, off + header, size - header, off + size))
        off += size
    return boxes


def _runs(counts: np.ndarray, values: np.ndarray, total: int) -> np.ndarray:
    """Expand run-length ``(count, value)`` pairs (``stts``, ``ctts``) into at most ``total`` values.

    Clipping the counts first keeps a damaged count of billions from allocating billions.
    """
    ends = np.minimum(np.cumsum(counts), total)
    return np.repeat(values, np.diff(ends, prepend=0))


def _handler(fields: Fields) -> tuple[str, str]:
    """``hdlr``: the handler subtype (``"vide"``) and its name, C or Pascal (QuickTime) string."""
    (subtype,) = fields.unpack(">4s", 8, "handler type")
    name_raw = fields.data[24:]
    if name_raw[:1] and name_raw[0] == len(name_raw) - 1:  # QuickTime: Pascal string
        name_raw = name_raw[1:]
    return subtype.decode("latin-1"), name_raw.split(b"\0")[0].decode("latin-1").strip()


def _timescale(fields: Fields) -> int:
    """``mdhd`` or ``mvhd`` ticks per second (the field after the creation and modification times)."""
    (timescale,) = fields.unpack(">I", 20 if fields.version() == 1 else 12, "timescale")
    return timescale


def _edit_start(fields: Fields, movie_timescale: int) -> tuple[int, float]:
    """``elst``: media time (ticks) where the first non-empty edit starts, and the delay (s) of the
    empty edits before it."""
    (n,) = fields.unpack(">I", 4, "entry count")
    # Entry: segment duration, media time, then a 4-byte media rate.
    fmt, step = (">Qq", 20) if fields.version() == 1 else (">Ii", 12)
    fields.need(8, n * step, f"{n} edits")
    delay_s = 0.0
    for k in range(n):
        seg, mt = fields.unpack(fmt, 8 + k * step, f"edit {k}")
        if mt != -1:
            return mt, delay_s
        delay_s += seg / movie_timescale  # an empty edit delays the presentation
    return 0, delay_s


def _chunk_of_sample(stsc: np.ndarray, n_chunks: int, count: int, where: str,
                     stbl: str) -> tuple[np.ndarray, np.ndarray]:
    """Map samples to chunks from ``stsc`` rows ``(first chunk, samples per chunk, description)``.

    Returns (count,) int64 chunk of each sample and (n_chunks,) int64 index of each chunk's
    first sample. ``where`` and ``stbl`` (the sample table box) name the file and box in messages.

    Raises:
        HmbenchError: ``stsc`` does not start at chunk 1 or its chunk numbers go backwards, or
            the chunks hold fewer than ``count`` samples.
    """
    first = stsc[:, 0] - 1
    if first[0] != 0 or np.any(np.diff(first) < 0):  # a repeated first chunk is an empty run, harmless
        raise HmbenchError(f"{where}: box '{stbl}/stsc' does not list chunks from 1 upwards",
                           hint=DAMAGED_HINT)
    # Each stsc entry holds from its first chunk until the next entry's; clipped to the chunks
    # there are, so a damaged first-chunk number cannot make a run of billions.
    runs = np.diff(np.append(np.minimum(first, n_chunks), n_chunks))
    per_chunk = np.repeat(stsc[:, 1], runs)
    ends = np.cumsum(per_chunk)
    total = int(ends[-1]) if n_chunks else 0
    if total < count:
        raise HmbenchError(f"{where}: the chunk tables in '{stbl}' hold {total} samples, its stsz {count}",
                           hint=DAMAGED_HINT)
    # searchsorted, not np.repeat over samples per chunk: a damaged per-chunk count costs nothing.
    return np.searchsorted(ends, np.arange(count), side="right"), ends - per_chunk


def _parse_track(buf: bytes, start: int, end: int, movie_timescale: int, where: str, name: str, base: int,
                 file_end: int) -> Track | None:
    """One ``trak`` box ``buf[start:end]`` (named ``name`` in messages) as a Track; None without a sample table.

    ``base`` is the file offset of ``buf[0]``; ``file_end`` is where the file ends as its
    top-level boxes declare it (past the real end when the file is truncated), the limit
    for chunk offsets.
    """
    boxes: dict[bytes, Fields] = {}

    def collect(s: int, e: int, parent: str) -> None:
        for typ, ps, pl in _iter_boxes(buf, s, e, where, parent, base):
            box = f"{parent}/{_fourcc(typ)}"
            if typ in _CONTAINERS:
                collect(ps, ps + pl, box)
            elif typ not in boxes:
                boxes[typ] = Fields(buf[ps:ps + pl], where, box)

    collect(start, end, name)
    if b"mdhd" not in boxes or b"hdlr" not in boxes or b"stsz" not in boxes:
        return None
    timescale = _timescale(boxes[b"mdhd"])
    if timescale == 0:
        raise HmbenchError(f"{where}: box '{boxes[b'mdhd'].box}' gives the track 0 ticks per second",
                           hint=DAMAGED_HINT)
    handler, handler_name = _handler(boxes[b"hdlr"])
    track_id = 0
    if b"tkhd" in boxes:
        tkhd = boxes[b"tkhd"]
        (track_id,) = tkhd.unpack(">I", 20 if tkhd.version() == 1 else 12, "track id")
    sample_format = ""
    if b"stsd" in boxes and boxes[b"stsd"].unpack(">I", 4, "entry count")[0] > 0:
        sample_format = boxes[b"stsd"].unpack(">4s", 12, "first sample format")[0].decode("latin-1")

    stsz = boxes[b"stsz"]
    uniform, count = stsz.unpack(">II", 4, "sample size and count")
    if not uniform:  # a table of sizes bounds the count by the box's length, before anything is allocated
        stsz.need(12, 4 * count, f"{count} sample sizes")
    if b"stco" in boxes:
        chunk_offsets = boxes[b"stco"].table(">u4")[:, 0]
    elif b"co64" in boxes:
        chunk_offsets = boxes[b"co64"].table(">u8")[:, 0]  # > 2**63 wraps negative: caught below
    else:
        raise HmbenchError(f"{where}: '{name}' (track {track_id}) has no chunk offsets (stco/co64)",
                           hint=DAMAGED_HINT)
    bad = (chunk_offsets < 0) | (chunk_offsets >= file_end)
    if np.any(bad):
        raise HmbenchError(f"{where}: '{name}' (track {track_id}) has a chunk at byte "
                           f"{int(chunk_offsets[bad][0]) % 2**64}, past the end of the file ({file_end} bytes as "
                           "its boxes declare it)", hint=DAMAGED_HINT)
    stsc = boxes[b"stsc"].table(">u4", 3) if b"stsc" in boxes else np.zeros((0, 3), np.int64)
    if stsc.shape[0] == 0:
        stsc = np.array([[1, 1, 1]], dtype=np.int64)
    # Checked before the per-sample arrays exist, so a damaged uniform stsz count cannot allocate them.
    chunk_of_sample, first_in_chunk = _chunk_of_sample(stsc, chunk_offsets.size, count, where,
                                                       stsz.box.rsplit("/", 1)[0])
    if uniform:
        sizes = np.full(count, uniform, dtype=np.int64)
    else:
        sizes = stsz.array(">u4", count, 12, f"{count} sample sizes")
    csum = np.concatenate([[0], np.cumsum(sizes)])
    offsets = chunk_offsets[chunk_of_sample] + csum[:count] - csum[first_in_chunk[chunk_of_sample]]

    stts = boxes[b"stts"].table(">u4", 2) if b"stts" in boxes else np.zeros((0, 2), np.int64)
    durations = _runs(stts[:, 0], stts[:, 1], count)
    if durations.size < count:  # a missing tail: repeat the last duration
        fill = durations[-1] if durations.size else 1
        durations = np.concatenate([durations, np.full(count - durations.size, fill, np.int64)])
    dts = np.concatenate([[0], np.cumsum(durations)[:-1]]).astype(np.int64)
    cts = np.zeros(count, dtype=np.int64)
    if b"ctts" in boxes:
        ctts = boxes[b"ctts"]
        table = ctts.table(">u4", 2)
        offsets_ticks = table[:, 1]
        if ctts.version() == 1:  # signed offsets; the sample counts stay unsigned
            offsets_ticks = offsets_ticks.astype(np.uint32).view(np.int32).astype(np.int64)
        rep = _runs(table[:, 0], offsets_ticks, count)
        cts[:rep.size] = rep
    media_time, delay_s = _edit_start(boxes[b"elst"], movie_timescale) if b"elst" in boxes else (0, 0.0)
    return Track(track_id=track_id, handler=handler, handler_name=handler_name, sample_format=sample_format,
                 timescale=timescale, offsets=offsets, sizes=sizes, dts=dts, durations=durations,
                 cts_offsets=cts, edit_media_time=media_time, edit_delay_s=delay_s)


def _read_moov(path: Path) -> tuple[bytes, int, int]:
    """The payload of the file's ``moov`` box, its file offset, and the file's end as its boxes declare it.

    Raises:
        HmbenchError: the file is missing, not an MP4/MOV, or has no complete ``moov``
            (typically a recording cut off before the camera finished writing it).
    """
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise HmbenchError(f"{path}: cannot open ({exc.strerror})", hint="check the path") from None
    with f:
        boxes = top_level_boxes(f, path)
        moov = next((b for b in boxes if b.type == b"moov"), None)
        if moov is None or moov.size < 0:
            raise HmbenchError(f"{path}: no complete 'moov' index box; {_why_no_moov(boxes, f.seek(0, 2))}",
                               hint="re-copy the file, or repair it (e.g. untrunc) and re-encode with ffmpeg")
        f.seek(moov.start)
        # A box whose size is unknown (its header is cut) may have reached anywhere.
        ends = [b.end for b in boxes]
        known_ends = [end for end in ends if end is not None]
        return f.read(moov.size), moov.start, (2**63 - 1 if len(known_ends) < len(ends) else max(known_ends))


def _why_no_moov(boxes: list[Box], file_size: int) -> str:
    """The end of the no-moov message: which box the file ends inside, if any."""
    if boxes and boxes[-1].end is None:
        return f"the file ({file_size} bytes) ends inside a box header: it is truncated"
    if boxes and boxes[-1].size < 0:
        last = boxes[-1]
        return (f"box '{_fourcc(last.type)}' runs past the end of the file ({file_size} bytes) to byte {last.end}: "
                "the file is truncated, or that box's size field is damaged")
    return f"the file ({file_size} bytes) is truncated before its index, or not an MP4/MOV"


def read_tracks(path: str | Path) -> list[Track]:
    """Every track of an MP4/MOV file with its sample table.

    Raises:
        HmbenchError: the file is missing, not an MP4/MOV, lacks its ``moov`` index
            (typically a recording cut off before the camera finished writing it), or a box
            inside ``moov`` is cut short or inconsistent. The message names the file and the box.
    """
    path = Path(path)
    buf, base, file_end = _read_moov(path)
    where = str(path)
    movie_timescale = 1000
    tracks = []
    for typ, ps, pl in _iter_boxes(buf, 0, len(buf), where, "moov", base):
        if typ == b"mvhd":
            movie_timescale = _timescale(Fields(buf[ps:ps + pl], where, "moov/mvhd")) or 1000
    n_trak = 0
    for typ, ps, pl in _iter_boxes(buf, 0, len(buf), where, "moov", base):
        if typ == b"trak":
            n_trak += 1
            track = _parse_track(buf, ps, ps + pl, movie_timescale, where, f"moov/trak[{n_trak}]", base, file_end)
            if track is not None:
                tracks.append(track)
    return tracks


def read_udta(path: str | Path) -> dict[str, bytes]:
    """The payloads of the boxes inside ``moov/udta`` by type (GoPro keeps ``FIRM``, ``LENS``, ... there).

    Raises:
        HmbenchError: as ``read_tracks``, for the file, its ``moov`` or a box inside ``udta``.
    """
    path = Path(path)
    buf, base, _ = _read_moov(path)
    out: dict[str, bytes] = {}
    for typ, ps, pl in _iter_boxes(buf, 0, len(buf), str(path), "moov", base):
        if typ == b"udta":
            for t2, p2, l2 in _iter_boxes(buf, ps, ps + pl, str(path), "moov/udta", base):
                out.setdefault(t2.decode("latin-1"), buf[p2:p2 + l2])
    return out


def read_samples(path: str | Path, track: Track, indices: Iterable[int] | None = None) -> Iterator[tuple[int, bytes]]:
    """Yield ``(index, bytes)`` for the samples of ``track`` (all, or ``indices``), reading lazily.

    A sample that lies beyond the end of the file (truncated recording) ends the iteration.
    """
    idx = range(track.n) if indices is None else indices
    with open(path, "rb") as f:
        f.seek(0, 2)
        file_size = f.tell()
        for i in idx:
            off, size = int(track.offsets[i]), int(track.sizes[i])
            if off + size > file_size:
                return
            f.seek(off)
            yield i, f.read(size)
