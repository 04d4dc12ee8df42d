"""The train split, reduced to what training reads every epoch, in memory-mapped files.

``fit`` sees the train split once, as a stream. ``collect`` keeps a bounded, speed-balanced
sample of it: per 5° per Δt bin a seeded reservoir of at most ``pool_per_bin`` train pairs
(and ``val_per_bin`` validation pairs), so the store's size does not grow with the
dataset and flow is computed once per kept pair, not once per epoch. Raw network inputs
(``inputs.raw_parts``: flow float16, frames uint8) go into ``np.memmap`` files.

Which pairs are kept depends only on the seed, the profile's sampling settings and the
stream's ground truth, so every estimator trained on the same train split keeps the same
pairs. When the runner names the train split (``train_key``), the store is therefore
written once, with all parts, under ``<cache>/cnn-data/<key>/`` and shared: the other
estimators, and a training resumed after an interruption, read it instead of streaming
and computing flow again.

With the estimators' ``input_camera=canonical`` option the raw inputs are made from frames
resampled to the canonical camera (``inputs.raw_parts``); such a store is keyed apart from
the native one (``store_key``), so the two never mix.

The validation part is every tenth block of ``val_block_pairs`` consecutive pairs of the
stream: neighbouring pairs of a video are near-duplicates, so a random split would leak.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import struct
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hmbench import cache
from hmbench.errors import HmbenchError
from hmbench.pair import Pair
from hmbench_estimators.cnn import canonical, inputs
from hmbench_estimators.cnn.profiles import Profile
from hmbench_estimators.cnn.sampling import speed_bins

FORMAT = "hmbench-cnn-store/2"
ALL_PARTS = ("flow", "first", "second")
_FLUSH_PAIRS = 64
_VAL_EVERY_BLOCKS = 10
_META = "meta.json"


class PairStore:
    """Raw inputs of kept pairs, their speeds and split, backed by files in ``directory``.

    Attributes:
        parts: part name -> (n, C, S, S) memmap (see ``inputs.raw_parts``).
        deg_per_dt: (n,) float64 ground truth, degrees per Δt.
        is_val: (n,) bool, True for the validation part.
        info: what was seen of the stream: ``seen`` pairs, ``max_deg_per_dt`` and
            ``p999_deg_per_dt`` (its fastest pair and 99.9th percentile, degrees per Δt),
            ``bin_counts`` (bin -> pairs), ``stream_digest`` (ids, dt and truth, in order).
        n: pairs kept.
    """

    def __init__(self, directory: Path, part_names: Sequence[str], size_px: int, writable: bool = False,
                 camera: str = canonical.NATIVE) -> None:
        self.directory = directory
        self.camera = camera
        self.part_names = tuple(part_names)
        self.size_px = size_px
        self.writable = writable
        self.n = 0
        self.capacity = 0
        self.parts: dict[str, np.memmap] = {}
        self.deg_per_dt = np.zeros(0)
        self.is_val = np.zeros(0, dtype=bool)
        self.info: dict[str, Any] = {}
        self._temporary = False

    # -- writing ---------------------------------------------------------------------------

    def _shape(self, part: str, rows: int) -> tuple[int, ...]:
        return (rows, inputs.PART_CHANNELS[part], self.size_px, self.size_px)

    def _resize(self, capacity: int) -> None:
        for part in self.part_names:
            if part in self.parts:
                self.parts[part].flush()
                del self.parts[part]
            dtype = np.dtype(inputs.PART_DTYPES[part])
            path = self.directory / f"{part}.raw"
            with open(path, "ab") as f:
                f.truncate(int(np.prod(self._shape(part, capacity))) * dtype.itemsize)
            if capacity:
                self.parts[part] = np.memmap(path, dtype=dtype, mode="r+", shape=self._shape(part, capacity))
        keep = min(capacity, self.capacity)
        self.deg_per_dt = np.concatenate([self.deg_per_dt[:keep], np.zeros(capacity - keep)])
        self.is_val = np.concatenate([self.is_val[:keep], np.zeros(capacity - keep, dtype=bool)])
        self.capacity = capacity

    def new_slot(self) -> int:
        """Index of a fresh slot (the store grows as needed)."""
        if self.n == self.capacity:
            self._resize(max(256, self.capacity * 2))
        self.n += 1
        return self.n - 1

    def write(self, slots: list[int], raw: dict[str, np.ndarray]) -> None:
        """Put raw parts ((B, C, S, S) each) into ``slots`` (B of them)."""
        for part in self.part_names:
            self.parts[part][slots] = raw[part]

    def finish(self) -> None:
        """Trim the files to ``n`` pairs and write the metadata; the store becomes read-only."""
        self._resize(self.n)
        np.save(self.directory / "deg_per_dt.npy", self.deg_per_dt)
        np.save(self.directory / "is_val.npy", self.is_val)
        meta = {"format": FORMAT, "n": self.n, "parts": list(self.part_names), "size_px": self.size_px, **self.info}
        if self.camera != canonical.NATIVE:
            meta["camera"], meta["canonical_fov_deg"] = self.camera, canonical.CANONICAL_FOV_DEG
        (self.directory / _META).write_text(json.dumps(meta, sort_keys=True))
        self.parts.clear()
        self.writable = False
        self._open_parts()

    # -- reading ---------------------------------------------------------------------------

    @classmethod
    def open(cls, directory: Path) -> PairStore:
        """Open a finished store read-only.

        Raises:
            ValueError: not a finished store of this format.
        """
        meta = json.loads((directory / _META).read_text())
        if meta.get("format") != FORMAT:
            raise ValueError(f"{directory} is not a {FORMAT} store")
        store = cls(directory, meta["parts"], int(meta["size_px"]), camera=meta.get("camera", canonical.NATIVE))
        store.n = store.capacity = int(meta["n"])
        store.deg_per_dt = np.load(directory / "deg_per_dt.npy")
        store.is_val = np.load(directory / "is_val.npy")
        store.info = {k: meta[k] for k in ("seen", "max_deg_per_dt", "p999_deg_per_dt", "bin_counts",
                                            "stream_digest")}
        if store.deg_per_dt.shape != (store.n,) or store.is_val.shape != (store.n,):
            raise ValueError(f"{directory} has inconsistent arrays")
        store._open_parts()
        return store

    def _open_parts(self) -> None:
        for part in self.part_names:
            dtype = np.dtype(inputs.PART_DTYPES[part])
            self.parts[part] = np.memmap(self.directory / f"{part}.raw", dtype=dtype, mode="r",
                                         shape=self._shape(part, self.n))

    def raw(self, indices: np.ndarray, part_names: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """Raw parts of the pairs at ``indices`` (default: every part), read in sorted order."""
        indices = np.asarray(indices)
        order = np.argsort(indices, kind="stable")
        back = np.empty_like(order)
        back[order] = np.arange(order.size)
        names = self.part_names if part_names is None else part_names
        return {part: np.asarray(self.parts[part][indices[order]])[back] for part in names}

    def digest(self) -> str:
        """Hash of the stored contents (inputs, speeds, split) and of the stream they came from."""
        h = hashlib.blake2b(str(self.info.get("stream_digest")).encode(), digest_size=16)
        for part in self.part_names:
            h.update(np.ascontiguousarray(self.parts[part][: self.n]).tobytes())
        h.update(self.deg_per_dt[: self.n].tobytes())
        h.update(self.is_val[: self.n].tobytes())
        return h.hexdigest()

    def close(self) -> None:
        """Release the files (and delete them if the store was temporary)."""
        self.parts.clear()
        if self._temporary:
            shutil.rmtree(self.directory, ignore_errors=True)

    def __enter__(self) -> PairStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def store_key(train_key: str, profile: Profile, seed: int, camera: str = canonical.NATIVE) -> str:
    """Cache key of the shared store for a named train split, the sampling settings and the
    camera mode (``native`` keys as before the option existed)."""
    fields: dict[str, Any] = {"format": FORMAT, "train": train_key, "seed": seed, "input_px": profile.input_px,
                              "pool_per_bin": profile.pool_per_bin, "val_per_bin": profile.val_per_bin,
                              "val_block_pairs": profile.val_block_pairs, "bin_deg": profile.bin_deg,
                              "flow_method": inputs.FLOW_METHOD}
    if canonical.check_camera_mode(camera) != canonical.NATIVE:
        fields["camera"] = canonical.key_fields(camera)
    return cache.cache_key(fields)


def shared_store(pairs: Iterable[Pair], train_key: str, profile: Profile, seed: int,
                 flow_workers: int | None = None, camera: str = canonical.NATIVE) -> PairStore:
    """The shared store for ``train_key`` and ``camera``: read from the cache, or collected from
    ``pairs`` first.

    ``pairs`` is not touched when the store is in the cache already.
    """
    final = cache.cache_dir() / "cnn-data" / store_key(train_key, profile, seed, camera)
    if final.is_dir():
        try:
            return PairStore.open(final)
        except (OSError, ValueError, KeyError, json.JSONDecodeError):  # damaged entry: rebuild it
            shutil.rmtree(final, ignore_errors=True)

    def write(directory: Path) -> None:
        collect(pairs, ALL_PARTS, profile, seed, directory, flow_workers, camera).close()

    cache.write_dir_atomically(final, write)
    return PairStore.open(final)


def temporary_store(pairs: Iterable[Pair], part_names: Sequence[str], profile: Profile, seed: int,
                    flow_workers: int | None = None, camera: str = canonical.NATIVE) -> PairStore:
    """A store of ``pairs`` in a temporary folder under the cache, deleted on ``close``."""
    work = cache.cache_dir() / "cnn-work"
    work.mkdir(parents=True, exist_ok=True)
    directory = Path(tempfile.mkdtemp(prefix="store-", dir=work))
    try:
        store = collect(pairs, part_names, profile, seed, directory, flow_workers, camera)
    except BaseException:
        shutil.rmtree(directory, ignore_errors=True)
        raise
    store._temporary = True
    return store


def _truth_deg_per_dt(pair: Pair) -> float:
    if pair.truth is None or not math.isfinite(pair.truth) or not (pair.dt > 0):
        raise HmbenchError(f"train pair {pair.pair_id or '?'} has no finite ground truth (truth={pair.truth}, "
                           f"dt={pair.dt})", hint="learned estimators train on pairs with known head speed")
    return float(pair.truth) * float(pair.dt)


def collect(pairs: Iterable[Pair], part_names: Sequence[str], profile: Profile, seed: int, directory: Path,
            flow_workers: int | None = None, camera: str = canonical.NATIVE) -> PairStore:
    """Stream ``pairs`` once into a finished store in the empty folder ``directory``.

    ``camera``: ``native`` or ``canonical`` (``inputs.raw_parts``).

    Raises:
        HmbenchError: a pair without finite truth, or an empty stream; with
            ``camera="canonical"``, a kept pair without a camera.
    """
    store = PairStore(directory, part_names, profile.input_px, writable=True, camera=camera)
    layout = inputs.Layout("store", tuple(part_names))
    rng = np.random.default_rng(seed)
    stream_hash = hashlib.blake2b(digest_size=16)
    seen_per: dict[tuple[bool, int], int] = {}
    slots_per: dict[tuple[bool, int], list[int]] = {}
    bin_counts: dict[int, int] = {}
    pending: dict[int, Pair] = {}
    all_deg: list[float] = []
    for i, pair in enumerate(pairs):
        deg = _truth_deg_per_dt(pair)
        stream_hash.update(f"{pair.pair_id}\0".encode() + struct.pack("<dd", pair.dt, deg))
        all_deg.append(deg)
        b = int(speed_bins(np.array([deg]), profile.bin_deg)[0])
        bin_counts[b] = bin_counts.get(b, 0) + 1
        is_val = (i // profile.val_block_pairs) % _VAL_EVERY_BLOCKS == _VAL_EVERY_BLOCKS - 1
        cap = profile.val_per_bin if is_val else profile.pool_per_bin
        key = (is_val, b)
        seen = seen_per[key] = seen_per.get(key, 0) + 1
        slots = slots_per.setdefault(key, [])
        if cap is None or len(slots) < cap:
            slot = store.new_slot()
            slots.append(slot)
        else:  # reservoir sampling: keep this pair with probability cap / seen
            j = int(rng.integers(seen))
            if j >= cap:
                continue
            slot = slots[j]
        store.deg_per_dt[slot] = deg
        store.is_val[slot] = is_val
        pending[slot] = pair
        if len(pending) >= _FLUSH_PAIRS:
            _flush(store, pending, layout, flow_workers)
    _flush(store, pending, layout, flow_workers)
    if not all_deg:
        raise HmbenchError("cannot train on an empty train split",
                           hint="check that the dataset's train split has pairs (and --limit is not 0)")
    store.info = {"seen": len(all_deg), "max_deg_per_dt": max(all_deg),
                  "p999_deg_per_dt": float(np.quantile(all_deg, 0.999)), "stream_digest": stream_hash.hexdigest(),
                  "bin_counts": {str(k): v for k, v in sorted(bin_counts.items())}}
    store.finish()
    return store


def _flush(store: PairStore, pending: dict[int, Pair], layout: inputs.Layout, flow_workers: int | None) -> None:
    by_shape: dict[tuple[int, ...], list[int]] = {}
    for slot, pair in pending.items():
        by_shape.setdefault(pair.first.shape, []).append(slot)
    for slots in by_shape.values():
        raw = inputs.raw_parts([pending[s] for s in slots], layout, store.size_px, workers=flow_workers,
                               camera=store.camera)
        store.write(slots, raw)
    pending.clear()
