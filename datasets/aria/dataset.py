"""The ``aria`` dataset: Project Aria VRS recordings, truth from MPS trajectories or the IMU's gyro.

``--datasets aria:PATH[?OPTIONS]``: one ``.vrs`` file, or every ``.vrs`` file in a folder (and
below). OPTIONS (``&``-separated), besides ``recording``'s ``train=``, ``test=`` and
``train_fraction=``:

- ``camera=rgb`` (the default, stream 214-1), ``camera=slam-left`` or ``camera=slam-right``:
  which camera's frames.
- ``truth=trajectory`` or ``truth=gyro``: where truth comes from. By default the MPS
  trajectory when one sits beside the file (see ``trajectory.trajectory_candidates``), else
  the right IMU's gyro.
- ``trajectory=FILE``: this trajectory CSV (for one ``.vrs`` file only).
- ``fov_deg=DEG``: the rectified pinhole's horizontal field of view (default 90).

Frames are rectified from the fisheye to an upright pinhole (``rectify``); intrinsics are
the pinhole's. Each recording's ``truth_source`` (``trajectory`` or ``gyro``) and files are in
the dataset's config, hence in run.json. Reading needs projectaria-tools
(``pip install 'hmbench[aria]'``); see docs/aria.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hmbench.errors import HmbenchError
from hmbench_datasets.aria.library import aria
from hmbench_datasets.aria.recording import check_truth, load_aria
from hmbench_datasets.aria.rectify import parse_fov_deg
from hmbench_datasets.aria.streams import camera_label
from hmbench_datasets.recording.dataset import RecordingDataset
from hmbench_datasets.recording.recording import Recording

SUFFIX = ".vrs"


class AriaDataset(RecordingDataset):
    """Project Aria VRS files: rectified camera frames, truth from the MPS trajectory or the gyro."""

    name = "aria"
    version = "1"
    options = ("train", "test", "train_fraction", "camera", "truth", "trajectory", "fov_deg")

    @classmethod
    def opens(cls, path: Path) -> int:
        """2 for a ``.vrs`` file or a folder holding one (for ``hmbench predict``)."""
        if path.is_file():
            return 2 if path.suffix == SUFFIX else 0
        return 2 if path.is_dir() and next(path.rglob(f"*{SUFFIX}"), None) is not None else 0

    def __init__(self, arg: str | None = None) -> None:
        super().__init__(arg)
        self.seekable = True  # VRS frames are read by index: a shard decodes only its own

    def _discover(self, root: Path) -> list[Recording]:
        aria()  # one line saying what to install, before anything else is checked
        # ``camera=`` names an Aria camera here, not a camera.json as for ``recording``: it
        # leaves the options that the base class reads as intrinsics (kept in ``config``).
        self.camera_choice = self.opts.pop("camera", None)
        label = camera_label(self.camera_choice)
        fov_deg = parse_fov_deg(self.opts.get("fov_deg"))
        truth = check_truth(self.opts.get("truth"))
        named = self.opts.get("trajectory")
        if not root.exists():
            raise HmbenchError(f"aria: {root} does not exist", hint="give a .vrs file or a folder of them")
        if root.is_file():
            if root.suffix != SUFFIX:
                raise HmbenchError(f"aria: {root} is not a .vrs file",
                                   hint="give a Project Aria recording (.vrs) or a folder of them")
            trajectory = Path(named).expanduser() if named else None
            return [load_aria(root, root.stem, label, truth, trajectory, fov_deg)]
        files = sorted(p for p in root.rglob(f"*{SUFFIX}") if p.is_file())
        if not files:
            raise HmbenchError(f"aria: no .vrs files in {root} or its subfolders",
                               hint="give a Project Aria recording (.vrs) or a folder of them")
        if named:
            raise HmbenchError(f"aria: trajectory={named} names one trajectory for {len(files)} VRS files in {root}",
                               hint="give one .vrs file with trajectory=, or put each trajectory beside its file "
                                    "(see docs/aria.md)")
        return [load_aria(p, p.relative_to(root).with_suffix("").as_posix(), label, truth, None, fov_deg)
                for p in files]

    def config(self) -> dict[str, Any]:
        """``recording``'s config with the camera choice, and each recording's truth source and files."""
        out = super().config()
        out["options"] = dict(sorted({**out["options"],
                                      **({"camera": self.camera_choice} if self.camera_choice else {})}.items()))
        out["camera"] = camera_label(self.camera_choice)
        out["truth_sources"] = sorted({r.track.source for r in self.recordings if r.track is not None})
        return out
