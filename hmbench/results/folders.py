"""Where a new run writes: a folder that holds nothing yet, so no run can destroy or mix with another.

``new_run_dir`` is asked before a run starts (after its options and datasets were checked,
so a typo never touches an old run): it refuses a folder that holds a run (name it with
``--resume`` or a new ``--out``, or replace it with ``--overwrite``) and a non-empty folder
that is not a run (a folder of frames, say), and claims the folder by creating it. With
``--overwrite`` an old run is moved aside in one rename, then deleted whole: its files and
the new run's never share the folder. A default folder (``results/<timestamp>``) gets a
suffix when another run took that second.
"""

from __future__ import annotations

import os
import shutil
from datetime import datetime
from pathlib import Path

from hmbench.errors import HmbenchError
from hmbench.results.store import PREDICTIONS_FILE, RUN_FILE

#: How many files of a folder an error names.
_SHOWN = 3


def default_run_dir(root: Path = Path("results"), now: datetime | None = None, prefix: str = "") -> Path:
    """``results/<prefix><YYYYmmdd-HHMMSS>``, or with ``-2``, ``-3``... when that name is taken (not claimed)."""
    stamp = prefix + (now or datetime.now()).strftime("%Y%m%d-%H%M%S")
    candidate, n = root / stamp, 1
    while candidate.exists():
        n += 1
        candidate = root / f"{stamp}-{n}"
    return candidate


def holds_run(path: Path) -> bool:
    """True when ``path`` is a folder with a run's files in it (run.json or predictions.csv)."""
    return path.is_dir() and any((path / name).exists() for name in (RUN_FILE, PREDICTIONS_FILE))


def check_new_run_dir(path: Path, overwrite: bool = False, resumable: bool = True) -> None:
    """Refuse ``path`` as a new run's folder unless it is missing or empty (or a run, with ``overwrite``).

    ``resumable``: the hint names ``hmbench run --resume`` (not for ``hmbench score``).

    Raises:
        HmbenchError: ``path`` is a file; holds a run (without ``overwrite``); or is a
            non-empty folder that is not a run (even with ``overwrite``: hmbench deletes
            only its own runs).
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise HmbenchError(f"--out {path} is a file, not a folder", hint="give a folder for the run's files")
    if not path.is_dir() or not any(path.iterdir()):
        return
    if holds_run(path):
        if overwrite:
            return
        resume = f", continue that run with `hmbench run --resume {path}`," if resumable else ""
        raise HmbenchError(f"--out {path} already holds a run ({_describe_run(path)}); a new run there would "
                           f"replace it", hint=f"give a new --out folder{resume} or replace it with --overwrite")
    names = sorted(p.name for p in path.iterdir())
    shown = ", ".join(names[:_SHOWN]) + (f" and {len(names) - _SHOWN} more" if len(names) > _SHOWN else "")
    raise HmbenchError(f"--out {path} is a folder that holds other files ({shown}), not a run",
                       hint="give a new or empty --out folder: a run's files never mix with others")


def new_run_dir(path: Path | None, overwrite: bool = False) -> Path:
    """The folder a new run writes, claimed: ``path`` (checked as ``check_new_run_dir``; an old
    run there removed with ``overwrite``) or a fresh default folder. Created on return.

    Raises:
        HmbenchError: as ``check_new_run_dir``.
    """
    if path is None:
        while True:  # two runs started in the same second each get their own folder
            candidate = default_run_dir()
            candidate.parent.mkdir(parents=True, exist_ok=True)
            try:
                candidate.mkdir()
                return candidate
            except FileExistsError:
                continue
    path = Path(path)
    check_new_run_dir(path, overwrite)
    if holds_run(path):
        remove_run(path)
    path.mkdir(parents=True, exist_ok=True)
    return path


def remove_run(path: Path) -> None:
    """Move the run at ``path`` aside in one rename, then delete it: never half of it left in ``path``."""
    aside = path.with_name(f".{path.name}.replaced-{os.getpid()}-{datetime.now():%Y%m%d%H%M%S%f}")
    os.replace(path, aside)
    shutil.rmtree(aside, ignore_errors=True)


def _describe_run(path: Path) -> str:
    """``"status complete, 3 jobs, created 2026-12-22T04:30:00+00:00"``, as far as run.json tells."""
    import json

    try:
        meta = json.loads((path / RUN_FILE).read_text(encoding="utf-8"))
        jobs = len(meta.get("results") or [])
        return f"status {meta.get('status', '?')}, {jobs} job(s), created {meta.get('created', '?')}"
    except (OSError, ValueError, AttributeError):
        return "its run.json is missing or unreadable"
