"""How the recording adapters report bad input: one error type, one wording, warnings on stderr.

Every message names the file, the row (a 1-based line number of the file, the header being
line 1) where there is one, and says what to do. Warnings go to the ``hmbench.datasets``
logger, which prints them on stderr as one line each even when logging is not configured.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from pathlib import Path

from hmbench.errors import HmbenchError

log = logging.getLogger("hmbench.datasets")


def where(path: str | Path, line: int | None = None) -> str:
    return f"{path}" if line is None else f"{path}, line {line}"


def fail(path: str | Path, problem: str, fix: str, line: int | None = None) -> HmbenchError:
    """An ``HmbenchError`` reading ``FILE[, line N]: problem`` with ``fix`` as its hint (raise it)."""
    return HmbenchError(f"{where(path, line)}: {problem}", hint=fix)


def warn(path: str | Path, problem: str, fix: str, line: int | None = None) -> None:
    """Warn ``FILE[, line N]: problem; fix`` on stderr."""
    note(f"{where(path, line)}: {problem}; {fix}")


def note(message: str) -> None:
    """Warn ``message`` on stderr."""
    log.warning("warning: %s", message)


def lines(rows: Iterable[int], limit: int = 5) -> str:
    """``"lines 3, 8, 9 and 4 more"`` for a sequence of line numbers."""
    rows = [int(r) for r in rows]
    head = ", ".join(str(r) for r in rows[:limit])
    more = f" and {len(rows) - limit} more" if len(rows) > limit else ""
    return f"line{'s' if len(rows) > 1 else ''} {head}{more}"
