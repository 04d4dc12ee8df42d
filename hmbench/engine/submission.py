"""A predictions file made outside hmbench, read, checked and matched to a dataset's truth (for ``hmbench score``).

The file (see docs/score.md) has one row per pair: ``pair_id`` and ``speed_deg_s`` (deg/s;
empty or NaN: no answer), optionally ``estimator`` (several estimators in one file: one job
each), ``dataset`` (which ``--datasets`` label a row is for; needed with several), ``dt_s``
(checked against the protocol's Δt) and ``wx_rad_s, wy_rad_s, wz_rad_s`` (the angular
velocity, rad/s; ``hmbench predict``'s names). Other columns are ignored and named.

``read_submission`` checks the whole file before anything is scored or written: a bad file
is one ``HmbenchError`` naming the file, the column, the line and the fix. ``match`` lines
a job's rows up with the truth of the test split (``Dataset.pair_truths``, in the dataset's
order) into the ``Evaluation`` that ``hmbench run`` would have made: a pair without a row
counts as no answer, as NaN does; rows for other pairs are ignored; a pair given twice is an
error unless both rows say the same. ``IdReport`` says which, for stderr and run.json.

Convention: angular velocities in the first camera's frame, x right, y down, z forward.
"""

from __future__ import annotations

import difflib
import hashlib
import io
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hmbench.dataset import PairTruth
from hmbench.engine.evaluation import Evaluation, joined
from hmbench.errors import HmbenchError
from hmbench.results.store import PREDICT_DIRECTION_COLUMNS

ID_COLUMN = "pair_id"
SPEED_COLUMN = "speed_deg_s"
ESTIMATOR_COLUMN = "estimator"
DATASET_COLUMN = "dataset"
DT_COLUMN = "dt_s"
OMEGA_COLUMNS = PREDICT_DIRECTION_COLUMNS
#: ``hmbench predict``'s resolution columns: checked against ``--resolution`` when present.
SIZE_COLUMNS = ("width_px", "height_px")
KNOWN_COLUMNS = (ID_COLUMN, SPEED_COLUMN, ESTIMATOR_COLUMN, DATASET_COLUMN, DT_COLUMN, *OMEGA_COLUMNS, *SIZE_COLUMNS)
#: Cells read as "no answer" (any case), besides an empty one.
NAN_WORDS = frozenset({"nan", "na", "null", "none"})
#: How many pair ids a report lists.
SHOWN_IDS = 5
#: ``dt_s`` in the file may differ from the dataset's by this much (relative): a file's
#: rounding, not another frame step.
DT_TOLERANCE = 1e-6
#: A row whose speed and angular velocity disagree by more than this (relative) is warned about.
DIRECTION_TOLERANCE = 1e-3
_EXAMPLE = "the header pair_id,speed_deg_s, then rows like test/s0/000000,12.5"


@dataclass
class Submission:
    """A predictions file, read and checked.

    Attributes:
        path: the file; sha256: of its bytes; rows: its data rows.
        columns: its header; ignored_columns: those ``hmbench score`` does not read.
        table: the rows: ``estimator``, ``dataset`` (the one dataset's label without the column), ``pair_id``,
            ``speed_deg_s``, ``dt_s`` (NaN without the column), ``wx_rad_s``..``wz_rad_s``
            (only with ``has_direction``) and ``line`` (1-based line of the file).
        jobs: (estimator, dataset label) in the order the file first names them.
    """

    path: Path
    sha256: str
    rows: int
    columns: list[str]
    ignored_columns: list[str]
    table: pd.DataFrame
    has_direction: bool
    jobs: list[tuple[str, str]] = field(default_factory=list)
    #: (width, height) px the rows say the predictions were made at (``width_px``, ``height_px``).
    sizes: list[tuple[int, int]] = field(default_factory=list)

    def describe(self) -> dict[str, Any]:
        """Where the predictions came from, as run.json records it (``scored_from``)."""
        return {"file": str(self.path.resolve()), "sha256": self.sha256, "rows": self.rows, "columns": self.columns,
                "ignored_columns": self.ignored_columns}

    def rows_of(self, estimator: str, dataset: str) -> pd.DataFrame:
        """The rows of one job."""
        table = self.table
        return table[(table[ESTIMATOR_COLUMN] == estimator) & (table[DATASET_COLUMN] == dataset)]


