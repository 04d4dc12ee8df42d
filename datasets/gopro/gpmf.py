"""A small reader for GoPro's GPMF telemetry: key-length-value entries, nesting, typed values.

Format (GoPro's public GPMF documentation, github.com/gopro/gpmf-parser): every entry is an
8-byte header, then its payload padded to a multiple of 4 bytes; everything is big-endian.

    FourCC (4 bytes) | type (1 byte, ASCII) | structure size (1 byte) | repeat (2 bytes)

The payload holds ``repeat`` samples of ``structure size`` bytes each. Type ``\\0`` means
the payload is itself a sequence of entries (``DEVC`` devices hold ``STRM`` streams). Inside
a stream, sticky properties (``SCAL``, ``ORIN``, ``SIUN``, ``STNM``, ``TYPE``) come before
the data entry they describe (``GYRO``, ``ACCL``, ``CORI``, ...).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

# GPMF type character -> numpy big-endian dtype. 'c' (text), 'F' (FourCC), 'U' (date),
# 'G' (16-byte id) and '?' (a structure described by TYPE) are handled separately.
NUMERIC = {
    "b": ">i1", "B": ">u1", "s": ">i2", "S": ">u2", "l": ">i4", "L": ">u4",
    "j": ">i8", "J": ">u8", "f": ">f4", "d": ">f8",
}
# Q-format fixed point: stored as an integer, value = raw / 2**fraction_bits.
FIXED = {"q": (">i4", 16), "Q": (">i8", 32)}


@dataclass
class Entry:
    """One KLV entry.

    Attributes:
        key: the FourCC, e.g. ``"GYRO"``.
        type: the type character (``"\\0"`` for nested entries).
        struct_size: bytes per sample.
        repeat: number of samples.
        raw: the payload without padding (``struct_size * repeat`` bytes).
        children: nested entries when ``type`` is ``"\\0"``.
    """

    key: str
    type: str
    struct_size: int
    repeat: int
    raw: bytes = b""
    children: list[Entry] = field(default_factory=list)

    @property
    def nested(self) -> bool:
        return self.type == "\0"

    def text(self) -> str:
        """The payload as text (type ``c``), trailing NULs removed."""
        return self.raw.split(b"\0")[0].decode("latin-1").strip() if self.type == "c" else ""

    def values(self, type_spec: str | None = None) -> np.ndarray:
        """Numeric payload as (repeat, elements per sample) float64 or int64.

        Args:
            type_spec: for type ``"?"``, the stream's ``TYPE`` string (one type char per
                element, all the same numeric type is required here).

        Raises:
            ValueError: the type is not numeric, or the sizes do not add up.
        """
        kind = self.type
        if kind == "?":
            if not type_spec or len(set(type_spec)) != 1:
                raise ValueError(f"{self.key}: structured type {type_spec!r} is not supported")
            kind = type_spec[0]
        if kind in NUMERIC:
            dtype = np.dtype(NUMERIC[kind])
            scale_bits = 0
        elif kind in FIXED:
            dtype, scale_bits = np.dtype(FIXED[kind][0]), FIXED[kind][1]
        else:
            raise ValueError(f"{self.key}: type {kind!r} is not numeric")
        if self.struct_size % dtype.itemsize:
            raise ValueError(f"{self.key}: structure size {self.struct_size} is not a multiple of {dtype.itemsize}")
        per = self.struct_size // dtype.itemsize
        arr = np.frombuffer(self.raw, dtype=dtype, count=per * self.repeat).reshape(self.repeat, per)
        if scale_bits:
            return arr.astype(np.float64) / float(2 ** scale_bits)
        return arr.astype(np.float64 if dtype.kind == "f" else np.int64)

    def find(self, key: str) -> Entry | None:
        """The first direct child with this key."""
        return next((c for c in self.children if c.key == key), None)


class GPMFError(ValueError):
    """The bytes are not well-formed GPMF."""


# GoPro nests DEVC > STRM > data; deeper nesting is damage, and unbounded recursion would
# end in RecursionError on a payload of nested headers.
MAX_DEPTH = 8


def parse(buf: bytes, offset: int = 0, end: int | None = None, depth: int = 0) -> list[Entry]:
    """Parse a GPMF payload (one MP4 sample of the ``gpmd`` track) into a tree of entries.

    Raises:
        GPMFError: an entry's header is not a FourCC, its size runs past its parent, or
            entries nest more than ``MAX_DEPTH`` deep.
    """
    end = len(buf) if end is None else end
    if depth > MAX_DEPTH:
        raise GPMFError(f"entries nest more than {MAX_DEPTH} deep at byte {offset}")
    out: list[Entry] = []
    while offset + 8 <= end:
        key_raw = buf[offset:offset + 4]
        if key_raw == b"\0\0\0\0":  # padding at the end of a payload
            break
        if not all(32 <= c < 127 for c in key_raw):
            raise GPMFError(f"bad FourCC {key_raw!r} at byte {offset}")
        type_char, struct_size, repeat = struct.unpack_from(">cBH", buf, offset + 4)
        size = struct_size * repeat
        padded = (size + 3) & ~3
        start = offset + 8
        if start + size > end:
            raise GPMFError(f"{key_raw.decode()} at byte {offset} declares {size} bytes, only {end - start} left")
        entry = Entry(key_raw.decode("latin-1"), type_char.decode("latin-1"), struct_size, repeat)
        if entry.nested:
            entry.children = parse(buf, start, start + size, depth + 1)
        else:
            entry.raw = buf[start:start + size]
        out.append(entry)
        offset = start + padded
    return out


@dataclass
class Stream:
    """The samples of one data key in one ``STRM`` of one payload, with their sticky properties.

    Attributes:
        device: the ``DVNM`` device name (``"Camera"``, ``"Karma 1.0"``, ...).
        key: the data FourCC (``"GYRO"``).
        name: the ``STNM`` stream name, if any.
        samples: (repeat, elements) float64, already divided by ``SCAL``.
        scale: (elements,) the ``SCAL`` divisors applied (1 when absent).
        units: ``SIUN`` or ``UNIT`` text.
        orin: ``ORIN`` axis-order text (HERO8 and later), or None.
        tsmp: ``TSMP`` total samples delivered so far, or None.
        stmp_us: ``STMP`` microsecond time stamp of the first sample, or None.
    """

    device: str
    key: str
    name: str
    samples: np.ndarray
    scale: np.ndarray
    units: str = ""
    orin: str | None = None
    tsmp: int | None = None
    stmp_us: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def _numbers(entry: Entry) -> np.ndarray:
    """A numeric sticky property's values (``SCAL``, ``TSMP``, ``STMP``, ``TMPC``), flattened: (n >= 1,) float64.

    Raises:
        GPMFError: the property is not numeric or holds no value (a damaged payload).
    """
    try:
        values = entry.values().reshape(-1)
    except ValueError as exc:
        raise GPMFError(f"property {exc}") from None
    if values.size == 0:
        raise GPMFError(f"property {entry.key} holds no value")
    return values.astype(np.float64)


_STICKY = {"SCAL", "ORIN", "SIUN", "UNIT", "STNM", "TYPE", "TSMP", "STMP", "TMPC", "ORIO", "MTRX", "EMPT",
           "TIMO", "TICK", "TOCK", "RMRK"}


def streams(entries: list[Entry], wanted: set[str] | None = None) -> list[Stream]:
    """Flatten ``DEVC/STRM`` nesting into the data streams of one payload.

    Args:
        entries: the result of ``parse``.
        wanted: data keys to keep (e.g. ``{"GYRO", "CORI", "IORI"}``); all numeric ones if None.

    Raises:
        GPMFError: a sticky property of a kept stream is not numeric or empty.
    """
    out: list[Stream] = []
    for devc in entries:
        if devc.key != "DEVC" or not devc.nested:
            continue
        dvnm = devc.find("DVNM")
        device = dvnm.text() if dvnm else ""
        for strm in devc.children:
            if strm.key != "STRM" or not strm.nested:
                continue
            props: dict[str, Entry] = {}
            for e in strm.children:
                if e.key in _STICKY or e.nested:
                    props[e.key] = e
                    continue
                if wanted is not None and e.key not in wanted:
                    continue
                type_spec = props["TYPE"].text() if "TYPE" in props else None
                try:
                    values = e.values(type_spec).astype(np.float64)
                except ValueError:
                    continue
                scale = np.ones(values.shape[1])
                if "SCAL" in props:
                    scal = _numbers(props["SCAL"])
                    if scal.size in (1, values.shape[1]) and np.all(scal != 0):
                        scale = np.broadcast_to(scal, scale.shape).copy()
                units = props["SIUN"].text() if "SIUN" in props else (props["UNIT"].text() if "UNIT" in props else "")
                tsmp = int(_numbers(props["TSMP"])[0]) if "TSMP" in props else None
                stmp = int(_numbers(props["STMP"])[0]) if "STMP" in props else None
                extra = {}
                if "TMPC" in props:
                    extra["temperature_c"] = float(_numbers(props["TMPC"])[0])
                out.append(Stream(device=device, key=e.key, name=props["STNM"].text() if "STNM" in props else "",
                                  samples=values / scale, scale=scale, units=units,
                                  orin=props["ORIN"].text() if "ORIN" in props else None,
                                  tsmp=tsmp, stmp_us=stmp, extra=extra))
    return out


def dump(entries: list[Entry], depth: int = 0) -> str:
    """A readable outline of a payload (for debugging and ``hmbench`` issue reports)."""
    lines = []
    for e in entries:
        desc = f"{'  ' * depth}{e.key} {e.type!r} {e.struct_size}x{e.repeat}"
        if e.type == "c":
            desc += f" {e.text()!r}"
        lines.append(desc)
        if e.nested:
            lines.append(dump(e.children, depth + 1))
    return "\n".join(line for line in lines if line)
