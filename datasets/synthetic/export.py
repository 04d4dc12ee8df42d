"""Write synthetic sequences in the recording format that the ``recording`` adapter reads.

One recording per sequence: ``frames/`` (PNG) with ``frames.csv`` (``t_s,file``, file
names relative to ``frames/``), ``orientation.csv`` (``t_s,qw,qx,qy,qz``, camera-to-world,
one row per frame), ``camera.json`` (``width,height,fx,fy,cx,cy``), the ``recording.json``
manifest, and the synthetic extras ``flow/`` (one ``.npy`` per pair, (H, W, 2) float32
pixels, named after the pair id with ``/`` replaced by ``_``) and ``truth.csv``
(``pair_id,t0_s,t1_s,truth_deg_s``).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np

from hmbench import geometry
from hmbench.cache import write_dir_atomically
from hmbench.errors import HmbenchError
from hmbench.pair import Pair
from hmbench.protocol import Protocol
from hmbench_datasets.synthetic.dataset import SyntheticDataset
from hmbench_datasets.synthetic.sequence import SyntheticSequence


def export_recording(dataset: SyntheticDataset, split: str, out_dir: str | Path, protocol: Protocol,
                     limit: int | None = None) -> Path:
    """Export the first ``limit`` pairs of ``split`` (all when None) as recordings.

    Frames are written at the protocol's resolution, every frame from 0 to the last one a
    pair uses. When the pairs come from one sequence, ``out_dir`` is that recording; when
    they span several (the train split has three), each sequence becomes a recording in
    ``out_dir/s0``, ``out_dir/s1``, ... (a folder of recordings). Everything is written to
    a hidden sibling folder first and renamed at the end (``cache.write_dir_atomically``),
    so a failed export leaves no complete-looking ``out_dir``.

    Returns:
        ``out_dir``.

    Raises:
        HmbenchError: ``out_dir`` exists and is not an empty folder, nothing to export, or
            a bad split or limit.
    """
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise HmbenchError(f"export folder {out} already exists and is not empty",
                           hint="choose a new --out folder or remove this one")
    n_pairs = dataset.count(split, protocol, limit)
    if n_pairs == 0:
        raise HmbenchError(f"nothing to export: split {split!r} has no pairs under this protocol and limit")
    touched = []
    left = n_pairs
    for seq in dataset.sequences(split):
        if left > 0:
            touched.append(seq.name)
        left -= dataset.count_in_sequence(seq, protocol)
    nested = len(touched) > 1
    sequences = {seq.name: seq for seq in dataset.sequences(split)}

    def write(staging: Path) -> None:
        writers: dict[str, _RecordingWriter] = {}
        try:
            for pair in dataset.pairs(split, protocol, limit=limit, with_flow=True):
                name = pair.meta["sequence"]
                if name not in writers:
                    folder = staging / name.split("/")[-1] if nested else staging
                    writers[name] = _RecordingWriter(folder, sequences[name], protocol, dataset.settings.fps)
                writers[name].add(pair)
            for writer in writers.values():
                writer.close()
        except BaseException:
            for writer in writers.values():
                writer.close_files()
            raise

    if out.exists():
        out.rmdir()  # empty (checked above); the export appears in its place in one rename
    write_dir_atomically(out, write)
    return out


def flow_file_name(pair_id: str) -> str:
    """Name of a pair's flow file in ``flow/``: ``test/s0/000123`` -> ``test_s0_000123.npy``."""
    return pair_id.replace("/", "_") + ".npy"


class _RecordingWriter:
    """Streams one sequence's frames, orientations, flows and truths into a recording folder."""

    def __init__(self, folder: Path, seq: SyntheticSequence, protocol: Protocol, fps: float) -> None:
        self.folder, self.seq, self.fps = folder, seq, fps
        self.renderer = seq.renderer(protocol.width, protocol.height)
        (folder / "frames").mkdir(parents=True, exist_ok=True)
        (folder / "flow").mkdir(exist_ok=True)
        self._files = [open(folder / name, "w", newline="") for name in ("frames.csv", "orientation.csv", "truth.csv")]
        self.frames_csv, self.orientation_csv, self.truth_csv = (csv.writer(fh) for fh in self._files)
        self.frames_csv.writerow(["t_s", "file"])
        self.orientation_csv.writerow(["t_s", "qw", "qx", "qy", "qz"])
        self.truth_csv.writerow(["pair_id", "t0_s", "t1_s", "truth_deg_s"])
        self.next_frame = 0

    def add(self, pair: Pair) -> None:
        f0, f1 = pair.meta["frame0"], pair.meta["frame1"]
        for frame in range(self.next_frame, f1 + 1):
            image = pair.first if frame == f0 else pair.second if frame == f1 else self.renderer.render(frame)[0]
            self._write_frame(frame, image)
        self.next_frame = max(self.next_frame, f1 + 1)
        np.save(self.folder / "flow" / flow_file_name(pair.pair_id), pair.truth_extra["flow"].astype(np.float32))
        self.truth_csv.writerow([pair.pair_id, f"{pair.meta['t0_s']:.9f}", f"{pair.meta['t1_s']:.9f}",
                                 f"{pair.truth:.9f}"])

    def _write_frame(self, frame: int, image: np.ndarray) -> None:
        name = f"{frame:06d}.png"
        path = self.folder / "frames" / name
        if not cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
            raise OSError(f"could not write {path}")
        t_s = f"{frame / self.fps:.9f}"
        self.frames_csv.writerow([t_s, name])
        q = geometry.matrix_to_quat(self.seq.motion.orientations[frame])
        self.orientation_csv.writerow([t_s] + [f"{v:.12f}" for v in q])

    def close_files(self) -> None:
        for fh in self._files:
            fh.close()

    def close(self) -> None:
        self.close_files()
        cam = self.renderer.camera
        camera = {"width": cam.width, "height": cam.height, "fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy}
        (self.folder / "camera.json").write_text(json.dumps(camera, indent=2) + "\n")
        manifest = {"frames": {"dir": "frames", "times": "frames.csv"}, "orientation": {"file": "orientation.csv"},
                    "camera": camera, "time_offset_s": 0.0}
        (self.folder / "recording.json").write_text(json.dumps(manifest, indent=2) + "\n")
