"""hmbench's own cache directory: fitted estimator state and other derived files.

Never inside the repository: ``$HMBENCH_CACHE_DIR`` or the user's cache directory.
A fitted state is a directory ``fitted/<estimator>/<key>/`` that appears atomically
(written under a temporary name, then renamed), so an interrupted fit leaves no entry.

Layout, as :func:`cache_entries` reads it without knowing who wrote what: each folder in
the root is a *kind* (``fitted``, ``cnn-data``, ...); files and links directly in the root
are no entries and are left alone. A child of a kind folder is either

- an *entry* ``<kind>/<key>``: a file, a link, a folder holding at least one file or link,
  or any child whose name starts with ``"."``; or
- a *name folder* ``<kind>/<name>/``: a folder holding only folders. Each child of it is an
  entry ``<kind>/<name>/<key>`` that belongs to ``<name>`` (an estimator, for ``fitted`` and
  ``cnn-training``). An empty folder here holds nothing and is skipped.

An entry whose name starts with ``"."`` is *partial*: a write under a temporary name
(:func:`write_dir_atomically`) or a removal (:func:`remove_entry`) that has not finished.
No reader trusts such a name; one written to within :data:`IN_PROGRESS_S` counts as in
progress (another run may be writing it), an older one as left over from an interruption.
``hmbench cache`` lists the entries and ``hmbench cache clear`` removes chosen ones.
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
import shutil
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import platformdirs

from hmbench.errors import HmbenchError
from hmbench.files import write_dir_atomically as write_dir_atomically  # re-exported: plugins write entries with it

CACHE_ENV = "HMBENCH_CACHE_DIR"
# A partial entry written to this recently may belong to a run that is still going.
IN_PROGRESS_S = 3600.0


def cache_root() -> Path:
    """The cache root's path, without creating it."""
    return Path(os.environ.get(CACHE_ENV) or platformdirs.user_cache_dir("hmbench"))


def cache_dir() -> Path:
    """The cache root (created on demand)."""
    root = cache_root()
    root.mkdir(parents=True, exist_ok=True)
    return root


def cache_key(parts: dict[str, Any], length: int = 20) -> str:
    """A stable short hash (``length`` hex digits) of a JSON-serialisable description."""
    blob = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:length]


def fitted_dir(estimator_name: str, key: str) -> Path:
    """Where the fitted state of one estimator for one key lives (may not exist yet)."""
    return cache_dir() / "fitted" / estimator_name / key


@dataclass(frozen=True)
class CacheEntry:
    """One entry of the cache (see the module docstring for the layout).

    Attributes:
        kind: the top-level folder it is in (``fitted``, ``cnn-data``, ...).
        estimator: the name folder it is in (an estimator's name), or None for ``<kind>/<key>``.
        key: its own file or folder name.
        path: where it is.
        size_bytes: bytes it takes on disk (allocated blocks: a sparse file counts what it holds).
        modified_s: POSIX time of the newest write to it or to anything in it.
        is_link: it is a symbolic link (listed, never followed or removed).
    """

    kind: str
    estimator: str | None
    key: str
    path: Path
    size_bytes: int
    modified_s: float
    is_link: bool = False

    @property
    def partial(self) -> bool:
        """Whether it has a temporary ``"."`` name: a write or removal that has not finished."""
        return self.key.startswith(".")

    def state(self, now_s: float) -> str:
        """``"complete"``, ``"in-progress"`` (partial, written to within IN_PROGRESS_S of ``now_s``),
        ``"partial"`` (left over from an interruption) or ``"link"``."""
        if self.is_link:
            return "link"
        if not self.partial:
            return "complete"
        return "in-progress" if now_s - self.modified_s < IN_PROGRESS_S else "partial"

    def matches(self, name: str) -> bool:
        """Whether ``name`` selects it: its kind, its estimator, or ``<kind>/<estimator>``."""
        if self.estimator is None:
            return name == self.kind
        return name in (self.kind, self.estimator, f"{self.kind}/{self.estimator}")


@dataclass(frozen=True)
class ClearPlan:
    """What a clear does with the entries it selected.

    Attributes:
        remove: entries to delete.
        in_progress: selected, but kept: another run may be writing them.
        links: selected, but kept: links are never removed.
    """

    remove: list[CacheEntry]
    in_progress: list[CacheEntry]
    links: list[CacheEntry]


def cache_entries(root: Path | None = None) -> list[CacheEntry]:
    """Every entry under ``root`` (default the cache root; none when it does not exist),
    sorted by kind, estimator and key."""
    root = cache_root() if root is None else root
    entries: list[CacheEntry | None] = []
    for kind in _children(root):
        if not kind.is_dir(follow_symlinks=False):  # files in the root are not hmbench's
            continue
        for child in _children(Path(kind.path)):
            role = _role(child)
            if role == "names":
                entries.extend(_entry(kind.name, child.name, Path(key.path)) for key in _children(Path(child.path)))
            elif role == "entry":
                entries.append(_entry(kind.name, None, Path(child.path)))
    found = [e for e in entries if e is not None]
    return sorted(found, key=lambda e: (e.kind, e.estimator or "", e.key))


