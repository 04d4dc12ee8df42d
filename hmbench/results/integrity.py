"""Whether a run folder still holds what its run.json records of predictions.csv.

``RunWriter`` records, beside ``predictions_bytes`` (the bytes of predictions.csv its jobs
own), ``predictions_parts``: the file's header and each job's rows as they were appended,
in file order, each with its ``offset``, ``bytes``, ``rows`` and the ``sha256`` of those
bytes (``part``). ``owned_bytes`` reads the owned bytes back and checks them against the
parts; ``check_rows`` checks each scored job's rows against its metrics' ``n``, which is
all a run written before the parts were recorded can be checked with. Either raises
``DamagedRun`` saying which file lacks what (how many bytes, how many rows of which jobs)
and how to get whole results again, so that ``load``, ``hmbench report``, ``compare`` and
``run --resume`` never pass a damaged folder off as whole.

Bytes after the owned ones are a job that was being appended when its run was killed:
they are ignored, as they always were (a resumed run cuts them off).
"""

from __future__ import annotations

import hashlib
import shlex
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pandas as pd

from hmbench.errors import HmbenchError

#: How many jobs a message names before "and N more".
_SHOWN = 4


class DamagedRun(HmbenchError):
    """A run folder lacks what its run.json records (a file cut, changed or missing)."""


def row_name(job: Mapping[str, Any]) -> str:
    """The ``estimator`` column of a job's rows in predictions.csv (run.json's job record ``job``).

    The estimator's name; with ``(seed N)`` after it for one of several seeds' jobs
    (``seed`` recorded, ``--seeds``), and ``(median of K seeds)`` for a seed ensemble
    (``ensemble`` recorded, ``--ensemble``): each job's rows stay its own.
    """
    name = str(job.get("estimator"))
    ensemble = job.get("ensemble")
    if isinstance(ensemble, Mapping):
        return f"{name} (median of {len(ensemble.get('seeds') or ())} seeds)"
    seed = job.get("seed")
    return name if seed is None else f"{name} (seed {seed})"


def part(offset: int, data: bytes, rows: int, estimator: str | None = None,
         dataset: str | None = None) -> dict[str, Any]:
    """The record of ``data``, written at ``offset`` of predictions.csv: the header (no
    ``estimator``) or ``rows`` rows of one job."""
    job = {} if estimator is None else {"estimator": estimator, "dataset": dataset}
    return {**job, "offset": offset, "bytes": len(data), "rows": rows, "sha256": hashlib.sha256(data).hexdigest()}


def owned_bytes(csv: Path, run_file: Path, meta: dict[str, Any]) -> bytes:
    """The bytes of predictions.csv that run.json owns, checked against its records.

    Args:
        csv: predictions.csv; run_file: run.json, for messages; meta: its document.

    Returns:
        The owned bytes (all of the file for a run that recorded no ``predictions_bytes``).

    Raises:
        DamagedRun: the file is missing, shorter than ``predictions_bytes``, or a part's
            bytes no longer match its checksum.
    """
    owned = meta.get("predictions_bytes")
    parts = _parts(meta, owned, run_file)
    if not csv.is_file():
        lost = "" if not parts else ": " + _jobs_text([(p, p["rows"]) for p in parts])
        records = f"; {run_file} records {owned:,} bytes of it" if isinstance(owned, int) else ""
        raise DamagedRun(f"{csv} is missing{records}{lost}", hint=_fix(csv, meta))
    with open(csv, "rb") as f:
        data = f.read(owned) if isinstance(owned, int) else f.read()
    short = isinstance(owned, int) and len(data) < owned
    changed = [p for p in parts if p["offset"] + p["bytes"] <= len(data) and _sha256(data, p) != p["sha256"]]
    if changed:
        where = "; ".join(f"{_name(p)} ({p['rows']:,} rows, bytes {p['offset']:,} to {p['offset'] + p['bytes']:,})"
                          for p in changed[:_SHOWN]) + _more(changed)
        shorter = f", and it is {owned - len(data):,} bytes shorter than recorded" \
            if isinstance(owned, int) and short else ""
        raise DamagedRun(f"{csv} was changed after the run wrote it: {where} no longer match the checksums "
                         f"{run_file} records ('predictions_parts'){shorter}", hint=_fix(csv, meta))
    if short:
        # A part cut at the end of the file has lost at least its last row's line end.
        cut = [(p, p["rows"] - min(data[p["offset"]:].count(b"\n"), max(p["rows"] - 1, 0)))
               for p in parts if p["offset"] + p["bytes"] > len(data)]
        what = f"; missing: {_jobs_text(cut, of=True)}" if cut else ""
        raise DamagedRun(f"{csv} is cut short: it holds {len(data):,} of the {owned:,} bytes {run_file} records "
                         f"('predictions_bytes'){what}", hint=_fix(csv, meta))
    return data


