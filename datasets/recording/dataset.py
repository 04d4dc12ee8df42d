"""The ``recording`` dataset: one or more real recordings, with train and test splits.

``--datasets recording:PATH[?OPTIONS]`` where PATH is a recording directory (holding
``recording.json``) or a directory of such directories. OPTIONS (``&``-separated):

- ``train=PATTERN``, ``test=PATTERN``: recordings whose name (their folder below PATH)
  matches the glob pattern go to that split; join several patterns with ``+``. With only
  ``train=`` given the other recordings are test, with only ``test=`` they are train; this
  overrides the manifests' ``"split"``.
- ``train_fraction=F``: split every recording in time instead: the first ``F`` of its
  duration is train, the rest test (pairs across the boundary are dropped and counted).

- ``intrinsics=FILE`` (a camera.json) or ``hfov=DEG``: these intrinsics for every recording,
  over the manifests' (``hmbench predict --camera``/``--hfov``).

Without options a recording's split is its manifest's ``"split"``, else test. Trainable
estimators need a train split; without one, ``pairs("train")`` raises an error that says
how to get one, and the runner records the job as failed with that message.

For ``hmbench predict`` a recording directory (or its recording.json) opens as this
dataset; its ``PREDICT_SPLIT`` holds every pair of every recording, with truth where the
sensor covers it.
"""

from __future__ import annotations

import fnmatch
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from hmbench.clip import Clip
from hmbench.dataset import PREDICT_SPLIT, Dataset
from hmbench.errors import HmbenchError
from hmbench.pair import Camera, Pair
from hmbench.protocol import Protocol
from hmbench_datasets.recording.frames import ImageFrames
from hmbench_datasets.recording.intrinsics import camera_at_frames, named_camera
from hmbench_datasets.recording.manifest import MANIFEST
from hmbench_datasets.recording.problems import note
from hmbench_datasets.recording.recording import PairPlan, Recording, load_recording, plan_pairs

SPLITS = ("train", "test")


def parse_arg(arg: str | None, name: str, options: tuple[str, ...]) -> tuple[Path, dict[str, str]]:
    """``"PATH?k=v&k2=v2"`` -> (PATH, {k: v}); unknown options raise with the valid ones."""
    if not arg:
        raise HmbenchError(f"{name} needs a path: --datasets {name}:PATH",
                           hint=f"e.g. --datasets {name}:data/my-recording")
    path_text, _, query = arg.partition("?")
    opts: dict[str, str] = {}
    for item in filter(None, query.split("&")):
        key, sep, value = item.partition("=")
        if key not in options or not sep:
            raise HmbenchError(f"{name}: unknown option {item!r} in {arg!r}",
                               hint=f"options are {', '.join(k + '=...' for k in options)}, joined by '&'")
        opts[key] = value
    return Path(path_text).expanduser(), opts


