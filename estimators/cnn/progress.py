"""Training progress on stderr: one bar over all epochs (ETA included) and a line per epoch.

Inside ``hmbench run`` / ``hmbench train`` progress goes through the run's own reporter
(``hmbench.reporter.Reporter``), so there is one live display; used on its own, training
draws its own transient rich bar, hidden when stderr is not a terminal.
"""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from hmbench.reporter import Reporter


class TrainingProgress:
    """What the trainer reports; the default reports nothing."""

    def start(self, epochs: int, samples_per_epoch: int, first_epoch: int) -> None:
        """Training of ``epochs`` epochs begins at ``first_epoch`` (0, or later when resuming)."""

    def advance(self, samples: int, loss: float) -> None:
        """``samples`` more train pairs went through an optimiser step; ``loss`` is their mean."""

    def epoch_done(self, epoch: int, epochs: int, train_loss: float, val_wme_deg: float | None, best: bool) -> None:
        """Epoch ``epoch`` (1-based) ended with this mean train loss and validation WME."""

    def message(self, text: str) -> None:
        """A line for the user."""

    def close(self) -> None:
        """Training is over (or was interrupted)."""


def _epoch_line(name: str, epoch: int, epochs: int, train_loss: float, val_wme_deg: float | None, best: bool) -> str:
    val = "no validation pairs" if val_wme_deg is None else f"validation WME {val_wme_deg:.2f}° per Δt"
    return f"{name} epoch {epoch}/{epochs}: train loss {train_loss:.4f}, {val}" + (" (best so far)" if best else "")


class ReporterProgress(TrainingProgress):
    """Progress through an ``hmbench.reporter.Reporter``: a "train" bar and a line per epoch."""

    def __init__(self, reporter: Reporter, estimator: str, dataset: str) -> None:
        self.reporter = reporter
        self.estimator = estimator
        self.dataset = dataset

    def start(self, epochs: int, samples_per_epoch: int, first_epoch: int) -> None:
        phase = f"train ({epochs} epochs" + (f", resumed after epoch {first_epoch})" if first_epoch else ")")
        self.reporter.job_started(self.estimator, self.dataset, phase, (epochs - first_epoch) * samples_per_epoch)

    def advance(self, samples: int, loss: float) -> None:
        self.reporter.advance(samples)

    def epoch_done(self, epoch: int, epochs: int, train_loss: float, val_wme_deg: float | None, best: bool) -> None:
        self.reporter.message(_epoch_line(self.estimator, epoch, epochs, train_loss, val_wme_deg, best))

    def message(self, text: str) -> None:
        self.reporter.message(text)


class RichProgress(TrainingProgress):
    """A transient rich bar on stderr: epoch, running loss, pairs and ETA over all epochs."""

    def __init__(self, name: str, console: Console | None = None) -> None:
        self.name = name
        self.console = console or Console(stderr=True)
        self.progress: Progress | None = None
        self.task: Any = None
        self.epoch = 0
        self.epochs = 0
        self._loss_sum = 0.0
        self._loss_n = 0

    def start(self, epochs: int, samples_per_epoch: int, first_epoch: int) -> None:
        self.epochs, self.epoch = epochs, first_epoch + 1
        self.progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                 TimeRemainingColumn(), console=self.console, transient=True,
                                 disable=not self.console.is_terminal)
        self.progress.start()
        self.task = self.progress.add_task(self._description(), total=(epochs - first_epoch) * samples_per_epoch)

    def _description(self) -> str:
        loss = f" loss {self._loss_sum / self._loss_n:.4f}" if self._loss_n else ""
        return f"train {self.name} epoch {self.epoch}/{self.epochs}{loss}"

    def advance(self, samples: int, loss: float) -> None:
        self._loss_sum += loss * samples
        self._loss_n += samples
        if self.progress is not None:
            self.progress.update(self.task, advance=samples, description=self._description())

    def epoch_done(self, epoch: int, epochs: int, train_loss: float, val_wme_deg: float | None, best: bool) -> None:
        self.epoch = epoch + 1
        self._loss_sum, self._loss_n = 0.0, 0
        self.message(_epoch_line(self.name, epoch, epochs, train_loss, val_wme_deg, best))

    def message(self, text: str) -> None:
        self.console.print(text, highlight=False, soft_wrap=True)

    def close(self) -> None:
        if self.progress is not None:
            self.progress.stop()
            self.progress = None