def _sha256(data: bytes, p: dict[str, Any]) -> str:
    return hashlib.sha256(data[p["offset"]:p["offset"] + p["bytes"]]).hexdigest()


def check_rows(table: pd.DataFrame, csv: Path, run_file: Path, meta: dict[str, Any]) -> None:
    """Each scored job has as many rows in ``table`` (predictions.csv) as its metrics' ``n``.

    Raises:
        DamagedRun: a job has fewer or more rows; the message names each such job.
    """
    counts = table.groupby(["estimator", "dataset"]).size().to_dict() if len(table) else {}
    wrong = []
    for job in meta.get("results") or []:
        n = (job.get("metrics") or {}).get("n") if isinstance(job, dict) else None
        if isinstance(n, int):
            have = int(counts.get((row_name(job), job.get("dataset")), 0))
            if have != n:
                wrong.append(f"{row_name(job)} on {job.get('dataset')} has {have:,} of its {n:,} rows")
    if wrong:
        raise DamagedRun(f"{csv} does not hold the rows {run_file} scored: {'; '.join(wrong[:_SHOWN])}"
                         f"{_more(wrong)}", hint=_fix(csv, meta))


def _parts(meta: dict[str, Any], owned: Any, run_file: Path) -> list[dict[str, Any]]:
    """``predictions_parts`` of run.json, checked to tile the owned bytes ([] when not recorded)."""
    parts = meta.get("predictions_parts")
    if parts is None:
        return []
    keys = ("offset", "bytes", "rows", "sha256")
    ok = isinstance(parts, list) and isinstance(owned, int) and all(
        isinstance(p, dict) and all(k in p for k in keys) for p in parts)
    if ok:
        ends = [0] + [p["offset"] + p["bytes"] for p in parts]
        ok = all(p["offset"] == end for p, end in zip(parts, ends)) and ends[-1] == owned
    if not ok:
        raise DamagedRun(f"{run_file}: 'predictions_parts' does not add up to 'predictions_bytes' ({owned!r}): "
                         "run.json was edited", hint=_fix(run_file.parent / "predictions.csv", meta))
    checked: list[dict[str, Any]] = parts
    return checked


def _name(p: dict[str, Any]) -> str:
    return "its header" if "estimator" not in p else f"the rows of {p['estimator']} on {p['dataset']}"


def _jobs_text(lost: list[tuple[dict[str, Any], int]], of: bool = False) -> str:
    """``"18 of the 30 rows of zero on toy, all 30 rows of homography on toy"`` (the header by name)."""
    words = []
    for p, missing in lost:
        if "estimator" not in p:
            words.append("its header")
        elif not of or missing >= p["rows"]:
            words.append(f"{'all ' if of else ''}{p['rows']:,} rows of {p['estimator']} on {p['dataset']}")
        else:
            words.append(f"{missing:,} of the {p['rows']:,} rows of {p['estimator']} on {p['dataset']}")
    return ", ".join(words[:_SHOWN]) + _more(words)


def _more(items: list[Any]) -> str:
    return f" and {len(items) - _SHOWN} more" if len(items) > _SHOWN else ""


def _fix(csv: Path, meta: dict[str, Any]) -> str:
    """What gets whole results back: the file from a copy, or the recorded command into a new folder."""
    command = meta.get("command")
    again = "run it again into a new folder"
    if isinstance(command, list) and all(isinstance(a, str) for a in command):
        kept = [a for i, a in enumerate(command) if a != "--out" and (i == 0 or command[i - 1] != "--out")]
        again = f"run it again into a new folder: {shlex.join(kept)} --out NEW_DIR"
    return f"the scores in run.json are not backed by these rows: restore {csv.name} from a copy, or {again}"
