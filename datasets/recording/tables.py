"""CSV readers for recordings: required columns, numeric checks, sorted unique times.

Each reader returns columns as numpy arrays plus ``line``, the 1-based line number of every
kept row in the file (the header is line 1), so later messages can point at the row.
Repairs (NaN rows dropped, rows sorted, duplicated times dropped) warn; anything that
cannot be repaired raises ``HmbenchError`` naming the file, the line and the fix.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from hmbench_datasets.recording.problems import fail, lines, warn

GYRO_COLUMNS = ("t_s", "wx_rad_s", "wy_rad_s", "wz_rad_s")
ORIENTATION_COLUMNS = ("t_s", "qw", "qx", "qy", "qz")
FRAMES_COLUMNS = ("t_s", "file")


def _open_csv(path: Path, named_by: str) -> pd.DataFrame:
    if not path.is_file():
        raise fail(path, "file not found" if not path.exists() else "is not a file",
                   f"create it, or correct {named_by}")
    try:
        frame = pd.read_csv(path, skipinitialspace=True, comment=None)
    except pd.errors.EmptyDataError:
        raise fail(path, "is empty", "write a header line and one row per sample") from None
    except pd.errors.ParserError as exc:
        raise fail(path, f"is not valid CSV ({exc})",
                   "every row needs the header's number of comma-separated fields") from None
    except UnicodeDecodeError:
        raise fail(path, "is not a text file", "export the data as UTF-8 CSV") from None
    except OSError as exc:
        raise fail(path, f"cannot be read ({exc.strerror})", "check its permissions") from None
    frame.columns = [str(c).strip() for c in frame.columns]
    return frame


def read_table(path: str | Path, columns: tuple[str, ...], *, named_by: str,
               text: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Read a CSV with (at least) ``columns``, the first being the time ``t_s``.

    Args:
        path: the CSV file.
        columns: required header names, time first; other columns are ignored.
        named_by: where the file was named (for the hint), e.g. ``'"gyro" in recording.json'``.
        text: columns kept as strings (e.g. ``file``); the others must be numbers.

    Returns:
        ``{column: (K,) array, "line": (K,) int64}`` sorted by time, times unique;
        numeric columns are float64.
    """
    path = Path(path)
    frame = _open_csv(path, named_by)
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        found = ",".join(frame.columns) or "(nothing)"
        raise fail(path, f"missing column(s) {', '.join(missing)}; the header reads {found}",
                   f"make the header read {','.join(columns)}", line=1)
    if frame.empty:
        raise fail(path, "has a header but no rows", "write one row per sample below the header")
    line = np.arange(len(frame), dtype=np.int64) + 2
    data: dict[str, np.ndarray] = {}
    bad = np.zeros(len(frame), dtype=bool)
    for c in columns:
        col = frame[c]
        if c in text:
            values = col.astype(str).str.strip().to_numpy()
            bad |= col.isna().to_numpy() | (values == "")
        else:
            values = pd.to_numeric(col, errors="coerce").to_numpy(dtype=np.float64)
            bad |= ~np.isfinite(values)
        data[c] = values
    if bad.all():
        raise fail(path, f"no row has valid values in {', '.join(columns)}",
                   "check the number format (a dot as the decimal mark)")
    if bad.any():
        warn(path, f"{int(bad.sum())} row(s) with missing, NaN or non-numeric values dropped ({lines(line[bad])})",
             "fill or delete those rows to silence this")
        data = {c: v[~bad] for c, v in data.items()}
        line = line[~bad]
    data["line"] = line
    return in_time_order(data, columns[0], path)


def in_time_order(data: dict[str, np.ndarray], time: str, path: Path) -> dict[str, np.ndarray]:
    """The rows of ``data`` (columns of equal length, with ``line``, their line numbers) sorted
    by the column ``time``, one row per time (the first kept); each fix is warned about."""
    t = data[time]
    back = np.nonzero(np.diff(t) < 0)[0]
    if back.size:
        warn(path, f"times are not increasing ({lines(data['line'][back + 1])} go backwards); rows sorted by {time}",
             "write the rows in time order")
        order = np.argsort(t, kind="stable")
        data = {c: v[order] for c, v in data.items()}
        t = data[time]
    dup = np.nonzero(np.diff(t) == 0)[0] + 1
    if dup.size:
        warn(path, f"{dup.size} duplicated time(s) ({lines(data['line'][dup])}); the first row of each time kept",
             "remove the repeated rows")
        keep = np.ones(t.size, dtype=bool)
        keep[dup] = False
        data = {c: v[keep] for c, v in data.items()}
    return data


def read_gyro(path: str | Path, named_by: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``gyro.csv`` -> t_s (K,), omega_rad_s (K, 3) in the sensor frame, line numbers (K,)."""
    d = read_table(path, GYRO_COLUMNS, named_by=named_by)
    return d["t_s"], np.stack([d["wx_rad_s"], d["wy_rad_s"], d["wz_rad_s"]], axis=1), d["line"]


def read_orientation(path: str | Path, named_by: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``orientation.csv`` -> t_s (K,), q (K, 4) ``(w, x, y, z)`` sensor-to-world unit, line numbers (K,).

    Raises:
        HmbenchError: a quaternion of (near) zero norm.
    """
    path = Path(path)
    d = read_table(path, ORIENTATION_COLUMNS, named_by=named_by)
    q = np.stack([d["qw"], d["qx"], d["qy"], d["qz"]], axis=1)
    norm = np.linalg.norm(q, axis=1)
    zero = norm < 1e-6
    if zero.any():
        raise fail(path, f"quaternion of zero length ({lines(d['line'][zero])})",
                   "write unit quaternions qw,qx,qy,qz (camera-to-world)", line=int(d["line"][zero][0]))
    return d["t_s"], q / norm[:, None], d["line"]


def read_frames(path: str | Path, named_by: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``frames.csv`` -> t_s (N,), file names (N,) as written, line numbers (N,)."""
    d = read_table(path, FRAMES_COLUMNS, named_by=named_by, text=("file",))
    return d["t_s"], d["file"], d["line"]
