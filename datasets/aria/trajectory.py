"""MPS device trajectories: where one sits beside a VRS file, and reading it as an orientation track.

Machine Perception Services (MPS) write ``closed_loop_trajectory.csv``: the device's pose in
a world frame at 1 kHz. Aria Digital Twin ships its ground truth with the same columns as
``aria_trajectory.csv``. hmbench reads from it:

- ``tracking_timestamp_us``: the device clock, microseconds (the VRS capture clock);
- ``qx_world_device``, ``qy_world_device``, ``qz_world_device``, ``qw_world_device``: the
  device-to-world rotation ``R_world_device``;
- ``graph_uid`` when present: poses of different graphs live in different world frames, so
  no pair may span a change of graph (it counts as a gap).

Convention: the track's sensor frame is the Aria device frame; ``axes`` turn its relative
rotations into the camera's frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from hmbench_datasets.recording.problems import fail, lines, warn
from hmbench_datasets.recording.rotations import OrientationTrack, quat_normalize
from hmbench_datasets.recording.tables import in_time_order

TIME = "tracking_timestamp_us"
QUATERNION = ("qw_world_device", "qx_world_device", "qy_world_device", "qz_world_device")
GRAPH = "graph_uid"


def trajectory_candidates(vrs: Path) -> list[Path]:
    """Where an MPS trajectory for ``vrs`` may sit, most specific first.

    ``<name>.aria_trajectory.csv`` and ``<name>.closed_loop_trajectory.csv`` beside the file;
    then MPS's own layout ``mps/slam/closed_loop_trajectory.csv`` (Aria Everyday Activities,
    HOT3D), Ego-Exo4D's ``trajectory/closed_loop_trajectory.csv``, the bare names
    ``closed_loop_trajectory.csv`` and ``aria_trajectory.csv`` (Aria Digital Twin) in the
    file's folder, and ``../mps/slam/closed_loop_trajectory.csv`` (Nymeria keeps the VRS in
    ``data/`` beside ``mps/``). The shared names are skipped when the folder holds several
    VRS files, since they could belong to any of them.
    """
    folder = vrs.parent
    own = [folder / f"{vrs.stem}.aria_trajectory.csv", folder / f"{vrs.stem}.closed_loop_trajectory.csv"]
    shared = [folder / "mps" / "slam" / "closed_loop_trajectory.csv",
              folder / "trajectory" / "closed_loop_trajectory.csv",
              folder / "closed_loop_trajectory.csv", folder / "aria_trajectory.csv",
              folder.parent / "mps" / "slam" / "closed_loop_trajectory.csv"]
    return own + (shared if lone_vrs(vrs) else [])


def lone_vrs(vrs: Path) -> bool:
    """True when ``vrs`` is the only VRS file in its folder (so the shared trajectory names are its)."""
    return sum(1 for p in vrs.parent.glob("*.vrs") if p.is_file()) <= 1


def find_trajectory(vrs: Path) -> Path | None:
    """The first of ``trajectory_candidates(vrs)`` that exists, or None."""
    return next((p for p in trajectory_candidates(vrs) if p.is_file()), None)


@dataclass
class TrajectoryTrack(OrientationTrack):
    """An orientation track whose gaps include the changes of MPS graph.

    Attributes:
        breaks: (B,) int64 sample indices ``k`` where samples ``k`` and ``k + 1`` belong to
            different graphs (world frames).
    """

    breaks: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def gaps(self) -> np.ndarray:
        """(G, 2) float64 start and end times of the gaps: long steps and graph changes."""
        d = np.diff(self.t_s)
        idx = np.union1d(np.nonzero(d > self.max_gap_s)[0], self.breaks).astype(np.int64)
        return np.stack([self.t_s[idx], self.t_s[idx + 1]], axis=1) if idx.size else np.zeros((0, 2))


def read_trajectory(path: Path, axes: np.ndarray) -> TrajectoryTrack:
    """An MPS (or ADT) trajectory CSV as a track of device-to-world orientations on the device clock.

    Args:
        path: the CSV file.
        axes: (3, 3) ``v_camera = axes @ v_device``.

    Rows with missing values are dropped, rows out of time order sorted, repeated times
    kept once (each with a warning naming the lines).

    Raises:
        HmbenchError: unreadable file, missing columns, fewer than two poses, a zero quaternion.
    """
    wanted = (TIME, *QUATERNION)
    try:
        frame = pd.read_csv(path, usecols=lambda c: c.strip() in (*wanted, GRAPH), skipinitialspace=True,
                            dtype={GRAPH: str})
    except pd.errors.EmptyDataError:
        raise fail(path, "is empty", "use the closed_loop_trajectory.csv that MPS wrote, unchanged") from None
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as exc:
        raise fail(path, f"is not a trajectory CSV ({exc})",
                   "use the closed_loop_trajectory.csv that MPS wrote, unchanged") from None
    except OSError as exc:
        raise fail(path, f"cannot be read ({exc.strerror})", "check its permissions") from None
    frame.columns = [str(c).strip() for c in frame.columns]
    missing = [c for c in wanted if c not in frame.columns]
    if missing:
        raise fail(path, f"missing column(s) {', '.join(missing)}",
                   f"a closed_loop_trajectory.csv (or ADT aria_trajectory.csv) has {', '.join(wanted)}; "
                   "an open-loop or other MPS file is not a device trajectory", line=1)
    line = np.arange(len(frame), dtype=np.int64) + 2
    t_us = pd.to_numeric(frame[TIME], errors="coerce").to_numpy(dtype=np.float64)
    q = np.stack([pd.to_numeric(frame[c], errors="coerce").to_numpy(dtype=np.float64) for c in QUATERNION], axis=1)
    graph = frame[GRAPH].fillna("").to_numpy(dtype=str) if GRAPH in frame.columns else np.full(len(frame), "")
    bad = ~np.isfinite(t_us) | ~np.all(np.isfinite(q), axis=1)
    if bad.any():
        warn(path, f"{int(bad.sum())} row(s) with missing or non-numeric values dropped ({lines(line[bad])})",
             "re-export the trajectory if this is unexpected")
        t_us, q, graph, line = t_us[~bad], q[~bad], graph[~bad], line[~bad]
    rows = in_time_order({TIME: t_us, "q": q, "graph": graph, "line": line}, TIME, path)
    t_us, q, graph, line = rows[TIME], rows["q"], rows["graph"], rows["line"]
    if t_us.size < 2:
        raise fail(path, f"has {t_us.size} usable pose(s); truth needs at least two",
                   "use the whole trajectory MPS wrote for this recording")
    norm = np.linalg.norm(q, axis=1)
    zero = norm < 1e-6
    if zero.any():
        raise fail(path, f"quaternion of zero length ({lines(line[zero])})",
                   "the file is damaged; re-export it from MPS", line=int(line[zero][0]))
    t_s = t_us * 1e-6
    steps = np.diff(t_s)
    max_gap_s = 5.0 * float(np.median(steps))
    breaks = np.nonzero(graph[1:] != graph[:-1])[0].astype(np.int64)
    return TrajectoryTrack(t_s, quat_normalize(q), max_gap_s, "trajectory", np.asarray(axes, dtype=np.float64),
                           breaks=breaks)