def unmatched_names(entries: Iterable[CacheEntry], names: Sequence[str]) -> list[str]:
    """The ``names`` that select none of ``entries`` (see :meth:`CacheEntry.matches`)."""
    entries = list(entries)
    return [n for n in names if not any(e.matches(n) for e in entries)]


def plan_clear(entries: Iterable[CacheEntry], names: Sequence[str], older_than_s: float | None, now_s: float,
               include_in_progress: bool = False) -> ClearPlan:
    """Which of ``entries`` a clear removes.

    Args:
        names: select entries that any of them matches (:meth:`CacheEntry.matches`); empty: all.
        older_than_s: keep entries written to within this many seconds of ``now_s``; None: no age limit.
        now_s: the current POSIX time.
        include_in_progress: remove selected in-progress entries too (only safe when no other
            hmbench run is going).
    """
    chosen = [e for e in entries if (not names or any(e.matches(n) for n in names))
              and (older_than_s is None or now_s - e.modified_s > older_than_s)]
    states = [e.state(now_s) for e in chosen]
    return ClearPlan(
        remove=[e for e, s in zip(chosen, states) if s in ("complete", "partial")
                or (s == "in-progress" and include_in_progress)],
        in_progress=[e for e, s in zip(chosen, states) if s == "in-progress" and not include_in_progress],
        links=[e for e, s in zip(chosen, states) if s == "link"])


def remove_entry(entry: CacheEntry, root: Path | None = None) -> bool:
    """Delete one entry under ``root`` (default the cache root); False when it was gone already.

    It is first renamed to a ``"."`` name, which no reader trusts, and deleted after: an
    interrupted removal leaves a partial entry, never a half entry under its real name.

    Raises:
        HmbenchError: the entry is a link, reached through one, outside ``root`` or not at an
            entry's depth (``<kind>/<key>`` or ``<kind>/<name>/<key>``).
    """
    root = cache_root() if root is None else root
    _check_removable(entry.path, root)
    doomed = entry.path.with_name(f".{entry.path.name}.removing-{secrets.token_hex(4)}")
    try:
        os.rename(entry.path, doomed)
    except FileNotFoundError:  # another clear, or a run that found it unreadable, took it
        return False
    if doomed.is_dir():
        shutil.rmtree(doomed)
    else:
        doomed.unlink()
    return True


def _check_removable(path: Path, root: Path) -> None:
    """Raise HmbenchError unless ``path`` is an entry inside ``root`` reached without links."""
    if path.is_symlink():
        raise HmbenchError(f"{path} is a link; the cache's links are never followed or removed")
    try:
        relative = Path(os.path.abspath(path)).relative_to(os.path.abspath(root))
    except ValueError:
        raise HmbenchError(f"{path} is outside the cache {root}") from None
    if len(relative.parts) not in (2, 3):
        raise HmbenchError(f"{path} is not a cache entry (<kind>/<key> or <kind>/<name>/<key> in {root})")
    if path.resolve() != root.resolve() / relative:
        raise HmbenchError(f"{path} is reached through a link; not removing it")


def _children(folder: Path) -> list[os.DirEntry[str]]:
    """The entries of ``folder``, or none when it does not exist (any more: a clear may run beside)."""
    try:
        with os.scandir(folder) as it:
            return list(it)
    except (FileNotFoundError, NotADirectoryError):
        return []


def _role(child: os.DirEntry[str]) -> str:
    """What a kind folder's child is: ``"entry"``, ``"names"`` (a folder of keyed folders) or
    ``"empty"`` (a folder with nothing in it)."""
    if child.name.startswith(".") or not child.is_dir(follow_symlinks=False):
        return "entry"
    grandchildren = _children(Path(child.path))
    if not grandchildren:
        return "empty"
    return "names" if all(g.is_dir(follow_symlinks=False) for g in grandchildren) else "entry"


def _entry(kind: str, estimator: str | None, path: Path) -> CacheEntry | None:
    """The entry at ``path``, or None when it vanished while being read."""
    try:
        size_bytes, modified_s, is_link = _tree_stats(path)
    except FileNotFoundError:
        return None
    return CacheEntry(kind=kind, estimator=estimator, key=path.name, path=path, size_bytes=size_bytes,
                      modified_s=modified_s, is_link=is_link)


def _tree_stats(path: Path) -> tuple[int, float, bool]:
    """(bytes on disk, newest modification time in s, is a link) of ``path`` and all within it,
    links not followed.

    Raises:
        FileNotFoundError: ``path`` itself does not exist.
    """
    st = os.lstat(path)
    size_bytes, newest_s = _disk_bytes(st), st.st_mtime
    if path.is_dir() and not path.is_symlink():
        for folder, dirs, files in os.walk(path):  # os.walk follows no links and skips unreadable folders
            for name in dirs + files:
                try:
                    inner = os.lstat(os.path.join(folder, name))
                except FileNotFoundError:  # removed meanwhile, e.g. a writer's temporary file
                    continue
                size_bytes += _disk_bytes(inner)
                newest_s = max(newest_s, inner.st_mtime)
    return size_bytes, newest_s, path.is_symlink()


def _disk_bytes(st: os.stat_result) -> int:
    """Bytes a file takes on disk: its allocated blocks where the platform reports them."""
    blocks = getattr(st, "st_blocks", None)
    return st.st_size if blocks is None else blocks * 512