@dataclass
class IdReport:
    """How a job's pair ids met the scored pairs of its dataset.

    Attributes:
        scored: pairs of the test split with truth; answered: of those, with a row.
        missing, extra, duplicated: how many pairs had no row, how many rows named no
            scored pair (ignored), how many pairs had identical rows more than once (kept
            once); ``*_first``: the first ``SHOWN_IDS`` of each.
    """

    scored: int
    answered: int
    missing: int = 0
    missing_first: list[str] = field(default_factory=list)
    extra: int = 0
    extra_first: list[str] = field(default_factory=list)
    duplicated: int = 0
    duplicated_first: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"scored_pairs": self.scored, "answered": self.answered}
        for what in ("missing", "extra", "duplicated"):
            out[what] = {"count": getattr(self, what), "first": getattr(self, f"{what}_first")}
        return out

    def describe(self) -> str:
        """One line: how many pairs were answered, and which were missing, extra or given twice."""
        words = [f"{self.answered:,} of {self.scored:,} scored pairs answered"]
        if self.missing:
            words.append(f"{self.missing:,} missing, scored as no answer (as NaN): "
                         f"{_ids(self.missing_first, self.missing)}")
        if self.extra:
            words.append(f"{self.extra:,} extra ignored (not scored pairs of the split): "
                         f"{_ids(self.extra_first, self.extra)}")
        if self.duplicated:
            words.append(f"{self.duplicated:,} given more than once with the same values, kept once: "
                         f"{_ids(self.duplicated_first, self.duplicated)}")
        return "; ".join(words)


def _ids(first: list[str], count: int) -> str:
    return ", ".join(first) + (", ..." if count > len(first) else "")


