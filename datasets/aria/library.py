"""projectaria-tools, imported on first use, and its console log kept off hmbench's stderr.

The library is an optional extra (``pip install 'hmbench[aria]'``): nothing here imports it
at module level, so ``hmbench list`` and every other dataset work without it, and ``aria:``
fails with one line saying what to install.

The library's C++ core prints INFO lines (in colour) to file descriptor 2 every time a VRS
file opens, and offers no switch to silence them. ``open_vrs`` therefore points descriptor 2
at a temporary file while it opens one, and keeps what was printed: an open that fails
reports the library's own ERROR line in its message.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from hmbench.errors import HmbenchError
from hmbench_datasets.recording.problems import fail

log = logging.getLogger("hmbench.datasets")

INSTALL = "pip install 'hmbench[aria]'"
INSTALL_HINT = ("or the reader alone, without the library's viewers and notebooks (about 1.2 GB): "
                "pip install --no-deps projectaria-tools (numpy is all it needs); `make setup` does that")

_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def aria() -> SimpleNamespace:
    """The projectaria-tools modules hmbench uses: ``data_provider``, ``calibration``, ``StreamId``, ``TimeDomain``.

    Raises:
        HmbenchError: projectaria-tools is not installed (or does not import).
    """
    try:
        from projectaria_tools.core import calibration, data_provider
        from projectaria_tools.core.sensor_data import TimeDomain
        from projectaria_tools.core.stream_id import StreamId
    except ImportError as exc:
        raise HmbenchError(f"aria: reading Project Aria VRS files needs projectaria-tools: {INSTALL} ({exc})",
                           hint=INSTALL_HINT) from None
    return SimpleNamespace(data_provider=data_provider, calibration=calibration, StreamId=StreamId,
                           TimeDomain=TimeDomain)


@contextlib.contextmanager
def captured_stderr() -> Iterator[SimpleNamespace]:
    """Send file descriptor 2 to a temporary file for the block; ``.text`` holds what was written.

    Descriptor 2 is the process's, so anything another thread prints meanwhile is captured
    too; the block should be short (opening a file). Where descriptor 2 cannot be
    redirected, the block runs with it as it is.
    """
    out = SimpleNamespace(text="")
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):
        yield out
        return
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield out
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            out.text = _ANSI.sub("", sink.read().decode("utf-8", errors="replace"))


def library_errors(text: str) -> list[str]:
    """The ERROR lines of the library's log ``text``, without their ``[Logger][ERROR]:`` prefix."""
    lines = []
    for line in text.splitlines():
        _, sep, message = line.partition("[ERROR]:")
        if sep:
            lines.append(message.strip())
    return lines


def open_vrs(path: Path) -> Any:
    """A ``VrsDataProvider`` for ``path``, opened with the library's log captured.

    Raises:
        HmbenchError: projectaria-tools missing, or the file is not a readable VRS file.
    """
    lib = aria()
    with captured_stderr() as printed:
        provider = lib.data_provider.create_vrs_data_provider(str(path))
    if printed.text:
        log.debug("projectaria-tools opening %s:\n%s", path, printed.text.rstrip())
    if provider is None:
        why = library_errors(printed.text)
        raise fail(path, "projectaria-tools cannot open it as a VRS file"
                   + (f" ({why[0]})" if why else ""),
                   "give a Project Aria recording (.vrs) as its dataset ships it; re-download it if it was cut short")
    return provider
