"""``hmbench run --resume RUN_DIR``: what a resumed run may keep, and the checks before it starts.

A run is resumed with its own command (read back from run.json), in its own directory.
Jobs that finished (ok or skipped) are kept exactly as recorded, predictions and timing
included; failed and interrupted jobs, and jobs that never started, run now. Keeping a
job is only honest if nothing that made its numbers has changed, so ``check_unchanged``
refuses, before anything runs, when hmbench's version, a kept estimator's version or
configuration, or a dataset's fingerprint differ from what run.json recorded (the
datasets are those the preflight opened). ``resumable`` says which jobs of a finished run
a resume may help: interrupted ones, and failed ones whose failure can pass by itself.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import hmbench
from hmbench import results
from hmbench.dataset import Dataset
from hmbench.engine import options, seeds
from hmbench.engine.plan import RunPlan
from hmbench.errors import HmbenchError

#: Job statuses a resumed run keeps; the others run again.
KEPT_STATUSES = ("ok", "skipped")

_NEW_RUN = "start a new run with --out NEW_DIR (or rerun the same command without --resume to replace it)"


def kept_jobs(meta: dict[str, Any]) -> list[results.JobResult]:
    """The jobs of run.json ``meta`` that a resumed run keeps, in their recorded order."""
    jobs = [results.JobResult.from_json(job, f"run.json results[{i}]") for i, job in enumerate(meta["results"])]
    return [job for job in jobs if job.status in KEPT_STATUSES]


def recorded_arguments(meta: dict[str, Any], run_file: Path) -> list[str]:
    """The arguments of the ``hmbench run`` that wrote run.json (after ``hmbench run``).

    Raises:
        HmbenchError: run.json records no ``hmbench run`` command.
    """
    command = meta.get("command")
    if not (isinstance(command, list) and len(command) >= 2 and command[1] == "run"
            and all(isinstance(a, str) for a in command)):
        raise HmbenchError(f"{run_file}: 'command' is {command!r}, not an `hmbench run` command to resume",
                           hint="only directories written by `hmbench run` can be resumed")
    return command[2:]


def check_unchanged(plan: RunPlan, meta: dict[str, Any], run_file: Path, opened: Mapping[str, Dataset],
                    train_dataset: Dataset | None = None) -> None:
    """Refuse to resume when what made the kept jobs' numbers has changed.

    Args:
        plan: the resumed ``RunPlan`` (its estimators, datasets and options).
        meta: the run.json document being resumed; run_file: its path, for messages.
        opened: the plan's datasets by label, as the preflight opened them.
        train_dataset: the opened ``--train-on`` dataset, if the run has one.

    Raises:
        HmbenchError: hmbench's version, a kept job's estimator (gone, or another version or
            configuration) or a kept job's dataset fingerprint differs; the message names
            run.json and the field.
    """
    recorded = meta.get("hmbench_version")
    if recorded != hmbench.__version__:
        raise HmbenchError(f"{run_file} was written by hmbench {recorded}, this is hmbench {hmbench.__version__} "
                           f"('hmbench_version'): its finished jobs would mix two versions' numbers",
                           hint=f"resume it with hmbench {recorded}, or {_NEW_RUN}")
    kept = kept_jobs(meta)
    entries = {entry.name: entry for entry in plan.estimators}
    for name, seed in sorted({(job.estimator, job.seed) for job in kept if job.estimator_info is not None},
                             key=lambda k: (k[0], -1 if k[1] is None else k[1])):
        if name not in entries:
            raise HmbenchError(f"{run_file}: estimator {name!r} of a finished job is no longer installed",
                               hint=_NEW_RUN)
        built = options.construct_estimator(entries[name], seeds.plan_for(plan, seed).estimator_options)
        now = results.json_safe(built.describe())
        then = next(job.estimator_info for job in kept if job.estimator == name and job.seed == seed
                    and job.estimator_info)
        for field in ("version", "config"):
            if now.get(field) != then.get(field):
                raise HmbenchError(f"{run_file}: {name}'s {field} was {then.get(field)!r} ('estimator_info.{field}'), "
                                   f"and is {now.get(field)!r} now", hint=_NEW_RUN)
    trained = (meta.get("train_on") or {}).get("fingerprint")
    if trained is not None and train_dataset is not None and train_dataset.fingerprint() != trained:
        raise HmbenchError(f"{run_file}: the --train-on dataset's fingerprint was {trained} ('train_on.fingerprint') "
                           f"and is {train_dataset.fingerprint()} now", hint=_NEW_RUN)
    kept_labels = {job.dataset for job in kept}
    for label, dataset in opened.items():
        before = meta.get("datasets", {}).get(label, {}).get("fingerprint")
        if label not in kept_labels or before is None:
            continue
        if dataset.fingerprint() != before:
            raise HmbenchError(f"{run_file}: dataset {label}'s fingerprint was {before} "
                               f"('datasets.{label}.fingerprint') and is {dataset.fingerprint()} now: its data or "
                               "configuration changed", hint=_NEW_RUN)


def resumable(jobs: Sequence[results.JobResult]) -> list[results.JobResult]:
    """The jobs of a finished run that ``run --resume`` may do better: interrupted ones, and failed
    ones whose failure can pass by itself (``JobResult.retryable``). A job refused for bad input
    or failed by a bug would fail the same way again."""
    return [job for job in jobs if job.status == "interrupted" or (job.status == "failed" and job.retryable)]
