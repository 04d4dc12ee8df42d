"""``hmbench run`` (and ``--resume``) and ``hmbench train``: the benchmark itself and its trainings.

``run_new`` and ``resume_run`` are the bodies of ``run``; ``hmbench.run`` (``hmbench.api``)
calls them too, with parameters click has converted and checked as on the command line.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import click
from rich.table import Table
from rich.text import Text

import hmbench
from hmbench.cli import boards
from hmbench.cli.options import (
    RUN_ONLY,
    RUN_OPTIONS,
    SHARED,
    given_arguments,
    given_options,
    make_plan,
    warn,
    with_options,
)
from hmbench.cli.output import RichReporter, err, out, progress
from hmbench.cli.report import write_run_figures
from hmbench.errors import HmbenchError, RunFailed

#: Options about this invocation, not the run: run.json's command leaves them out, so --resume
#: never replays them (a resume may give --format anew).
_INVOCATION_ONLY = ("overwrite", "dry_run", "format")


@click.command()
@with_options(RUN_ONLY)
@with_options(SHARED)
@with_options(RUN_OPTIONS)
@boards.format_option("table", "the leaderboard after the run")
def run(**params: Any) -> None:
    """Run estimators on datasets and score them the way the paper does.

    Every estimator runs on each dataset's test split; the terminal shows one leaderboard
    per dataset, and the results folder (--out) holds run.json, predictions.csv and
    leaderboard.md. Learned estimators train on the train split first unless their fitted
    state is in the cache (see hmbench train) or --weights names a checkpoint; the run says
    which will train, and about how long that takes, before it starts. Everything given is
    checked before the results folder is made. With --executor process or dask the test
    split is cut into shards that run in parallel, with the same predictions.

    \b
    Examples:
      hmbench run -e zero,linreg,homography                  # the paper's baselines, synthetic lab
      hmbench run -e kornia-rotation -d synthetic:textured --out results/textured
      hmbench run --dry-run                                  # what `run` would train and run, and how long
      hmbench run --seeds 0,1,2 --ensemble                   # each learned estimator from three seeds
      hmbench run --resume results/textured                  # finish an interrupted run
    """
    ctx = click.get_current_context()
    resume_dir = params.pop("resume_dir")
    if resume_dir is not None:
        resume_run(ctx, resume_dir)
        return
    run_new(params, command=["hmbench", "run", *recorded_arguments(ctx)])


def recorded_arguments(ctx: click.Context) -> list[str]:
    """The arguments run.json records of this ``hmbench run`` (what ``--resume`` parses again)."""
    return given_arguments(ctx, leave_out=_INVOCATION_ONLY)


def resume_run(ctx: click.Context, run_dir: Path) -> Path:
    """``run --resume RUN_DIR``: the recorded command again, in its own working directory.

    Returns the run's folder (resolved).
    """
    from hmbench import results
    from hmbench.engine import resume

    given = [p.opts[0] for p in given_options(ctx) if p.name not in ("resume_dir", "format")]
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
        for name in ("resume_dir", "overwrite", "dry_run"):
            params.pop(name, None)
        params["out_dir"] = run_dir
        if ctx.get_parameter_source("format") is not click.core.ParameterSource.DEFAULT:
            params["format"] = ctx.params["format"]  # output only: it may change on a resume
        done = _run(params, resume=True, command=meta["command"])
        assert done is not None
        return done
    finally:
        os.chdir(before)


def run_new(params: dict[str, Any], command: list[str]) -> Path | None:
    """The body of a new ``hmbench run``: ``params`` as the command's (consumed, ``resume_dir``
    left out); ``command`` is what run.json records.

    Returns the run's folder (None for ``--dry-run``, which writes nothing).
    """
    return _run(params, resume=False, command=command)


def _run(params: dict[str, Any], resume: bool, command: list[str]) -> Path | None:
    """A new run, or a resumed one in ``out_dir``; ``command`` is what run.json records (a
    resumed run keeps its own). Returns the run's folder (None for a dry run)."""
    from hmbench import plugins, results
    from hmbench.cli.forecast import forecast_line, forecast_table
    from hmbench.engine import costs, executors, preflight, runner
    from hmbench.engine.plan import check_shard_size
    from hmbench.results import folders, leaderboard

    requested = params.pop("out_dir")
    overwrite, dry_run = params.pop("overwrite", False), params.pop("dry_run", False)
    if not resume and requested is not None and not dry_run:  # before anything slow: a wrong --out fails first
        folders.check_new_run_dir(requested, overwrite)
    entries = plugins.estimator_registry().select(params.pop("estimators"))
    output_format = params.pop("format")
    executor, workers, scheduler = params.pop("executor"), params.pop("workers"), params.pop("scheduler")
    run_fields = {name: params.pop(name) for name in ("batch_size", "pair_cache_mb", "retries", "shard_size")}
    plan = make_plan(params, entries, out_dir=requested or Path("results"), command=command, resume=resume,
                     executor=executor, workers=workers, scheduler=scheduler, **run_fields)
    check_shard_size(plan)
    checked = preflight.check(plan, "run")  # everything named, opened and checked before a folder exists
    warn(checked)
    plan = checked.applied(plan)
    forecast = costs.forecast(plan, checked)
    if dry_run:
        out.print(forecast_table(forecast))
        err.print(f"{forecast_line(forecast)}; nothing was run (--dry-run)", highlight=False, soft_wrap=True)
        return None
    if not resume:
        plan = dataclasses.replace(plan, out_dir=folders.new_run_dir(requested, overwrite))
    out_dir = plan.out_dir
    with executors.create(executor, workers, scheduler) as pool:
        where = "" if pool.in_process else f" on {executor} ({pool.workers} worker(s))"
        verb = "resuming" if resume else "->"
        err.print(f"hmbench {hmbench.__version__}: {len(entries)} estimator(s) x "
                  f"{len(plan.datasets)} dataset(s){where} {verb} {out_dir}", highlight=False)
        if forecast.trainings:
            err.print(f"{forecast_line(forecast)} (--dry-run shows the plan)", highlight=False, soft_wrap=True)
        with progress() as bars:
            status, job_results = runner.run(plan, RichReporter(bars), pool, checked)
    meta = results.read_meta(out_dir)
    # leaderboard.md with the figures; without them when interrupted or when drawing failed
    if status == "interrupted" or not write_run_figures(out_dir):
        results.atomic_write_text(out_dir / "leaderboard.md", leaderboard.markdown_report(meta))
    boards.show([(None, meta)], output_format, see_all=f"{out_dir / 'leaderboard.md'}, or hmbench report {out_dir}")
    err.print(f"results: {out_dir / 'run.json'}, {out_dir / 'predictions.csv'}, {out_dir / 'leaderboard.md'}",
              highlight=False)
    failed = [f"{r.estimator} on {r.dataset}" for r in job_results if r.status in ("failed", "interrupted")]
    if status == "interrupted":
        raise RunFailed("run interrupted; finished jobs are saved",
                        hint=f"continue it with: hmbench run --resume {out_dir}", run_dir=out_dir)
    if failed:
        raise RunFailed(f"{len(failed)} job(s) failed: {', '.join(failed)}", hint=failed_hint(job_results, out_dir),
                        run_dir=out_dir)
    return out_dir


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
    """Train learned estimators NAMES (comma-separated) and cache their fitted state.

    hmbench run (and predict --train-on) with the same datasets, protocol, --profile,
    --seed, --limit and training options then use the cached state instead of training.
    With --seeds, each learned estimator trains once per seed (as run --seeds will).
    An interrupted training resumes from its last finished epoch.

    \b
    Examples:
      hmbench train vgg-flow,flownet-only                      # on the synthetic lab's train split
      hmbench train vgg-flow --datasets synthetic:varied --speed-loss log
      hmbench train vgg-flow,flownet-only --seeds 0,1,2          # three seeds each, for run --seeds 0,1,2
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
    with_seeds = len(plan.seeds) > 1
    for col in ("estimator", *(("seed",) if with_seeds else ()), "dataset", "status", "cache", "fit s", "fitted state"):
        table.add_column(col)
    for r in rows:
        status = {"ok": "[green]ok[/]", "skipped": "[yellow]skipped[/]"}.get(r.status, "[red]failed[/]")
        detail = r.fitted_dir or r.error or ""
        fit_s = "" if r.fit_s is None else f"{r.fit_s:.1f}"
        seed = (("–" if r.seed is None else str(r.seed),) if with_seeds else ())
        table.add_row(r.estimator, *seed, r.dataset, status, r.fit_cache or "", fit_s, Text(detail))
    out.print(table)
    failed = [r for r in rows if r.status == "failed"]
    for r in failed:
        err.print(f"[red]failed[/] {r.estimator} on {r.dataset}: {r.error}", highlight=False, soft_wrap=True)
        if r.traceback:
            err.print(r.traceback, highlight=False, soft_wrap=True)
    if failed:
        hints = sorted({r.hint for r in failed if r.hint})
        raise RunFailed(f"{len(failed)} training job(s) failed", hint="; ".join(hints) or None)
