"""Everything a plan names, checked before anything runs: estimators, their options, datasets, files.

``check(plan)`` is what ``hmbench run``, ``train``, ``predict`` and the Python API do before a
results folder, a cache entry or a CSV is written:

- every selected estimator is imported (a broken plugin is named) and its options are held
  against what it declares (``options.check``: "did you mean", values converted and
  range-checked);
- every dataset of the plan and ``--train-on``'s is constructed once (its ARG parsed
  against what the dataset declares) and its ``Dataset.check`` hook opens its files far
  enough to know they are readable; the split the command reads must have pairs.

Each problem is one ``HmbenchError`` (exit 2) naming the spec, the field and the fix. The
datasets it opened are handed on (``Checked.datasets``), so the run does not open them again.
A dataset that fails later anyway (a frame damaged halfway) still fails only its jobs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field

from hmbench.dataset import PREDICT_SPLIT, TEST_SPLIT, TRAIN_SPLIT, Dataset, dataset_label
from hmbench.engine import options, seeds
from hmbench.engine.plan import RunPlan
from hmbench.errors import HmbenchError
from hmbench.protocol import Protocol
from hmbench.registry import Entry
from hmbench.reporter import Reporter

#: The splits a command reads from ``plan.datasets``: ``run`` scores the test split, ``train``
#: fits on the train split (a dataset without one is skipped there, as before), ``predict``
#: reads every pair.
READS = {"run": TEST_SPLIT, "train": None, "predict": PREDICT_SPLIT}


@dataclass
class Checked:
    """What the preflight found: the plan's options converted, the datasets it opened.

    Attributes:
        estimator_options: the plan's ``estimator_options``, converted to the declared types
            (what the run builds its estimators with: ``applied``).
        datasets: every dataset of ``plan.datasets``, opened and checked, by label.
        train_dataset: ``--train-on``'s dataset, opened and checked (None without it).
        warnings: what could not be checked (an estimator that declares no options).
        notices: what the user should know before anything trains (``seeds.notices``: the
            estimators ``--seeds`` does not reach, which run once).
    """

    estimator_options: options.Options
    datasets: dict[str, Dataset] = field(default_factory=dict)
    train_dataset: Dataset | None = None
    warnings: list[str] = field(default_factory=list)
    notices: list[str] = field(default_factory=list)

    def applied(self, plan: RunPlan) -> RunPlan:
        """``plan`` (as it is now: its ``out_dir`` may have been chosen since) with the checked options."""
        return dataclasses.replace(plan, estimator_options=self.estimator_options)


def check(plan: RunPlan, command: str = "run", reporter: Reporter | None = None,
          named: Mapping[str, str] | None = None) -> Checked:
    """Check everything ``plan`` names, for ``command`` (``"run"``, ``"train"`` or ``"predict"``).

    Args:
        plan: the plan to check; it is not changed.
        command: which split of ``plan.datasets`` must have pairs (``READS``).
        reporter: gets the warnings as messages too.
        named: how the user wrote each dataset, by label, for messages (predict's PATHs);
            default ``--datasets LABEL``.

    Raises:
        HmbenchError: the first problem, naming the spec, the field and the fix.
    """
    seeds.check_plan(plan)
    checked_options, warnings = options.check(plan.estimators, plan.estimator_options)
    result = Checked(checked_options, warnings=warnings, notices=seeds.notices(plan, seeds.job_specs(plan)))
    for text in warnings:
        if reporter is not None:
            reporter.message(f"warning: {text}")
    if plan.train_on is not None:
        entry, arg = plan.train_on
        dataset = open_checked(entry, arg, plan.protocol, f"--train-on {dataset_label(entry.name, arg)}")
        if TRAIN_SPLIT not in dataset.splits:
            raise HmbenchError(f"--train-on {dataset.label} has no {TRAIN_SPLIT} split to train on",
                               hint="name a dataset with training data, e.g. --train-on synthetic")
        result.train_dataset = dataset
    split = READS[command]
    for entry, arg in plan.datasets:
        label = dataset_label(entry.name, arg)
        if label in result.datasets:
            continue
        where = (named or {}).get(label) or f"--datasets {label}"
        dataset = open_checked(entry, arg, plan.protocol, where)
        if split is not None:
            _check_split(dataset, split, plan.protocol, plan.limit, where)
        result.datasets[label] = dataset
    return result


def open_checked(entry: Entry, arg: str | None, protocol: Protocol, where: str) -> Dataset:
    """``entry``'s dataset constructed from ``arg`` and checked (``Dataset.check``).

    Raises:
        HmbenchError: its own error, prefixed with ``where`` (how the user named it); any
            other exception as one, with its type.
    """
    try:
        dataset: Dataset = entry.load()(arg)
        hook = getattr(dataset, "check", None)
        if callable(hook):
            hook(protocol)
    except HmbenchError as exc:  # named as the user gave it, unless the message starts so already
        raise HmbenchError(str(exc) if str(exc).startswith(where) else f"{where}: {exc}", hint=exc.hint) from exc
    except Exception as exc:  # a dataset plugin's own failure, named as the user gave it
        raise HmbenchError(f"{where} cannot be opened: {type(exc).__name__}: {exc}",
                           hint=f"check the path and options (dataset {entry.name}, plugin {entry.plugin})") from exc
    return dataset


def _check_split(dataset: Dataset, split: str, protocol: Protocol, limit: int | None, where: str) -> None:
    """The split ``split`` of ``dataset`` has pairs under ``protocol`` (when the dataset can count them)."""
    if split != PREDICT_SPLIT and split not in dataset.splits:
        raise HmbenchError(f"{where} has no {split} split to score (its splits: {', '.join(dataset.splits) or 'none'})",
                           hint="give a dataset with ground truth; footage without a sensor is for "
                                "hmbench predict PATH")
    try:
        count = dataset.count(split, protocol, limit)
    except HmbenchError as exc:
        raise HmbenchError(f"{where}: {exc}", hint=exc.hint) from exc
    if count == 0:
        raise HmbenchError(f"{where} has no {split} pairs {protocol.frame_step} frames apart",
                           hint="use a smaller --frame-step, or longer footage")
