"""What the numbers of a run depend on: library versions, the machine, threads, the git commit.

``environment()`` is recorded in every run.json (and again for each resumption), so a
leaderboard says where its timings come from and ``hmbench compare`` can warn when two runs
were made on different machines or libraries.
"""

from __future__ import annotations

import importlib
import os
import platform
import socket
import subprocess
from pathlib import Path
from typing import Any

import hmbench
from hmbench import threads

#: Modules whose versions ``environment()`` records, by the name it records them under.
_LIBRARIES = {"torch": "torch", "kornia": "kornia", "opencv": "cv2", "numpy": "numpy", "pandas": "pandas"}


def environment(cwd: Path | None = None) -> dict[str, Any]:
    """What the numbers of a run depend on: versions, machine, threads, git commit.

    Missing libraries, an unreadable /proc/cpuinfo or a directory outside git give None
    for the affected fields; this never raises.

    Args:
        cwd: the directory whose git repository is recorded (default: the working directory).
    """
    modules = {label: _try_import(name) for label, name in _LIBRARIES.items()}
    versions = {"hmbench": hmbench.__version__, "python": platform.python_version(),
                **{label: getattr(module, "__version__", None) for label, module in modules.items()}}
    commit = _git(["rev-parse", "HEAD"], cwd)
    status = _git(["status", "--porcelain", "--untracked-files=no"], cwd) if commit else None
    return {
        "versions": versions,
        "platform": platform.platform(),
        "cpu_model": cpu_model(),
        "logical_cpus": os.cpu_count(),
        **threads.counts(),
        "hostname": socket.gethostname(),
        "git_commit": commit,
        "git_dirty": None if status is None else bool(status),
    }


def _try_import(module: str) -> Any:
    try:
        return importlib.import_module(module)
    except ImportError:
        return None


def cpu_model() -> str | None:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("model name", "Hardware", "Processor") and value.strip():
                return value.strip()
    except OSError:
        pass
    return platform.processor() or None


def _git(args: list[str], cwd: Path | None) -> str | None:
    """stdout of a git command, stripped, or None when git or the repository is missing."""
    try:
        proc = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return proc.stdout.strip() if proc.returncode == 0 else None
