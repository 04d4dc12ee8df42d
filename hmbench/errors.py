"""The one exception type for errors a user can cause, and its hint."""

from __future__ import annotations

from pathlib import Path


class HmbenchError(Exception):
    """An error the user can fix: a bad path, an unknown name, a malformed file.

    The CLI prints ``str(error)`` as one line, then ``hint`` (if any), and exits with
    ``exit_code`` (2 for usage errors). Anything else that escapes is a bug and keeps its
    traceback. The Python API raises ``with_hint()``'s copy, whose message carries the hint.
    """

    exit_code = 2

    def __init__(self, message: str, *, hint: str | None = None):
        super().__init__(message)
        self.hint = hint

    def with_hint(self) -> HmbenchError:
        """The same error with the hint at the end of its message (for callers that see only ``str``)."""
        if not self.hint:
            return self
        copy = type(self).__new__(type(self))
        copy.__dict__.update(self.__dict__)
        copy.args = (f"{self} (hint: {self.hint})",)
        return copy


class RunFailed(HmbenchError):
    """A run finished but at least one estimator x dataset job failed, or it was interrupted (exit 1).

    ``run_dir``: the run's folder, which holds every job that finished.
    """

    exit_code = 1

    def __init__(self, message: str, *, hint: str | None = None, run_dir: Path | None = None):
        super().__init__(message, hint=hint)
        self.run_dir = run_dir
