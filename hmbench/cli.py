"""The ``hmbench`` command line: the group, ``run``, ``train``, ``list`` and ``plugins``.

``report`` and ``compare`` are in ``cli_results``, ``cache`` in ``cli_cache``, ``predict`` in
``cli_predict``; plugins add their own commands (``hookspecs.register_commands``) and run
options. Data (tables, JSON) goes to stdout; progress and messages to stderr
(``cli_output``). User errors print one line plus a hint and exit 2; a run with a failed
job exits 1.
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime
from pathlib import Path
from typing import Any

import click
from rich.table import Table
from rich.text import Text

import hmbench
from hmbench.cli_output import RichReporter, err, out, print_rows, progress
from hmbench.cli_results import write_run_figures
from hmbench.errors import HmbenchError, RunFailed
from hmbench.protocol import from_command_line


class _CLIGroup(click.Group):
    """Turns HmbenchError into one clear line, a hint and the error's exit code."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except HmbenchError as exc:
            err.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
            if exc.hint:
                err.print(f"[bold]hint:[/] {exc.hint}", highlight=False, soft_wrap=True)
            ctx.exit(exc.exit_code)


@click.group(cls=_CLIGroup)
@click.version_option(hmbench.__version__, prog_name="hmbench")
def main() -> None:
    """Benchmark head-motion estimators on egocentric video."""


def _plugin_run_options() -> list[Any]:
    """The run options plugins registered (``hookspecs.register_run_options``); they must not
    take the flags of ``run`` or ``train`` themselves."""
    from hmbench import plugins

    own = {opt for command in (_RUN_ONLY, _SHARED) for decorator in command for opt in decorator.flags}
    return plugins.run_options(reserved=own)


class _Option:
    """A click option kept as data, so ``run`` and ``train`` declare shared options once and
    plugin options can be checked against them."""

    def __init__(self, *decls: str, **attrs: Any):
        self.decls, self.attrs = decls, attrs
        self.flags = [d for d in decls if d.startswith("-")]

    def __call__(self, fn: Any) -> Any:
        return click.option(*self.decls, **self.attrs)(fn)


#: Options ``run`` and ``train`` share: what the plan is made of.
_SHARED = (
    _Option("--datasets", "-d", multiple=True, default=("synthetic",), show_default=True,
            help="comma-separated NAME[:ARG]; repeat -d for more (-d a -d b is -d a,b)"),
    _Option("--limit", type=click.IntRange(min=1), default=None,
            help="at most N pairs per split (quick runs; part of the trained state's cache key)"),
    _Option("--seed", type=int, default=0, show_default=True, help="seed of the estimators (and of run's bootstrap)"),
    _Option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True),
    _Option("--frame-step", type=click.IntRange(min=1), default=5, show_default=True, help="Δt in frames"),
    _Option("--resolution", default="128x128", show_default=True, help="WIDTHxHEIGHT frames are resized to"),
    _Option("--profile", default=None, metavar="NAME",
            help="training profile of the learned estimators that take one (see their docs)  "
                 "[default: each estimator's own]"),
    _Option("--option", "estimator_option", multiple=True, metavar="NAME.KEY=VALUE",
            help="an option for one estimator, e.g. kornia-rotation.assume_hfov_deg=70 (repeatable; "
                 "VALUE is read as JSON when it parses, else as text)"),
    _Option("--threads", type=click.IntRange(min=1), default=None, metavar="N",
            help="threads for torch, OpenCV and hmbench's own pool together  [default: the CPU cores]"),
    _Option("--train-on", default=None, metavar="NAME[:ARG]",
            help="learned estimators train on this dataset's train split, then are scored on each --datasets "
                 "test split (e.g. --train-on synthetic -d gopro:clip.mp4)  [default: each dataset its own]"),
)
#: Options of ``run`` alone.
_RUN_ONLY = (
    _Option("--estimators", "-e", default="all", show_default=True, help="all, or comma-separated names"),
    _Option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
            help="results directory [default: results/<timestamp>]"),
    _Option("--weights", multiple=True, metavar="[NAME=]PATH",
            help="use this checkpoint instead of training; NAME=PATH for one estimator (repeatable)"),
    _Option("--batch-size", type=click.IntRange(min=1), default=64, show_default=True),
    _Option("--pair-cache-mb", type=click.IntRange(min=0), default=2048, show_default=True,
            help="MB: keep a test split this small in memory after the first estimator, and up to as much of the flows the estimators share (0: stream every time, share nothing)"),
    _Option("--executor", type=click.Choice(["local", "process", "dask"]), default="local", show_default=True,
            help="where the estimate tasks run: this process, a local process pool, or a Dask cluster"),
    _Option("--workers", type=click.IntRange(min=1), default=None,
            help="processes for --executor process or dask --scheduler local  [default: CPU cores]"),
    _Option("--scheduler", default=None, metavar="ADDRESS",
            help="--executor dask: a running scheduler (tcp://HOST:8786), or local for a LocalCluster"),
    _Option("--retries", type=click.IntRange(min=0), default=None,
            help="tries after a task fails before it is recorded as failed  [default: 2; 0 on local]"),
    _Option("--shard-size", type=click.IntRange(min=1), default=None, metavar="PAIRS",
            help="pairs per task, a multiple of --batch-size  [default: whole split on local, "
                 "about 4 tasks per worker otherwise]"),
    _Option("--resume", "resume_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
            metavar="RUN_DIR", help="finish an interrupted or partly failed run with its own command: finished "
                                    "jobs are kept, the rest run (give no other option)"),
)
_RUN_OPTIONS = _plugin_run_options()


