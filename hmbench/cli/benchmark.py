"""``hmbench run`` (and ``--resume``) and ``hmbench train``: the benchmark itself and its trainings.

``run_new`` and ``resume_run`` are the bodies of ``run``; ``hmbench.run`` (``hmbench.api``)
calls them too, with parameters click has converted and checked as on the command line.
"""

from __future__ import annotations

import os
from datetime import datetime
from pathlib import Path
from typing import Any

import click
from rich.table import Table
from rich.text import Text

import hmbench
from hmbench.cli.options import (RUN_ONLY, RUN_OPTIONS, SHARED, given_arguments, given_options, make_plan, warn,
                                 with_options)
from hmbench.cli.output import RichReporter, err, out, progress
from hmbench.cli.report import write_run_figures
from hmbench.errors import HmbenchError, RunFailed


@click.command()
@with_options(RUN_ONLY)
@with_options(SHARED)
@with_options(RUN_OPTIONS)
def run(**params: Any) -> None:
    """Run estimators on datasets and score them the way the paper does.

    Learned estimators train on the train split first, unless their fitted state is in the
    cache (see ``hmbench train``) or ``--weights`` names a checkpoint. With ``--executor
    process`` or ``dask`` the test split is cut into shards that run in parallel; the
    predictions are the same as with ``local``. ``--resume RUN_DIR`` continues a run that
    was interrupted or had failed jobs.
    """
    ctx = click.get_current_context()
    resume_dir = params.pop("resume_dir")
    if resume_dir is not None:
        return resume_run(ctx, resume_dir)
    run_new(params, command=["hmbench", "run", *given_arguments(ctx)])


def resume_run(ctx: click.Context, run_dir: Path) -> None:
    """``run --resume RUN_DIR``: the recorded command again, in its own working directory."""
    from hmbench import results
    from hmbench.engine import resume

    given = [p.opts[0] for p in given_options(ctx) if p.name != "resume_dir"]
    if given:
        raise HmbenchError(f"--resume runs the recorded command; {', '.join(given)} cannot change it",
                           hint=f"hmbench run --resume {run_dir}")
    run_dir = run_dir.resolve()
    meta = results.read_meta(run_dir)
    args = resume.recorded_arguments(meta, run_dir / results.RUN_FILE)
    before = Path.cwd()
    recorded_cwd = meta.get("cwd")
    if recorded_cwd and Path(recorded_cwd).is_dir():  # relative paths in the command mean what they meant
        os.chdir(recorded_cwd)
    try:
        params = run.make_context("run", list(args)).params
        params.pop("resume_dir", None)
        params["out_dir"] = run_dir
        _run(params, resume=True, command=meta["command"])
    finally:
        os.chdir(before)


def default_run_dir() -> Path:
    """Where a run without ``--out`` writes: ``results/<timestamp>``."""
    return Path("results") / datetime.now().strftime("%Y%m%d-%H%M%S")


def run_new(params: dict[str, Any], command: list[str]) -> None:
    """The body of a new ``hmbench run``: ``params`` as the command's (consumed, ``resume_dir``
    left out); ``command`` is what run.json records."""
    _run(params, resume=False, command=command)