def read_submission(path: Path, name: str | None, labels: Sequence[str]) -> Submission:
    """Read and check a predictions file for the datasets ``labels`` (``--datasets``).

    Args:
        name: the estimator of a file without an ``estimator`` column (None: the file's stem).

    Raises:
        HmbenchError: the file is unreadable, empty or has no rows; lacks ``pair_id`` or
            ``speed_deg_s``, or has only some of ``wx/wy/wz_rad_s``; a value is not a number,
            negative or infinite (speeds), or empty (ids, estimators); ``estimator`` and
            ``--name`` are both given; rows name a dataset not given, or several datasets
            are given and the file has no ``dataset`` column. The message names the file,
            the column and the line.
    """
    data = _read_bytes(path)
    try:
        with warnings.catch_warnings():  # more fields than the header has: not a column of ids to guess
            warnings.simplefilter("error", pd.errors.ParserWarning)
            raw = pd.read_csv(io.BytesIO(data), dtype=str, keep_default_na=False, skipinitialspace=True,
                              skip_blank_lines=False, index_col=False,
                              encoding="utf-8-sig")  # a spreadsheet's byte-order mark is not part of the first name
    except pd.errors.EmptyDataError:
        raise HmbenchError(f"{path} is empty", hint=f"write a header and one row per pair: {_EXAMPLE}") from None
    except (pd.errors.ParserError, pd.errors.ParserWarning, UnicodeDecodeError) as exc:
        why = "a row has more fields than the header" if isinstance(exc, pd.errors.ParserWarning) else \
            f"{type(exc).__name__}: {exc}"
        raise HmbenchError(f"{path} is not a readable CSV ({why})",
                           hint=f"one header line, then one row per pair, comma-separated: {_EXAMPLE}") from None
    raw.columns = [str(c).strip() for c in raw.columns]
    columns = list(raw.columns)
    for needed in (ID_COLUMN, SPEED_COLUMN):
        if needed not in columns:
            raise HmbenchError(f"{path} has no {needed!r} column (its columns: {', '.join(columns)})",
                               hint=_column_hint(needed, columns))
    lines = np.arange(len(raw)) + 2  # the header is line 1
    blank = (raw.apply(lambda column: column.str.strip()) == "").all(axis=1).to_numpy()
    raw, lines = raw[~blank].reset_index(drop=True), lines[~blank]
    if len(raw) == 0:
        raise HmbenchError(f"{path} has a header but no rows", hint="write one row per pair under the header")
    given = [c for c in OMEGA_COLUMNS if c in columns]
    if given and len(given) != len(OMEGA_COLUMNS):
        absent = [c for c in OMEGA_COLUMNS if c not in columns]
        raise HmbenchError(f"{path} has {', '.join(given)} but not {', '.join(absent)}",
                           hint=f"give all three angular-velocity columns ({', '.join(OMEGA_COLUMNS)}, rad/s, "
                                "camera frame: x right, y down, z forward) or none")
    table = pd.DataFrame({ID_COLUMN: _texts(raw, ID_COLUMN, path, lines), "line": lines})
    if ESTIMATOR_COLUMN in columns:
        if name is not None:
            raise HmbenchError(f"{path} names its estimators in its {ESTIMATOR_COLUMN!r} column, and --name "
                               f"{name} names one too", hint="leave out --name (it names the estimator of a file "
                                                             "without an estimator column)")
        table[ESTIMATOR_COLUMN] = _texts(raw, ESTIMATOR_COLUMN, path, lines)
    else:
        table[ESTIMATOR_COLUMN] = name or path.stem
    table[DATASET_COLUMN] = _datasets(raw, path, lines, labels)
    table[SPEED_COLUMN] = _numbers(raw, SPEED_COLUMN, path, lines, speed=True)
    table[DT_COLUMN] = _numbers(raw, DT_COLUMN, path, lines) if DT_COLUMN in columns else math.nan
    for column in given:
        table[column] = _numbers(raw, column, path, lines)
    jobs = list(dict.fromkeys(zip(table[ESTIMATOR_COLUMN], table[DATASET_COLUMN])))
    sizes: list[tuple[int, int]] = []
    if all(c in columns for c in SIZE_COLUMNS):
        width, height = (_numbers(raw, c, path, lines) for c in SIZE_COLUMNS)
        sizes = sorted({(int(w), int(h)) for w, h in zip(width, height) if np.isfinite(w) and np.isfinite(h)})
    return Submission(path=path, sha256=hashlib.sha256(data).hexdigest(), rows=len(raw), columns=columns,
                      ignored_columns=[c for c in columns if c not in KNOWN_COLUMNS], table=table,
                      has_direction=bool(given), jobs=jobs, sizes=sizes)


def check_resolution(submission: Submission, width: int, height: int) -> None:
    """The resolution the file says its predictions were made at must be the protocol's.

    Raises:
        HmbenchError: a row's ``width_px`` x ``height_px`` is not ``width`` x ``height``.
    """
    other = [size for size in submission.sizes if size != (width, height)]
    if other:
        w, h = other[0]
        raise HmbenchError(f"{submission.path}: width_px, height_px say its predictions were made at {w}x{h}, "
                           f"the protocol is {width}x{height}", hint=f"give --resolution {w}x{h}")


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise HmbenchError(f"cannot read {path}: {exc.strerror}", hint="give a readable CSV file") from None


def _column_hint(needed: str, columns: list[str]) -> str:
    """Say how to name the column, with the closest column the file has."""
    renames = {SPEED_COLUMN: ("prediction_deg_s",)}  # hmbench run's predictions.csv
    close = [c for c in renames.get(needed, ()) if c in columns] or difflib.get_close_matches(needed, columns, n=1)
    guess = f"rename {close[0]!r} to {needed!r}; " if close else ""
    return f"{guess}the file needs the columns {ID_COLUMN} and {SPEED_COLUMN} (see docs/score.md): {_EXAMPLE}"


def _texts(raw: pd.DataFrame, column: str, path: Path, lines: np.ndarray) -> pd.Series:
    values = raw[column].str.strip()
    empty = (values == "").to_numpy()
    if empty.any():
        raise HmbenchError(f"{path}, line {lines[empty][0]}: {column!r} is empty",
                           hint=f"every row needs its {column}")
    return values


