"""What the engine tells the user as it goes: the ``Reporter`` every run, training and prediction takes.

The engine calls these methods; the command line supplies a rich implementation
(``hmbench.cli.output.RichReporter``), and this base class, whose methods do nothing, is the
silent default. A learned estimator's ``prepare_fit`` receives the run's reporter, to show
its training progress through it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the contract names the record it is handed, not the layer that makes it
    from hmbench.results.store import JobResult


class Reporter:
    """Progress and messages of a run; every method may be called any number of times.

    ``job_started`` begins a phase (``"fit"`` or ``"estimate"``) of one estimator on one
    dataset, with ``total`` items when known; ``advance`` counts items of it; ``tasks_done``
    says how many of a job's tasks finished; ``job_finished`` hands over the job's result;
    ``message`` is one line for the user.
    """

    def job_started(self, estimator: str, dataset: str, phase: str, total: int | None) -> None: ...
    def advance(self, n: int) -> None: ...
    def tasks_done(self, done: int, total: int) -> None: ...
    def job_finished(self, result: JobResult) -> None: ...
    def message(self, text: str) -> None: ...