def _run(params: dict[str, Any], resume: bool, command: list[str]) -> None:
    """A new run, or a resumed one in ``out_dir``; ``command`` is what run.json records (a
    resumed run keeps its own)."""
    from hmbench import plugins, results
    from hmbench.engine import executors, preflight, runner
    from hmbench.engine.plan import check_shard_size
    from hmbench.results import leaderboard

    entries = plugins.estimator_registry().select(params.pop("estimators"))
    out_dir = params.pop("out_dir") or default_run_dir()
    executor, workers, scheduler = params.pop("executor"), params.pop("workers"), params.pop("scheduler")
    run_fields = {name: params.pop(name) for name in ("batch_size", "pair_cache_mb", "retries", "shard_size")}
    plan = make_plan(params, entries, out_dir=out_dir, command=command, resume=resume, executor=executor,
                     workers=workers, scheduler=scheduler, **run_fields)
    check_shard_size(plan)
    checked = preflight.check(plan, "run")  # everything named, opened and checked before a folder exists
    warn(checked)
    with executors.create(executor, workers, scheduler) as pool:
        where = "" if pool.in_process else f" on {executor} ({pool.workers} worker(s))"
        verb = "resuming" if resume else "->"
        err.print(f"hmbench {hmbench.__version__}: {len(entries)} estimator(s) x "
                  f"{len(plan.datasets)} dataset(s){where} {verb} {out_dir}", highlight=False)
        with progress() as bars:
            status, job_results = runner.run(plan, RichReporter(bars), pool, checked)
    meta = results.read_meta(out_dir)
    # leaderboard.md with the figures; without them when interrupted or when drawing failed
    if status == "interrupted" or not write_run_figures(out_dir):
        results.atomic_write_text(out_dir / "leaderboard.md", leaderboard.markdown_report(meta))
    for label in leaderboard.dataset_labels(meta):
        out.print(leaderboard.rich_table(meta, label))
    err.print(f"results: {out_dir / 'run.json'}, {out_dir / 'predictions.csv'}, {out_dir / 'leaderboard.md'}",
              highlight=False)
    failed = [f"{r.estimator} on {r.dataset}" for r in job_results if r.status in ("failed", "interrupted")]
    if status == "interrupted":
        raise RunFailed("run interrupted; finished jobs are saved",
                        hint=f"continue it with: hmbench run --resume {out_dir}")
    if failed:
        raise RunFailed(f"{len(failed)} job(s) failed: {', '.join(failed)}", hint=failed_hint(job_results, out_dir))


def failed_hint(job_results: list[Any], out_dir: Path) -> str:
    """Where the errors are, and ``--resume`` only when it can help (``resume.resumable``: a lost
    worker, memory that ran out), not for a failure that would repeat."""
    from hmbench.engine import resume

    again = resume.resumable(job_results)
    where = f"errors are recorded in {out_dir / 'run.json'}"
    if again:
        return (f"{where}; {len(again)} failed for a reason that can pass (a lost worker, memory): "
                f"hmbench run --resume {out_dir} runs the failed jobs again")
    return f"{where}; fix what they name and start a new run (a resume would fail them the same way)"


@click.command()
@click.argument("names")
@with_options(SHARED)
@with_options(RUN_OPTIONS)
def train(names: str, **params: Any) -> None:
    """Train learned estimators NAME[,NAME...] and cache their fitted state.

    ``hmbench run`` with the same datasets, protocol, --profile, --seed and --limit then
    uses the cached state instead of training. An interrupted training resumes from its
    last finished epoch.
    """
    from hmbench import plugins
    from hmbench.engine import fitting, preflight

    entries = plugins.estimator_registry().select(names)
    if params["train_on"] is not None:  # for train, the dataset to train on is --datasets' job
        ctx = click.get_current_context()
        if ctx.get_parameter_source("datasets") is not click.core.ParameterSource.DEFAULT:
            raise HmbenchError("give hmbench train --datasets or --train-on, not both: both name where to train",
                               hint=f"hmbench train {names} --datasets {params['train_on']}")
        params["datasets"], params["train_on"] = params["train_on"], None
    plan = make_plan(params, entries, out_dir=Path("."),
                     command=["hmbench", "train", names, *given_arguments(click.get_current_context())])
    checked = preflight.check(plan, "train")  # everything named, opened and checked before anything trains
    warn(checked)
    with progress() as bars:
        rows = fitting.train(plan, RichReporter(bars), checked)
    table = Table(title="hmbench train")
    for col in ("estimator", "dataset", "status", "cache", "fit s", "fitted state"):
        table.add_column(col)
    for r in rows:
        status = {"ok": "[green]ok[/]", "skipped": "[yellow]skipped[/]"}.get(r["status"], "[red]failed[/]")
        detail = r.get("fitted_dir") or r.get("error") or ""
        fit_s = f"{r['fit_s']:.1f}" if "fit_s" in r else ""
        table.add_row(r["estimator"], r["dataset"], status, r.get("fit_cache", ""), fit_s, Text(detail))
    out.print(table)
    failed = [r for r in rows if r["status"] == "failed"]
    for r in failed:
        err.print(f"[red]failed[/] {r['estimator']} on {r['dataset']}: {r['error']}", highlight=False, soft_wrap=True)
        if r.get("traceback"):
            err.print(r["traceback"], highlight=False, soft_wrap=True)
    if failed:
        hints = sorted({r["hint"] for r in failed if r.get("hint")})
        raise RunFailed(f"{len(failed)} training job(s) failed", hint="; ".join(hints) or None)