class RecordingDataset(Dataset):
    """Real recordings (video or frames, with gyro or orientation) described by recording.json."""

    name = "recording"
    version = "1"
    options: tuple[str, ...] = ("train", "test", "train_fraction", "intrinsics", "hfov")

    @classmethod
    def opens(cls, path: Path) -> int:
        """2 for a recording directory or its recording.json (``Dataset.opens``)."""
        return 2 if (path.is_file() and path.name == MANIFEST) or (path / MANIFEST).is_file() else 0

    def __init__(self, arg: str | None = None) -> None:
        super().__init__(arg)
        self.root, self.opts = parse_arg(arg, self.name, self.options)
        self.train_fraction = self._fraction(self.opts.get("train_fraction"))
        self.recordings: list[Recording] = self._discover(self.root)
        for rec in self.recordings:  # the user's camera wins over the source's own
            camera, provenance = named_camera(self.opts, rec.frames.size, self.name)
            if camera is not None:
                rec.camera = camera
                rec.info.update(provenance)
            if rec.camera is not None:  # at the frames' size, or refused (intrinsics.camera_at_frames)
                source = rec.info.get("camera_from") or rec.info.get("manifest") or rec.name
                rec.camera, rescaled = camera_at_frames(rec.camera, rec.frames.size, str(source))
                rec.info.update(rescaled)
        self._assign_splits()
        self.skipped: dict[str, dict[str, int]] = {}
        self._warned: set[tuple[str, Protocol]] = set()
        have_camera = all(r.camera is not None for r in self.recordings)
        # hmbench.dataset.Dataset declares splits and provides ClassVar, but what a recording
        # holds (its camera, its split names) decides them per instance: the ignores go when
        # the base declares them as instance attributes with class defaults.
        self.provides = frozenset(  # type: ignore[misc]
            {"angular_velocity", "clip"} | ({"camera"} if have_camera else set()))
        self.splits = tuple(s for s in SPLITS if self._in_split(s))  # type: ignore[misc]
        # A shard of image frames reads only its own files; a video is grabbed from its start.
        self.seekable = all(isinstance(r.frames, ImageFrames) for r in self.recordings)

    def check(self, protocol: Protocol) -> None:
        """Every recording's first frame decoded at the protocol's size (``Dataset.check``); the
        manifests, the sensor tracks and the containers' frame indices were read when constructed."""
        for rec in self.recordings:
            rec.frames.first_frame(protocol.width, protocol.height)

    # -- finding recordings -------------------------------------------------------------

    def _discover(self, root: Path) -> list[Recording]:
        if root.is_file() and root.name == MANIFEST:
            return [load_recording(root)]
        if not root.exists():
            raise HmbenchError(f"{self.name}: {root} does not exist",
                               hint="give a recording directory (with recording.json)")
        if root.is_file():
            raise HmbenchError(f"{self.name}: {root} is a file, not a recording directory",
                               hint="a recording is a directory with recording.json; for a GoPro MP4 use gopro:FILE")
        if (root / MANIFEST).is_file():
            return [load_recording(root / MANIFEST)]
        manifests = sorted(root.rglob(MANIFEST))
        if not manifests:
            raise HmbenchError(f"{self.name}: no {MANIFEST} in {root} or its subfolders",
                               hint="see the README's 'Recording format' section for a complete example")
        return [load_recording(m, name=m.parent.relative_to(root).as_posix()) for m in manifests]

    def _fraction(self, text: str | None) -> float | None:
        if text is None:
            return None
        try:
            value = float(text)
        except ValueError:
            value = -1.0
        if not 0.0 < value < 1.0:
            raise HmbenchError(f"{self.name}: train_fraction={text!r} must be a number between 0 and 1",
                               hint="e.g. ?train_fraction=0.3: the first 30% of every recording trains")
        return value

    def _assign_splits(self) -> None:
        patterns = {s: [p for p in self.opts.get(s, "").split("+") if p] for s in SPLITS}
        for rec in self.recordings:
            chosen = [s for s in SPLITS if any(fnmatch.fnmatchcase(rec.name, p) for p in patterns[s])]
            if len(chosen) == 2:
                raise HmbenchError(f"{self.name}: recording {rec.name!r} matches both train= and test=",
                                   hint="make the patterns disjoint")
            if chosen:
                rec.split = chosen[0]
            elif patterns["train"] and not patterns["test"]:
                rec.split = "test"
            elif patterns["test"] and not patterns["train"]:
                rec.split = "train"
            elif rec.split is None:
                rec.split = "test"
        for s in SPLITS:
            for p in patterns[s]:
                if not any(fnmatch.fnmatchcase(r.name, p) for r in self.recordings):
                    note(f"{self.name}: {s}={p} matches no recording (names: "
                         f"{', '.join(r.name for r in self.recordings)})")

    def _in_split(self, split: str) -> list[Recording]:
        if self.train_fraction is not None or split == PREDICT_SPLIT:
            return list(self.recordings)
        return [r for r in self.recordings if r.split == split]

    # -- pairs -------------------------------------------------------------------------

    def _plan(self, rec: Recording, split: str, protocol: Protocol) -> PairPlan:
        plan = plan_pairs(rec, protocol.frame_step, protocol.pair_stride, every=split == PREDICT_SPLIT)
        if self.train_fraction is None or split == PREDICT_SPLIT:
            return plan
        t = rec.frames.times_s
        boundary = t[0] + self.train_fraction * (t[-1] - t[0])
        train = plan.t1_s <= boundary
        test = plan.t0_s >= boundary
        out = plan.select(train if split == "train" else test)
        out.skipped["split_boundary"] = int(np.sum(~train & ~test))
        return out

    def _plans(self, split: str, protocol: Protocol) -> list[tuple[Recording, PairPlan]]:
        if split not in (*SPLITS, PREDICT_SPLIT):
            raise HmbenchError(f"{self.label} has no split {split!r}", hint="splits are train and test")
        plans = [(rec, self._plan(rec, split, protocol)) for rec in self._in_split(split)]
        total: dict[str, int] = {}
        for _, p in plans:
            for k, v in p.skipped.items():
                total[k] = total.get(k, 0) + v
        self.skipped[split] = total
        return plans

    def count(self, split: str, protocol: Protocol, limit: int | None = None) -> int | None:
        if split not in (*SPLITS, PREDICT_SPLIT):
            return None
        n = sum(p.n for _, p in self._plans(split, protocol))
        return n if limit is None else min(n, limit)

    def pairs(self, split: str, protocol: Protocol, limit: int | None = None,
              with_clip: bool = False) -> Iterator[Pair]:
        """Stream the pairs of ``split``; raises at once when the split has no recordings.

        ``with_clip``: every pair also carries its ``clip`` (``hmbench.clip.Clip``), frames
        ``frame0 .. frame1`` decoded once each and shared by the clips that show them.
        """
        return self._stream(self._checked_plans(split, protocol), split, protocol, limit, with_clip)

    # The base takes ``**options`` (whatever its ``pairs`` takes); this one names its only option,
    # so an unknown one is still a TypeError. The ignore goes when the base names ``with_clip``.
    def pairs_range(self, split: str, protocol: Protocol, start: int, stop: int,  # type: ignore[override]
                    with_clip: bool = False) -> Iterator[Pair]:
        """Pairs ``start`` to ``stop - 1`` of the split's planned pairs, reading only their frames.

        A shard knows its pairs' frame indices before decoding anything. Frames stored as
        images are read by name; a video is still grabbed (without converting pictures)
        from its first frame to the shard's last, since OpenCV's seeking is not
        frame-accurate for every codec. Pairs of a truncated video's missing end are
        skipped, as in ``pairs``.
        """
        picked: list[tuple[Recording, PairPlan]] = []
        offset = 0  # index of the recording's first planned pair in the split
        for rec, plan in self._checked_plans(split, protocol):
            index = offset + np.arange(plan.n)
            offset += plan.n
            keep = (index >= start) & (index < stop)
            if keep.any():
                picked.append((rec, plan.select(keep)))
        return self._stream(picked, split, protocol, None, with_clip)

    def _checked_plans(self, split: str, protocol: Protocol) -> list[tuple[Recording, PairPlan]]:
        """The split's pair plans; raises when it has no recordings, notes skipped pairs once."""
        if split in SPLITS and not self._in_split(split):
            other = [s for s in SPLITS if s != split]
            raise HmbenchError(
                f"{self.label} has no {split} recordings" + (" (every recording is test)" if split == "train" else ""),
                hint=("trainable estimators need a train split: set \"split\": \"train\" in some recording.json, "
                      "or add ?train=PATTERN (recording names) or ?train_fraction=0.3 to the dataset argument")
                if split == "train" else f"all recordings are {other[0]}; add ?test=PATTERN")
        plans = self._plans(split, protocol)
        warned = {k: v for k, v in self.skipped[split].items() if v}
        if warned and (split, protocol) not in self._warned:
            self._warned.add((split, protocol))
            note(f"{self.label} ({split}): pairs skipped: "
                 + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in warned.items()))
        return plans

    def _stream(self, plans: list[tuple[Recording, PairPlan]], split: str, protocol: Protocol,
                limit: int | None, with_clip: bool = False) -> Iterator[Pair]:
        emitted = 0
        w, h = protocol.width, protocol.height
        for rec, plan in plans:
            if limit is not None and emitted >= limit:
                return
            n = plan.n if limit is None else min(plan.n, limit - emitted)
            if n == 0:
                continue
            camera = rec.camera.scaled(w, h) if rec.camera is not None else None
            needed = np.union1d(plan.i0[:n], plan.i1[:n])
            if with_clip:  # every frame between, too (i1 = i0 + step)
                needed = np.unique(plan.i0[:n, None] + np.arange(protocol.frame_step + 1)[None, :])
            buffer: dict[int, np.ndarray] = {}
            k = 0  # next pair to emit; pairs are ordered by i1 (i1 = i0 + step)
            for idx, rgb in rec.frames.iter_frames(needed, w, h):
                buffer[idx] = rgb
                while k < n and plan.i1[k] <= idx:
                    if plan.i1[k] == idx and plan.i0[k] in buffer:
                        pair = self._pair(rec, plan, k, buffer[int(plan.i0[k])], rgb, camera)
                        span = range(int(plan.i0[k]), idx + 1)
                        if with_clip and all(j in buffer for j in span):
                            pair.clip = Clip(rec.name, span, [buffer[j] for j in span])
                        yield pair
                        emitted += 1
                    k += 1
                low = int(plan.i0[k]) if k < n else idx + 1
                for old in [j for j in buffer if j < low]:
                    del buffer[old]
            if k < n:  # the video ended early
                self.skipped[split]["truncated"] = self.skipped[split].get("truncated", 0) + (n - k)

    def _pair(self, rec: Recording, plan: PairPlan, k: int, first: np.ndarray, second: np.ndarray,
              camera: Camera | None) -> Pair:
        i0, i1 = int(plan.i0[k]), int(plan.i1[k])
        t0, t1 = float(plan.t0_s[k]), float(plan.t1_s[k])
        known = bool(np.isfinite(plan.truth_deg_s[k]))  # False only in PREDICT_SPLIT
        return Pair(first=first, second=second, dt=t1 - t0, camera=camera,
                    truth=float(plan.truth_deg_s[k]) if known else None,
                    angular_velocity=plan.omega_rad_s[k].copy() if known else None,
                    meta={"sequence": rec.name, "frame0": i0, "frame1": i1, "t0_s": t0, "t1_s": t1,
                          "truth_source": rec.track.source if rec.track is not None else None},
                    pair_id=f"{rec.name}:{i0:06d}-{i1:06d}")

    # -- description ---------------------------------------------------------------------

    def config(self) -> dict[str, Any]:
        """Arg, options and every recording's files, sizes, truth source and coverage.

        Pair-level skip counts depend on the protocol and appear in ``skipped`` once
        ``count`` or ``pairs`` has run.
        """
        return {"arg": self.arg, "root": str(self.root.resolve()), "options": dict(sorted(self.opts.items())),
                "recordings": [r.describe() for r in self.recordings]}
