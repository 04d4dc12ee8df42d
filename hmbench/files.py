"""Files that appear whole: atomic writes shared by the run store, the cache and ``predict``.

Every writer here writes under a temporary name in the target's own folder and renames
it into place, so a reader (or a run killed halfway) sees the old content or all of the
new, never a part. Temporary names start with ``"."`` so that listings pass them over.
Written files get the permissions the user's umask gives (``tempfile`` makes 0600 files
and 0700 folders; results and cache entries are for sharing).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np


def umask() -> int:
    """The process's umask (read without changing it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def json_safe(obj: Any) -> Any:
    """``obj`` with NaN/inf floats as None, numpy values as Python ones, tuples and Paths as lists and str."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


@contextmanager
def atomic_stream(path: Path, mode: str = "w") -> Iterator[IO[Any]]:
    """A file open for writing that appears at ``path`` only when the block ends without error.

    ``mode``: ``"w"`` (text, UTF-8, ``\\n`` line ends as written) or ``"wb"``. On an error the
    temporary file is removed and ``path`` keeps what it held.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        f: IO[Any] = os.fdopen(fd, "wb") if "b" in mode else os.fdopen(fd, "w", newline="", encoding="utf-8")
        with f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` so that ``path`` holds either its old content or all of the new."""
    with atomic_stream(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) so that ``path`` holds either its old content or all of the new."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` as indented JSON, atomically; NaN and inf become null."""
    atomic_write_text(path, json.dumps(json_safe(obj), indent=2, ensure_ascii=False, allow_nan=False) + "\n")


def write_dir_atomically(final: Path, write: Callable[[Path], None]) -> None:
    """Call ``write(tmp_dir)`` and then move ``tmp_dir`` to ``final`` in one rename.

    When ``final`` appeared meanwhile (a concurrent writer finished first), its entry is kept
    and this one discarded.
    """
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=final.parent))
    try:
        os.chmod(tmp, 0o777 & ~umask())
        write(tmp)
        if final.exists():
            shutil.rmtree(tmp)
            return
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