def _numbers(raw: pd.DataFrame, column: str, path: Path, lines: np.ndarray, speed: bool = False) -> np.ndarray:
    """A column as float64, empty and NaN cells as NaN (no answer).

    Raises:
        HmbenchError: a cell is not a number; a speed is negative; any value is infinite.
    """
    text = raw[column].str.strip()
    blank = (text == "") | text.str.lower().isin(NAN_WORDS)
    values = pd.to_numeric(text.where(~blank, "nan"), errors="coerce").to_numpy(dtype=np.float64)
    bad = np.isnan(values) & ~blank.to_numpy()
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise HmbenchError(f"{path}, line {lines[i]}: {column} is {raw[column].iloc[i]!r}, not a number",
                           hint=f"write {column} as a number; leave it empty (or NaN) for a pair the method "
                                "cannot answer")
    wrong = np.isinf(values) | ((values < 0) if speed else np.zeros(values.shape, bool))
    if wrong.any():
        i = int(np.flatnonzero(wrong)[0])
        what = "infinite" if np.isinf(values[i]) else "negative"
        raise HmbenchError(f"{path}, line {lines[i]}: {column} is {what} ({raw[column].iloc[i]})",
                           hint=f"{column} is a {'speed, 0 or more' if speed else 'finite number'}; leave it empty "
                                "(or NaN) for a pair the method cannot answer")
    return values


def _datasets(raw: pd.DataFrame, path: Path, lines: np.ndarray, labels: Sequence[str]) -> pd.Series | str:
    """Each row's dataset label: the ``dataset`` column, checked against ``labels``; without it, the one label."""
    if DATASET_COLUMN not in raw.columns:
        if len(labels) > 1:
            raise HmbenchError(f"{path} has no {DATASET_COLUMN!r} column, and {len(labels)} datasets are given "
                               f"({', '.join(labels)})", hint="add a dataset column naming each row's dataset as "
                                                              "--datasets does, or score one dataset at a time")
        return labels[0]
    values = _texts(raw, DATASET_COLUMN, path, lines)
    unknown = ~values.isin(labels).to_numpy()
    if unknown.any():
        i = int(np.flatnonzero(unknown)[0])
        raise HmbenchError(f"{path}, line {lines[i]}: dataset {values.iloc[i]!r} is not among the datasets given "
                           f"({', '.join(labels)})", hint=f"add -d {values.iloc[i]}, or leave its rows out")
    return values


def match(truths: Sequence[PairTruth], rows: pd.DataFrame, submission: Submission, job: str
          ) -> tuple[Evaluation, IdReport]:
    """A job's rows lined up with the scored pairs ``truths`` (in the dataset's order).

    Args:
        truths: the test split's pairs with truth, as ``Dataset.pair_truths`` gives them.
        rows: the job's rows of ``submission.table``; job: ``"ESTIMATOR on DATASET"``, for messages.

    Returns:
        The ``Evaluation`` ``hmbench run`` would have made of these predictions (no timing),
        and which ids were missing, extra or given twice.

    Raises:
        HmbenchError: a pair id is given twice with different values; a row's ``dt_s`` is
            not the dataset's; no row names a scored pair.
    """
    rows, duplicated = _without_repeats(rows, submission.path, job)
    ids = [t.pair_id for t in truths]
    index = pd.Index(rows[ID_COLUMN])
    at = index.get_indexer(ids)  # row of each scored pair, -1 where none
    found = at >= 0
    scored = set(ids)
    extra = [i for i in rows[ID_COLUMN] if i not in scored]
    report = IdReport(scored=len(ids), answered=int(found.sum()),
                      missing=int((~found).sum()), missing_first=[i for i, f in zip(ids, found) if not f][:SHOWN_IDS],
                      extra=len(extra), extra_first=extra[:SHOWN_IDS],
                      duplicated=len(duplicated), duplicated_first=duplicated[:SHOWN_IDS])
    if report.answered == 0:
        raise HmbenchError(f"{submission.path}: none of the {len(rows):,} pair ids of {job} is a scored pair of the "
                           f"dataset's test split (the file's start like {rows[ID_COLUMN].iloc[0]!r}, the split's "
                           f"like {ids[0]!r})", hint="score against the dataset and protocol the predictions were "
                                                     "made for (--datasets, --frame-step, --limit; see docs/score.md)")
    dt_s = np.asarray([t.dt_s for t in truths], dtype=np.float64)

    def picked(column: str) -> np.ndarray:
        values = rows[column].to_numpy(dtype=np.float64)
        return np.where(found, values[np.maximum(at, 0)], np.nan)

    _check_dt(picked(DT_COLUMN), dt_s, ids, submission.path, job)
    speed = picked(SPEED_COLUMN)
    # A job whose rows leave every angular velocity empty gives no direction (run's CSV has
    # the columns for all its estimators), as an estimator without one.
    direction = submission.has_direction and bool(np.isfinite(rows[list(OMEGA_COLUMNS)].to_numpy(float)).any())
    omega = np.stack([picked(c) for c in OMEGA_COLUMNS], axis=1) if direction else None
    truth_omega = [t.angular_velocity_rad_s for t in truths]
    ev = Evaluation(
        pair_ids=ids, dt_s=dt_s,
        truth_deg_s=np.asarray([t.truth_deg_s for t in truths], dtype=np.float64),
        prediction_deg_s=speed,
        truth_omega_rad_s=joined(np.stack, truth_omega),
        prediction_omega_rad_s=omega,
    )
    return ev, report