def _with(options: Any) -> Any:
    """A decorator adding ``options`` (``_Option``s, or plugins' ``RunOption``s) to a command."""
    def decorate(fn: Any) -> Any:
        for option in reversed(list(options)):
            if isinstance(option, _Option):
                fn = option(fn)
            else:
                kind = click.Path(exists=True, dir_okay=False) if option.path else str
                fn = click.option(option.flag, option.keyword, type=kind, default=None, metavar=option.metavar,
                                  help=f"{option.help} (plugin {option.plugin})")(fn)
        return fn
    return decorate


def _plan(params: dict[str, Any], entries: list[Any], datasets: list[tuple[Any, str | None]] | None = None,
          **run_fields: Any) -> Any:
    """The ``RunPlan`` of ``run``/``train``/``predict`` from the shared options in ``params``
    (consumed), for the selected estimator ``entries``; ``run_fields`` are the run's own
    fields. ``datasets``: (entry, ARG) pairs for a command without ``--datasets`` (predict's PATHs)."""
    from hmbench import options, runner
    from hmbench import threads as budget

    device = params.pop("device")
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise HmbenchError("--device cuda was given but torch sees no CUDA device",
                               hint="install a CUDA build of torch, or use --device cpu")
    protocol = from_command_line(params.pop("frame_step"), params.pop("resolution"))
    seed, threads, train_on = params.pop("seed"), params.pop("threads"), params.pop("train_on")
    if train_on is not None:
        trains = _dataset_entries(train_on)
        if len(trains) != 1:
            raise HmbenchError(f"--train-on {train_on} names {len(trains)} datasets; training uses one",
                               hint="e.g. --train-on synthetic")
        run_fields["train_on"] = trains[0]
    estimator_options = options.from_command_line(
        entries, seed=seed, profile=params.pop("profile"), named=params.pop("estimator_option"),
        weights=params.pop("weights", ()), shared={o.keyword: params.pop(o.keyword) for o in _RUN_OPTIONS})
    if datasets is None:
        datasets = _dataset_entries(params.pop("datasets"))
    return runner.RunPlan(estimators=entries, datasets=datasets, protocol=protocol,
                          limit=params.pop("limit"), seed=seed, device=device, estimator_options=estimator_options,
                          threads=budget.usable_cores() if threads is None else threads, **run_fields)


def _dataset_entries(datasets: str | Sequence[str]) -> list[tuple[Any, str | None]]:
    """``--datasets NAME[:ARG],...`` (once or repeated) -> (registry entry, ARG) per dataset;
    unknown names fail here."""
    from hmbench import plugins, runner

    if not isinstance(datasets, str):  # -d given several times: each adds its datasets
        datasets = ",".join(datasets)
    registry = plugins.dataset_registry()
    return [(registry.get(name), arg) for name, arg in runner.parse_dataset_specs(datasets)]


@main.command()
@_with(_RUN_ONLY)
@_with(_SHARED)
@_with(_RUN_OPTIONS)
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
        return _resume(ctx, resume_dir)
    _run(params, resume=False, command=["hmbench", "run", *_given_arguments(ctx)])


def _given_options(ctx: click.Context) -> list[click.Option]:
    """The options of this command the user gave (not left at their defaults)."""
    return [p for p in ctx.command.params if isinstance(p, click.Option)
            and ctx.get_parameter_source(p.name) is not click.core.ParameterSource.DEFAULT]


def _given_arguments(ctx: click.Context) -> list[str]:
    """The options the user gave this command, as arguments that reproduce it (what run.json
    records, and ``--resume`` parses again; sys.argv is not the command when called from Python)."""
    args: list[str] = []
    for param in _given_options(ctx):
        value = ctx.params[param.name]
        if param.is_flag:
            args += [param.opts[0]] if value else list(param.secondary_opts[:1])
        elif param.multiple:
            args += [a for v in value for a in (param.opts[0], str(v))]
        elif value is not None:
            args += [param.opts[0], str(value)]
    return args


def _resume(ctx: click.Context, run_dir: Path) -> None:
    """``run --resume RUN_DIR``: the recorded command again, in its own working directory."""
    import os

    from hmbench import results, resume

    given = [p.opts[0] for p in _given_options(ctx) if p.name != "resume_dir"]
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


