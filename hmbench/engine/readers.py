"""Which dataset reads what the user named: a registered ``NAME[:ARG]``, or a PATH its files identify.

One rule for ``hmbench run -d``, ``--train-on`` and ``hmbench predict``: a registered name
(or alias) comes first, so ``-d synthetic`` is the dataset even beside a file called
``synthetic``; otherwise an existing path is read by the dataset whose
``Dataset.opens(path)`` answers highest (a GoPro MP4 or a recording directory by their own
metadata, any other video or frames folder by the generic reader).
"""

from __future__ import annotations

import difflib
from pathlib import Path
from typing import Any

from hmbench.errors import HmbenchError
from hmbench.registry import Entry, Registry

#: What a PATH may be, for messages.
KINDS = ("a video file, a folder of frames (with frames.csv, or --fps), a recording directory "
         "(with recording.json) or a GoPro MP4")


def reader_of(path: Path, registry: Registry, text: str | None = None) -> Entry:
    """The dataset whose ``opens(path)`` answers highest.

    Args:
        path: an existing file or folder.
        registry: the datasets to ask.
        text: how the user wrote it, for messages (default: the path).

    Raises:
        HmbenchError: no dataset reads it, or two read it equally well.
    """
    text = text or str(path)
    scores: dict[str, int] = {}
    for name in registry.names():
        opens = getattr(_load(registry.entries[name]), "opens", None)
        try:
            scores[name] = int(opens(path)) if callable(opens) else 0
        except OSError:  # an unreadable file is opened by no one; the error below says so
            scores[name] = 0
    best = max(scores.values(), default=0)
    chosen = [name for name, score in scores.items() if score == best]
    if best <= 0:
        raise HmbenchError(f"{text}: no dataset reads this",
                           hint=f"give {KINDS}; or name the dataset as NAME:PATH (see hmbench list)")
    if len(chosen) > 1:
        raise HmbenchError(f"{text} is read equally well by {' and '.join(chosen)}",
                           hint=f"name one: {chosen[0]}:{text}")
    return registry.get(chosen[0])


def resolve(name: str, arg: str | None, registry: Registry, flag: str = "--datasets") -> tuple[Entry, str | None]:
    """``(entry, ARG)`` for one ``NAME[:ARG]`` of ``flag``: the registered NAME, else the PATH
    ``NAME[:ARG]`` read by the dataset that opens it (the path as that dataset's ARG).

    Raises:
        HmbenchError: neither a registered name nor an existing path (with the closest name),
            or a path no dataset reads.
    """
    text = name if arg is None else f"{name}:{arg}"
    if name in registry.entries or name in registry.alias_to_name or name in registry.collisions:
        return registry.get(name), arg
    path = Path(text).expanduser()
    if path.exists():
        try:
            return reader_of(path, registry, text), text
        except HmbenchError as exc:
            raise HmbenchError(f"{flag} {exc}", hint=exc.hint) from None
    if looks_like_path(text):
        close = difflib.get_close_matches(name, registry.names(), n=1)
        raise HmbenchError(f"{flag} {text}: no dataset is called so, and nothing exists at {path}",
                           hint=(f"did you mean {close[0]!r}? " if close else "") +
                           f"give a dataset name (hmbench list) or the path of {KINDS}")
    return registry.get(name), arg  # an unknown name: "did you mean" and the valid names


def looks_like_path(text: str) -> bool:
    """Whether ``text`` was meant as a file or folder rather than a dataset name."""
    return any(c in text for c in "/\\") or Path(text).suffix != "" or text.startswith(("~", "."))


def _load(entry: Entry) -> Any:
    try:
        return entry.load()
    except Exception:  # a broken plugin opens nothing; `hmbench plugins` shows its error
        return None