def _without_repeats(rows: pd.DataFrame, path: Path, job: str) -> tuple[pd.DataFrame, list[str]]:
    """``rows`` with each pair id once, and the ids that were given more than once.

    Raises:
        HmbenchError: an id is given twice with different values.
    """
    repeated = rows[ID_COLUMN].duplicated(keep=False).to_numpy()
    values = [c for c in (SPEED_COLUMN, DT_COLUMN, *OMEGA_COLUMNS) if c in rows.columns]
    duplicated: list[str] = []
    if repeated.any():
        for pair_id, group in rows[repeated].groupby(ID_COLUMN, sort=False):
            numbers = group[values].to_numpy(dtype=np.float64)
            same = np.all((numbers == numbers[0]) | (np.isnan(numbers) & np.isnan(numbers[0])))
            if not same:
                first, second = group.iloc[0], group.iloc[1]
                raise HmbenchError(f"{path}: pair {pair_id!r} of {job} is given {len(group)} times with different "
                                   f"values (lines {first['line']} and {second['line']}: {SPEED_COLUMN} "
                                   f"{first[SPEED_COLUMN]} and {second[SPEED_COLUMN]})",
                                   hint="give each pair once (for two methods, name them in an estimator column)")
            duplicated.append(str(pair_id))
    return rows.drop_duplicates(subset=ID_COLUMN, keep="first"), duplicated


def _check_dt(file_dt_s: np.ndarray, dt_s: np.ndarray, ids: list[str], path: Path, job: str) -> None:
    """A ``dt_s`` the file gives must be the protocol's: another Δt is another frame step."""
    off = np.isfinite(file_dt_s) & (np.abs(file_dt_s - dt_s) > DT_TOLERANCE * dt_s)
    if off.any():
        i = int(np.flatnonzero(off)[0])
        raise HmbenchError(f"{path}: pair {ids[i]!r} of {job} has dt_s {file_dt_s[i]:g} s, the dataset's is "
                           f"{dt_s[i]:g} s under this protocol: the predictions were made with another frame step",
                           hint="give the --frame-step (and --resolution) the predictions were made with")


def direction_mismatch(ev: Evaluation) -> tuple[int, str | None]:
    """How many answered pairs' ``speed_deg_s`` is not the norm of their angular velocity
    (in deg/s, within ``DIRECTION_TOLERANCE``), and the first such pair id."""
    if ev.prediction_omega_rad_s is None:
        return 0, None
    norm = np.degrees(np.linalg.norm(ev.prediction_omega_rad_s, axis=1))
    both = np.isfinite(norm) & np.isfinite(ev.prediction_deg_s)
    off = both & (np.abs(norm - ev.prediction_deg_s) > DIRECTION_TOLERANCE * np.maximum(norm, 1.0))
    return int(off.sum()), (ev.pair_ids[int(np.flatnonzero(off)[0])] if off.any() else None)