def _run(params: dict[str, Any], resume: bool, command: list[str]) -> None:
    """The body of ``hmbench run`` (a new run, or a resumed one in ``out_dir``); ``command``
    is what run.json records (a resumed run keeps its own)."""
    from hmbench import executors, leaderboard, plugins, results, runner

    entries = plugins.estimator_registry().select(params.pop("estimators"))
    out_dir = params.pop("out_dir") or default_run_dir()
    executor, workers, scheduler = params.pop("executor"), params.pop("workers"), params.pop("scheduler")
    run_fields = {name: params.pop(name) for name in ("batch_size", "pair_cache_mb", "retries", "shard_size")}
    plan = _plan(params, entries, out_dir=out_dir, command=command, resume=resume, executor=executor,
                 workers=workers, scheduler=scheduler, **run_fields)
    runner.check_shard_size(plan)
    with executors.create(executor, workers, scheduler) as pool:
        where = "" if pool.in_process else f" on {executor} ({pool.workers} worker(s))"
        verb = "resuming" if resume else "->"
        err.print(f"hmbench {hmbench.__version__}: {len(entries)} estimator(s) x "
                  f"{len(plan.datasets)} dataset(s){where} {verb} {out_dir}", highlight=False)
        with progress() as bars:
            status, job_results = runner.run(plan, RichReporter(bars), pool)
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
        raise RunFailed(f"{len(failed)} job(s) failed: {', '.join(failed)}",
                        hint=f"errors are recorded in {out_dir / 'run.json'}; after a fix, "
                             f"hmbench run --resume {out_dir} runs only those")


@main.command()
@click.argument("names")
@_with(_SHARED)
@_with(_RUN_OPTIONS)
def train(names: str, **params: Any) -> None:
    """Train learned estimators NAME[,NAME...] and cache their fitted state.

    ``hmbench run`` with the same datasets, protocol, --profile, --seed and --limit then
    uses the cached state instead of training. An interrupted training resumes from its
    last finished epoch.
    """
    from hmbench import fitting, plugins

    entries = plugins.estimator_registry().select(names)
    if params["train_on"] is not None:  # for train, the dataset to train on is --datasets' job
        ctx = click.get_current_context()
        if ctx.get_parameter_source("datasets") is not click.core.ParameterSource.DEFAULT:
            raise HmbenchError("give hmbench train --datasets or --train-on, not both: both name where to train",
                               hint=f"hmbench train {names} --datasets {params['train_on']}")
        params["datasets"], params["train_on"] = params["train_on"], None
    plan = _plan(params, entries, out_dir=Path("."),
                 command=["hmbench", "train", names, *_given_arguments(click.get_current_context())])
    with progress() as bars:
        rows = fitting.train(plan, RichReporter(bars))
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


@main.command("list")
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
def list_(as_json: bool) -> None:
    """List the registered estimators and datasets with their plugin and needs."""
    from hmbench import plugins

    rows = []
    for kind, registry in (("estimator", plugins.estimator_registry()), ("dataset", plugins.dataset_registry())):
        for name in registry.names():
            entry = registry.entries[name]
            needs = entry.needs if kind == "estimator" else frozenset()
            rows.append({"kind": kind, "name": name, "aliases": list(entry.aliases), "plugin": entry.plugin,
                         "needs": None if needs is None else sorted(needs), "summary": entry.summary,
                         "conflict": registry.collisions.get(name)})
    def cells(r: dict[str, Any]) -> list[str]:
        needs = "?" if r["needs"] is None else (", ".join(r["needs"]) or "-")
        name = r["name"] + (f" ({', '.join(r['aliases'])})" if r["aliases"] else "")
        if r["conflict"]:
            name += f" [red]conflict: {', '.join(r['conflict'])}[/]"
        return [r["kind"], name, r["plugin"], needs, r["summary"]]

    print_rows(rows, as_json, "hmbench estimators and datasets", ("kind", "name", "plugin", "needs", "summary"), cells)
    _warn_broken_plugins()


def _warn_broken_plugins() -> None:
    from hmbench import plugins

    for info in plugins.plugin_infos():
        if info.error:
            err.print(f"[yellow]warning:[/] plugin {info.name} ({info.distribution}) failed: {info.error}",
                      highlight=False, soft_wrap=True)


@main.command("plugins")
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
def plugins_(as_json: bool) -> None:
    """List the installed plugins, with the error of any that failed to load."""
    from hmbench import plugins

    infos = plugins.plugin_infos()
    # Building the registries runs each plugin's hooks, which records hook errors too.
    plugins.estimator_registry()
    plugins.dataset_registry()
    rows = [{"name": i.name, "distribution": i.distribution, "module": i.module, "hooks": list(i.hooks),
             "builtin": i.builtin, "error": i.error} for i in infos]
    def cells(r: dict[str, Any]) -> list[str]:
        status = f"[red]failed: {r['error']}[/]" if r["error"] else "[green]loaded[/]"
        return [r["name"], r["distribution"], r["module"], ", ".join(r["hooks"]), status]

    print_rows(rows, as_json, "hmbench plugins", ("name", "distribution", "module", "hooks", "status"), cells)


def _add_commands() -> None:
    from hmbench import plugins
    import hmbench.cli_predict  # noqa: F401 (it adds predict to main itself, so it may be imported first)
    from hmbench.cli_cache import cache_
    from hmbench.cli_results import compare, report

    for command in (report, compare, cache_):
        main.add_command(command)
    plugins.add_plugin_commands(main)


_add_commands()

if __name__ == "__main__":
    main()
