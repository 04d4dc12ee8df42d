"""The ``neon`` dataset: Pupil Labs Neon recordings, truth from the IMU's gyro in scene-camera axes.

``--datasets neon:PATH[?OPTIONS]``: a Neon native recording folder (``info.json``, the scene
video and its ``.time``, ``extimu`` files, ``calibration.bin``), or a folder of them (and
below). OPTIONS as for ``recording`` (``train=``, ``test=``, ``train_fraction=``,
``intrinsics=``, ``hfov=``). Pair ids are ``NAME:FFFFFF-FFFFFF`` with scene frame indices,
``NAME`` the folder's path below PATH (``NAME/psN`` when a recording has several parts with
video). ``hmbench predict FOLDER`` opens such a folder as this dataset. Reading needs
pupil-labs-neon-recording (``pip install 'hmbench[neon]'``); see docs/neon.md.
"""

from __future__ import annotations

from pathlib import Path

from hmbench.errors import HmbenchError
from hmbench_datasets.neon.files import INFO, is_neon_folder
from hmbench_datasets.neon.library import neon
from hmbench_datasets.neon.recording import load_neon
from hmbench_datasets.recording.dataset import RecordingDataset
from hmbench_datasets.recording.recording import Recording


class NeonDataset(RecordingDataset):
    """Neon recordings: undistorted scene frames, truth from the gyro."""

    name = "neon"
    version = "1"

    @classmethod
    def opens(cls, path: Path) -> int:
        """2 for a Neon recording folder (``Dataset.opens``)."""
        return 2 if is_neon_folder(path) else 0

    def _discover(self, root: Path) -> list[Recording]:
        neon()  # one line saying what to install, before anything else is checked
        if not root.exists():
            raise HmbenchError(f"neon: {root} does not exist", hint="give a Neon recording folder or a folder of them")
        if root.is_file():
            raise HmbenchError(f"neon: {root} is a file", hint="give the Neon recording's folder (with info.json)")
        if (root / INFO).is_file():
            return load_neon(root, root.name)
        folders = sorted(p.parent for p in root.rglob(INFO) if is_neon_folder(p.parent))
        if not folders:
            raise HmbenchError(f"neon: no Neon recording folder (info.json with a scene video or IMU) in {root}",
                               hint="give a Neon native recording folder, or a folder of them")
        return [rec for f in folders for rec in load_neon(f, f.relative_to(root).as_posix())]
