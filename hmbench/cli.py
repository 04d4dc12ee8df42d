"""The ``hmbench`` command line: run, list, plugins, report, export, inspect.

Data (tables, JSON) goes to stdout; progress and messages to stderr. User errors print one
line plus a hint and exit 2; a run with a failed job exits 1.
"""

from __future__ import annotations

import json
import sys
from datetime import datetime
from pathlib import Path
from typing import Any

import click
from rich.console import Console
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, ProgressColumn, Task, TextColumn,
                           TimeRemainingColumn)
from rich.table import Table
from rich.text import Text

import hmbench
from hmbench.errors import HmbenchError, RunFailed
from hmbench.protocol import from_command_line

# Piped output keeps wide tables whole instead of squeezing them to 80 columns.
out = Console(width=None if sys.stdout.isatty() else 240)
err = Console(stderr=True)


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


class RichReporter:
    """Progress bars on stderr (transient; hidden when stderr is not a terminal)."""

    def __init__(self, progress: Progress):
        self.progress = progress
        self.task: Any = None
        self.description = ""

    def job_started(self, estimator: str, dataset: str, phase: str, total: int | None) -> None:
        if self.task is not None:
            self.progress.remove_task(self.task)
        self.description = f"{phase} {estimator} on {dataset}"
        self.task = self.progress.add_task(self.description, total=total)

    def advance(self, n: int) -> None:
        if self.task is not None:
            self.progress.advance(self.task, n)

    def tasks_done(self, done: int, total: int) -> None:
        if self.task is not None:
            self.progress.update(self.task, description=f"{self.description} ({done}/{total} tasks)")

    def job_finished(self, result: dict[str, Any]) -> None:
        if self.task is not None:
            self.progress.remove_task(self.task)
            self.task = None
        status = result["status"]
        name = f"{result['estimator']} on {result['dataset']}"
        if status == "ok":
            timing = result.get("timing", {})
            pps = timing.get("pairs_per_s")
            wme = result.get("wme_deg")
            wme_text = "no pairs below the last bin edge" if wme is None else f"WME {wme:.2f}° per Δt"
            err.print(f"[green]ok[/] {name}: {wme_text}" + (f", {pps:.0f} pairs/s" if pps else ""), highlight=False)
        else:
            colour = "yellow" if status == "skipped" else "red"
            err.print(f"[{colour}]{status}[/] {name}: {result.get('error')}", highlight=False, soft_wrap=True)

    def message(self, text: str) -> None:
        err.print(text, highlight=False, soft_wrap=True)


class _RateColumn(ProgressColumn):
    def render(self, task: Task) -> Text:
        return Text(f"{task.speed:.0f} pairs/s" if task.speed else "")


def _progress() -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), _RateColumn(),
                    TimeRemainingColumn(), console=err, transient=True, disable=not err.is_terminal)


def _estimator_flags(fn: Any) -> Any:
    """``--option`` and ``--flownet-weights``, shared by ``run`` and ``train``."""
    fn = click.option("--option", "estimator_option", multiple=True, metavar="NAME.KEY=VALUE",
                      help="an option for one estimator, e.g. kornia-rotation.assume_hfov_deg=70 (repeatable; "
                           "VALUE is read as JSON when it parses, else as text)")(fn)
    return click.option("--flownet-weights", type=click.Path(exists=True, dir_okay=False), default=None,
                        metavar="PATH", help="FlowNetS weights (a state dict, see hmbench_estimators.cnn.flownet) "
                                             "for the flownet-* estimators instead of hmbench's own pretraining")(fn)


def _learned_options(fn: Any) -> Any:
    """``--profile``, ``--weights``, ``--option`` and ``--flownet-weights`` of ``run``."""
    fn = _estimator_flags(fn)
    fn = click.option("--weights", multiple=True, metavar="[NAME=]PATH",
                      help="use this checkpoint instead of training; NAME=PATH for one estimator (repeatable)")(fn)
    return click.option("--profile", default=None, metavar="NAME",
                        help="training profile of learned estimators: paper, cpu, tiny  [default: cpu]")(fn)


def _threads_option(fn: Any) -> Any:
    """``--threads``, shared by ``run`` and ``train``."""
    return click.option("--threads", type=click.IntRange(min=1), default=None, metavar="N",
                        help="threads for torch, OpenCV and hmbench's own pool together  [default: the CPU cores]")(fn)


def _thread_budget(threads: int | None) -> int:
    """``--threads``, or by default the CPU cores this process may use."""
    from hmbench import threads as budget

    return budget.usable_cores() if threads is None else threads


def _dataset_entries(datasets: str) -> list[tuple[Any, str | None]]:
    """``--datasets NAME[:ARG],...`` -> (registry entry, ARG) per dataset; unknown names fail here."""
    from hmbench import plugins, runner

    registry = plugins.dataset_registry()
    return [(registry.get(name), arg) for name, arg in runner.parse_dataset_specs(datasets)]


def _check_device(device: str) -> None:
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise HmbenchError("--device cuda was given but torch sees no CUDA device",
                               hint="install a CUDA build of torch, or use --device cpu")


def _estimator_options(profile: str | None, weights: tuple[str, ...], seed: int, entries: list[Any],
                       named_options: tuple[str, ...] = (), flownet_weights: str | None = None,
                       ) -> dict[str, dict[str, Any]]:
    """``RunPlan.estimator_options`` from the command line (see ``runner.construct_estimator``).

    ``--weights PATH`` goes to the one selected estimator that takes weights;
    ``--weights NAME=PATH`` to the estimator NAME; ``--option NAME.KEY=VALUE`` to NAME;
    ``--flownet-weights`` to every selected estimator whose signature takes it.
    """
    from hmbench import runner

    options: dict[str, dict[str, Any]] = {"*": {"seed": seed} if profile is None else {"seed": seed, "profile": profile}}
    if flownet_weights is not None:
        options["*"]["flownet_weights"] = flownet_weights
    selected = [e.name for e in entries]
    for spec in named_options:
        target, eq, raw = spec.partition("=")
        name, dot, key = target.partition(".")
        if not (eq and dot and name and key):
            raise HmbenchError(f"--option {spec!r} is not NAME.KEY=VALUE", hint="e.g. --option kornia-rotation.assume_hfov_deg=70")
        if name not in selected:
            raise HmbenchError(f"--option {spec}: {name!r} is not among the selected estimators",
                               hint=f"selected: {', '.join(selected)}")
        try:
            value: Any = json.loads(raw)
        except ValueError:
            value = raw
        options.setdefault(name, {})[key] = value
    for spec in weights:
        name, sep, path = spec.partition("=")
        if sep:
            if name not in [e.name for e in entries]:
                raise HmbenchError(f"--weights {spec}: {name!r} is not among the selected estimators",
                                   hint=f"selected: {', '.join(e.name for e in entries)}")
        else:
            path = spec
            takers = [e.name for e in entries if "weights" in runner.option_names(e)]
            if len(takers) != 1:
                raise HmbenchError(f"--weights {spec} fits one learned estimator, but {len(takers)} of the selected "
                                   f"take weights" + (f" ({', '.join(takers)})" if takers else ""),
                                   hint="write --weights NAME=PATH, or select one estimator with --estimators")
            name = takers[0]
        if not Path(path).is_file():
            raise HmbenchError(f"--weights {spec}: no file at {path}", hint="give the path of a checkpoint file")
        options.setdefault(name, {})["weights"] = path
    return options


@main.command()
@click.option("--estimators", "-e", default="all", show_default=True, help="all, or comma-separated names")
@click.option("--datasets", "-d", default="synthetic", show_default=True, help="comma-separated NAME[:ARG]")
@click.option("--limit", type=click.IntRange(min=1), default=None, help="at most N pairs per split (quick runs)")
@click.option("--seed", type=int, default=0, show_default=True, help="seed for the bootstrap and estimators")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="results directory [default: results/<timestamp>]")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True)
@click.option("--frame-step", type=click.IntRange(min=1), default=5, show_default=True, help="Δt in frames")
@click.option("--resolution", default="128x128", show_default=True, help="WIDTHxHEIGHT frames are resized to")
@click.option("--batch-size", type=click.IntRange(min=1), default=64, show_default=True)
@click.option("--pair-cache-mb", type=click.IntRange(min=0), default=2048, show_default=True,
              help="keep a test split this small in memory after the first estimator (0: stream every time)")
@click.option("--executor", type=click.Choice(["local", "process", "dask"]), default="local", show_default=True,
              help="where the estimate tasks run: this process, a local process pool, or a Dask cluster")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="processes for --executor process or dask --scheduler local  [default: CPU cores]")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="--executor dask: a running scheduler (tcp://HOST:8786), or local for a LocalCluster")
@click.option("--retries", type=click.IntRange(min=0), default=None,
              help="tries after a task fails before it is recorded as failed  [default: 2; 0 on local]")
@click.option("--shard-size", type=click.IntRange(min=1), default=None, metavar="PAIRS",
              help="pairs per task, a multiple of --batch-size  [default: whole split on local, "
                   "about 4 tasks per worker otherwise]")
@_threads_option
@click.option("--resume", "resume_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              metavar="RUN_DIR", help="finish an interrupted or partly failed run with its own command: finished "
                                      "jobs are kept, the rest run (give no other option)")
@_learned_options
def run(estimators: str, datasets: str, limit: int | None, seed: int, out_dir: Path | None, device: str,
        frame_step: int, resolution: str, batch_size: int, profile: str | None, weights: tuple[str, ...],
        pair_cache_mb: int, estimator_option: tuple[str, ...], executor: str, workers: int | None,
        scheduler: str | None, retries: int | None, shard_size: int | None, threads: int | None = None,
        resume_dir: Path | None = None, flownet_weights: str | None = None) -> None:
    """Run estimators on datasets and score them the way the paper does.

    Learned estimators train on the train split first, unless their fitted state is in the
    cache (see ``hmbench train``) or ``--weights`` names a checkpoint. With ``--executor
    process`` or ``dask`` the test split is cut into shards that run in parallel; the
    predictions are the same as with ``local``. ``--resume RUN_DIR`` continues a run that
    was interrupted or had failed jobs.
    """
    ctx = click.get_current_context()
    if resume_dir is not None:
        return _resume(ctx, resume_dir)
    _run(estimators, datasets, limit, seed, out_dir, device, frame_step, resolution, batch_size, profile, weights,
         pair_cache_mb, estimator_option, executor, workers, scheduler, retries, shard_size, threads,
         flownet_weights, resume=False, command=["hmbench", "run", *_given_arguments(ctx)])


def _given_arguments(ctx: click.Context) -> list[str]:
    """The options the user gave this command, as arguments that reproduce it (what run.json
    records, and ``--resume`` parses again; sys.argv is not the command when called from Python)."""
    args: list[str] = []
    for param in ctx.command.params:
        if not isinstance(param, click.Option) or ctx.get_parameter_source(param.name) is \
                click.core.ParameterSource.DEFAULT:
            continue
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

    given = [p.opts[0] for p in ctx.command.params if p.name != "resume_dir"
             and ctx.get_parameter_source(p.name) is not click.core.ParameterSource.DEFAULT]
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
        _run(**params, resume=True, command=meta["command"])
    finally:
        os.chdir(before)


def _run(estimators: str, datasets: str, limit: int | None, seed: int, out_dir: Path | None, device: str,
         frame_step: int, resolution: str, batch_size: int, profile: str | None, weights: tuple[str, ...],
         pair_cache_mb: int, estimator_option: tuple[str, ...], executor: str, workers: int | None,
         scheduler: str | None, retries: int | None, shard_size: int | None, threads: int | None,
         flownet_weights: str | None, resume: bool, command: list[str] | None = None) -> None:
    """The body of ``hmbench run`` (a new run, or a resumed one in ``out_dir``); ``command``
    is what run.json records (a resumed run keeps its own)."""
    from hmbench import executors, leaderboard, plugins, results, runner

    protocol = from_command_line(frame_step, resolution)
    _check_device(device)
    estimator_entries = plugins.estimator_registry().select(estimators)
    options = _estimator_options(profile, weights, seed, estimator_entries, estimator_option, flownet_weights)
    dataset_entries = _dataset_entries(datasets)
    out_dir = out_dir or Path("results") / datetime.now().strftime("%Y%m%d-%H%M%S")
    plan = runner.RunPlan(estimators=estimator_entries, datasets=dataset_entries, protocol=protocol,
                          out_dir=out_dir, limit=limit, seed=seed, device=device, batch_size=batch_size,
                          command=command, estimator_options=options,
                          pair_cache_mb=pair_cache_mb, executor=executor, workers=workers, scheduler=scheduler,
                          retries=retries, shard_size=shard_size, threads=_thread_budget(threads), resume=resume)
    runner.check_shard_size(plan)
    with executors.create(executor, workers, scheduler) as pool:
        where = "" if pool.in_process else f" on {executor} ({pool.workers} worker(s))"
        verb = "resuming" if resume else "->"
        err.print(f"hmbench {hmbench.__version__}: {len(estimator_entries)} estimator(s) x "
                  f"{len(dataset_entries)} dataset(s){where} {verb} {out_dir}", highlight=False)
        with _progress() as progress:
            status, job_results = runner.run(plan, RichReporter(progress), pool)
    meta = json.loads((out_dir / "run.json").read_text())
    results.atomic_write_text(out_dir / "leaderboard.md", leaderboard.markdown_report(meta))
    if status != "interrupted":
        _write_run_figures(out_dir)  # into out_dir/figures, embedded in leaderboard.md; a failure only warns
    for label in leaderboard.dataset_labels(meta):
        out.print(leaderboard.rich_table(meta, label))
    err.print(f"results: {out_dir / 'run.json'}, {out_dir / 'predictions.csv'}, {out_dir / 'leaderboard.md'}",
              highlight=False)
    failed = [f"{r['estimator']} on {r['dataset']}" for r in job_results if r["status"] in ("failed", "interrupted")]
    if status == "interrupted":
        raise RunFailed("run interrupted; finished jobs are saved",
                        hint=f"continue it with: hmbench run --resume {out_dir}")
    if failed:
        raise RunFailed(f"{len(failed)} job(s) failed: {', '.join(failed)}",
                        hint=f"errors are recorded in {out_dir / 'run.json'}; after a fix, "
                             f"hmbench run --resume {out_dir} runs only those")


@main.command()
@click.argument("names")
@click.option("--datasets", "-d", default="synthetic", show_default=True, help="comma-separated NAME[:ARG]")
@click.option("--profile", default=None, metavar="NAME",
              help="training profile: paper (GPU), cpu, tiny  [default: the estimator's, cpu]")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True)
@click.option("--limit", type=click.IntRange(min=1), default=None, help="train on at most N pairs")
@click.option("--seed", type=int, default=0, show_default=True, help="seed of the estimators")
@click.option("--frame-step", type=click.IntRange(min=1), default=5, show_default=True, help="Δt in frames")
@click.option("--resolution", default="128x128", show_default=True, help="WIDTHxHEIGHT frames are resized to")
@_threads_option
@_estimator_flags
def train(names: str, datasets: str, profile: str | None, device: str, limit: int | None, seed: int,
          frame_step: int, resolution: str, estimator_option: tuple[str, ...], flownet_weights: str | None,
          threads: int | None = None) -> None:
    """Train learned estimators NAME[,NAME...] and cache their fitted state.

    ``hmbench run`` with the same datasets, protocol, --profile, --seed and --limit then
    uses the cached state instead of training. An interrupted training resumes from its
    last finished epoch.
    """
    from hmbench import plugins, runner

    protocol = from_command_line(frame_step, resolution)
    _check_device(device)
    entries = plugins.estimator_registry().select(names)
    dataset_entries = _dataset_entries(datasets)
    plan = runner.RunPlan(estimators=entries, datasets=dataset_entries, protocol=protocol, out_dir=Path("."),
                          limit=limit, seed=seed, device=device, command=["hmbench", *sys.argv[1:]],
                          threads=_thread_budget(threads),
                          estimator_options=_estimator_options(profile, (), seed, entries, estimator_option,
                                                               flownet_weights))
    with _progress() as progress:
        rows = runner.train(plan, RichReporter(progress))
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

    _print_rows(rows, as_json, "hmbench estimators and datasets", ("kind", "name", "plugin", "needs", "summary"), cells)
    _warn_broken_plugins()


def _print_rows(rows: list[dict[str, Any]], as_json: bool, title: str, columns: tuple[str, ...],
                cells: Any) -> None:
    """Rows as JSON (``--json``) or as a rich table whose cells come from ``cells(row)``."""
    if as_json:
        click.echo(json.dumps(rows, indent=2))
        return
    table = Table(title=title)
    for col in columns:
        table.add_column(col)
    for r in rows:
        table.add_row(*cells(r))
    out.print(table)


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

    _print_rows(rows, as_json, "hmbench plugins", ("name", "distribution", "module", "hooks", "status"), cells)


def _write_run_figures(out_dir: Path) -> None:
    """Draw a finished run's figures into OUT_DIR/figures and embed them in its leaderboard.md.

    Figures are extras: any failure here is a warning on stderr, never a failed run.
    """
    try:
        from hmbench import figures, leaderboard, results

        run_ = results.load(out_dir)
        refs = figures.write_figures([(None, run_)], out_dir / "figures", out_dir,
                                     log=lambda text: err.print(text, highlight=False))
        results.atomic_write_text(out_dir / "leaderboard.md", leaderboard.markdown_report(run_.meta, figures=refs))
        err.print(f"figures: {out_dir / 'figures'}", highlight=False)
    except Exception as exc:  # noqa: BLE001 - the run itself is saved; figures must not fail it
        err.print(f"[yellow]warning:[/] figures not written: {type(exc).__name__}: {exc}", highlight=False,
                  soft_wrap=True)


def _run_tags(run_dirs: tuple[Path, ...]) -> list[str]:
    """How a multi-run report names each run: the directory name, or the path where names repeat."""
    names = [d.resolve().name or str(d) for d in run_dirs]
    return [name if names.count(name) == 1 else str(d) for name, d in zip(names, run_dirs)]


@main.command()
@click.argument("run_dirs", nargs=-1, required=True, type=click.Path(path_type=Path), metavar="RUN_DIR...")
@click.option("--out", "out_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="write the Markdown here (e.g. reports/NAME.md) instead of stdout")
@click.option("--with-paper", is_flag=True,
              help="end with the paper's Table 1 (its private dataset) as a labelled reference table")
@click.option("--figures/--no-figures", "with_figures", default=None,
              help="draw PNG figures into OUT's folder as NAME-figures/ and embed them  [default: with --out]")
def report(run_dirs: tuple[Path, ...], out_path: Path | None, with_paper: bool, with_figures: bool | None) -> None:
    """Write the Markdown leaderboard of finished runs: one table per dataset across the runs.

    Runs must share one protocol; rows of several runs are named ESTIMATOR (RUN).
    """
    from hmbench import leaderboard, results

    if with_figures and out_path is None:
        raise HmbenchError("--figures needs --out: the figures are written next to the report",
                           hint="e.g. hmbench report RUN_DIR --out reports/NAME.md")
    runs = [results.load(d) for d in run_dirs]
    leaderboard.require_same_protocol([(r.path / results.RUN_FILE, r.meta) for r in runs])
    tags: list[str | None] = [None] if len(runs) == 1 else list(_run_tags(run_dirs))
    figure_refs = None
    if out_path is not None:
        out_path.parent.mkdir(parents=True, exist_ok=True)
        if with_figures is not False:
            from hmbench import figures

            figure_refs = figures.write_figures(list(zip(tags, runs)), out_path.parent / f"{out_path.stem}-figures",
                                                out_path.parent, log=lambda text: err.print(text, highlight=False))
    text = leaderboard.markdown_report_runs([(tag, r.meta) for tag, r in zip(tags, runs)], with_paper=with_paper,
                                            figures=figure_refs)
    if out_path is None:
        click.echo(text)
    else:
        results.atomic_write_text(out_path, text)
        err.print(f"wrote {out_path}", highlight=False)


@main.command()
@click.argument("base_run", type=click.Path(path_type=Path))
@click.argument("new_run", type=click.Path(path_type=Path))
@click.option("--fail", "fail_specs", multiple=True, metavar="SPEC",
              help="exit 1 when NEW is worse than BASE beyond SPEC: wme:5% (relative), wme:0.5 (degrees per Δt), "
                   "speed:10% (pairs/s drop); repeat or separate with commas")
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
def compare(base_run: Path, new_run: Path, fail_specs: tuple[str, ...], as_json: bool) -> None:
    """Per-estimator change in WME and speed from BASE_RUN to NEW_RUN.

    Refuses runs that scored different pairs (protocol, dataset fingerprint, --limit); warns
    when machines, thread counts or library versions differ, since timings then do not compare.
    """
    from hmbench import compare as compare_mod
    from hmbench import results

    thresholds = compare_mod.parse_fail(fail_specs)
    comparison = compare_mod.compare_runs(results.load(base_run), results.load(new_run), thresholds)
    for warning in comparison.warnings:
        err.print(f"[yellow]warning:[/] {warning}", highlight=False, soft_wrap=True)
    if as_json:
        click.echo(json.dumps({"base": str(base_run), "new": str(new_run), "warnings": comparison.warnings,
                               "thresholds": [str(t) for t in thresholds],
                               "rows": [r.to_dict() for r in comparison.rows]}, indent=2))
    else:
        wide = out if out.is_terminal else Console(width=160)  # a pipe or file gets every column unwrapped
        wide.print(_comparison_table(comparison, base_run, new_run))
    bad = comparison.regressions
    if bad:
        raise compare_mod.Regression(
            f"{len(bad)} regression(s) beyond --fail {', '.join(str(t) for t in thresholds)}: "
            + "; ".join(f"{r.estimator} on {r.dataset}: {', '.join(r.regressions)}" for r in bad),
            hint=f"compared {new_run} against {base_run}")
    if thresholds:
        err.print(f"[green]no regression[/] beyond {', '.join(str(t) for t in thresholds)}", highlight=False)


def _comparison_table(comparison: Any, base_run: Path, new_run: Path) -> Table:
    def num(value: float, fmt: str) -> str:
        return format(value, fmt) if value == value and abs(value) != float("inf") else "–"

    table = Table(title=Text(f"{new_run} against {base_run}: WME in degrees per Δt, speed in pairs/s"))
    for col in ("dataset", "estimator", "WME base", "WME new", "Δ WME", "Δ WME %", "pairs/s base", "pairs/s new",
                "Δ pairs/s %", "verdict"):
        table.add_column(Text(col), justify="left" if col in ("dataset", "estimator", "verdict") else "right")
    for r in comparison.rows:
        if r.base_status is None or r.new_status is None:
            verdict = f"only in base ({r.base_status})" if r.new_status is None else f"only in new ({r.new_status})"
        elif r.base_status != "ok" or r.new_status != "ok":
            verdict = f"{r.base_status} -> {r.new_status}"
        else:
            verdict = "ok"
        if r.regressions:
            verdict = "REGRESSION"
        table.add_row(*(Text(c) for c in (
            r.dataset, r.estimator, num(r.base_wme_deg, ".2f"), num(r.new_wme_deg, ".2f"),
            num(r.wme_change_deg, "+.2f"), num(r.wme_change_pct, "+.1f"), num(r.base_pairs_per_s, ".0f"),
            num(r.new_pairs_per_s, ".0f"), num(r.speed_change_pct, "+.1f"), verdict)))
    return table


@main.group("cache", invoke_without_command=True)
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
@click.pass_context
def cache_(ctx: click.Context, as_json: bool) -> None:
    """List the cache's entries with kind, estimator, size, age and path, and their total.

    `hmbench cache clear` removes entries. The cache is $HMBENCH_CACHE_DIR, by default the
    user cache directory.
    """
    if ctx.invoked_subcommand is not None:
        return
    import time

    from hmbench import cache

    root = cache.cache_root()
    entries = cache.cache_entries(root)
    now_s = time.time()
    total_bytes = sum(e.size_bytes for e in entries)
    if as_json:
        click.echo(json.dumps({"root": str(root), "total_bytes": total_bytes,
                               "entries": [_cache_row(e, now_s) for e in entries]}, indent=2))
        return
    if not entries:
        err.print(f"the cache ({root}) is empty", highlight=False, soft_wrap=True)
        return
    caption = f"{_entries_text(len(entries))}, {_human_bytes(total_bytes)} in total"
    out.print(_cache_table(entries, now_s, Text(f"hmbench cache: {root}"), caption))


@cache_.command("clear", short_help="Remove entries by estimator, kind or age, or all.")
@click.argument("names", nargs=-1, metavar="[NAME]...")
@click.option("--older-than", "older_than_days", type=click.FloatRange(min=0), default=None, metavar="DAYS",
              help="only entries not written to for more than DAYS days")
@click.option("--all", "all_entries", is_flag=True, help="every entry (needed when no NAME or --older-than is given)")
@click.option("--include-in-progress", is_flag=True,
              help="also partial entries written to in the last hour (only when no other hmbench run is going)")
@click.option("--dry-run", is_flag=True, help="show what would be removed; remove nothing")
def cache_clear(names: tuple[str, ...], older_than_days: float | None, all_entries: bool,
                include_in_progress: bool, dry_run: bool) -> None:
    """Remove cache entries: those of NAME (an estimator, a kind such as cnn-data or fitted, or
    KIND/ESTIMATOR), those older than --older-than DAYS, or --all.

    Never asks: with neither NAME nor --older-than it removes nothing unless --all is given.
    Partial entries written to in the last hour are kept (another run may be writing them)
    unless --include-in-progress; links are never removed.
    """
    import time

    from hmbench import cache

    if names and all_entries:
        raise HmbenchError("give NAMEs or --all, not both")
    if not names and older_than_days is None and not all_entries:
        raise HmbenchError("say what to clear: NAME..., --older-than DAYS, or --all for every entry",
                           hint="`hmbench cache` lists the entries; --dry-run shows what would go")
    root = cache.cache_root()
    entries = cache.cache_entries(root)
    now_s = time.time()
    older_than_s = None if older_than_days is None else older_than_days * 86400.0
    plan = cache.plan_clear(entries, _cache_names(entries, names), older_than_s, now_s, include_in_progress)
    removed, failed = (plan.remove, []) if dry_run else _remove_cache_entries(plan.remove, root)
    if removed:
        verb = "would remove" if dry_run else "removed"
        out.print(_cache_table(removed, now_s, Text(f"{verb} from {root}"), None))
    freed = _human_bytes(sum(e.size_bytes for e in removed))
    if dry_run:
        err.print(f"would remove {_entries_text(len(removed))}, freeing {freed}", highlight=False)
    else:
        err.print(f"removed {_entries_text(len(removed))}, freed {freed}", highlight=False)
    if plan.in_progress:
        err.print(f"kept {len(plan.in_progress)} in-progress {_entries_text(len(plan.in_progress), False)} (written "
                  f"to in the last hour; another run may be writing them): --include-in-progress removes them",
                  highlight=False, soft_wrap=True)
    if plan.links:
        err.print(f"kept {len(plan.links)} link{'' if len(plan.links) == 1 else 's'} (never removed): "
                  f"{', '.join(str(e.path) for e in plan.links)}", highlight=False, soft_wrap=True)
    if failed:
        click.get_current_context().exit(1)


def _cache_names(entries: list[Any], names: tuple[str, ...]) -> list[str]:
    """``names`` with estimator aliases turned into names; a name that matches nothing in the
    cache and is no registered estimator is a user error (a typo must not pass as 'nothing to do')."""
    from hmbench import cache, plugins

    unmatched = cache.unmatched_names(entries, names)
    if not unmatched:
        return list(names)
    registry = plugins.estimator_registry()
    resolved = [registry.alias_to_name.get(n, n) if n in unmatched else n for n in names]
    unknown = [n for n, r in zip(names, resolved) if n in unmatched and r not in registry.entries]
    if unknown:
        present = sorted({e.kind for e in entries} | {e.estimator for e in entries if e.estimator})
        raise HmbenchError(f"no cache entry belongs to {', '.join(map(repr, unknown))}",
                           hint=f"kinds and estimators in the cache: {', '.join(present) or '(none)'}")
    return resolved


def _remove_cache_entries(entries: list[Any], root: Path) -> tuple[list[Any], list[Any]]:
    """(removed, failed) after removing ``entries``; a failure is reported and the rest go on."""
    from hmbench import cache

    removed, failed = [], []
    for entry in entries:
        try:
            if cache.remove_entry(entry, root):
                removed.append(entry)
        except (HmbenchError, OSError) as exc:
            err.print(f"[red]not removed[/] {entry.path}: {exc}", highlight=False, soft_wrap=True)
            failed.append(entry)
    return removed, failed


def _cache_row(entry: Any, now_s: float) -> dict[str, Any]:
    """One cache entry for ``--json``."""
    modified = datetime.fromtimestamp(entry.modified_s).astimezone().isoformat(timespec="seconds")
    return {"kind": entry.kind, "estimator": entry.estimator, "key": entry.key, "path": str(entry.path),
            "size_bytes": entry.size_bytes, "modified": modified, "age_s": round(now_s - entry.modified_s, 1),
            "state": entry.state(now_s)}


def _cache_table(entries: list[Any], now_s: float, title: Text, caption: str | None) -> Table:
    """Cache entries as a table: kind, estimator, size, age (since the last write), state, path."""
    table = Table(title=title, caption=caption)
    for col in ("kind", "estimator", "size", "age", "state", "path"):
        table.add_column(col, justify="right" if col in ("size", "age") else "left")
    for e in entries:
        table.add_row(*(Text(c) for c in (e.kind, e.estimator or "–", _human_bytes(e.size_bytes),
                                          _human_age(now_s - e.modified_s), e.state(now_s), str(e.path))))
    return table


def _entries_text(count: int, with_count: bool = True) -> str:
    """``"1 entry"``, ``"3 entries"``; without the number when ``with_count`` is False."""
    word = "entry" if count == 1 else "entries"
    return f"{count} {word}" if with_count else word


def _human_bytes(size_bytes: int) -> str:
    """``size_bytes`` in decimal units, three digits: 512 B, 3.4 MB, 450 MB, 12.1 GB."""
    value, unit = float(size_bytes), "B"
    for larger in ("kB", "MB", "GB", "TB"):
        if value < 999.5:
            break
        value, unit = value / 1000, larger
    return f"{size_bytes} B" if unit == "B" else f"{value:.3g} {unit}"


def _human_age(age_s: float) -> str:
    """An age in its largest whole unit: 40 s, 12 min, 5 h, 3 d."""
    for unit, unit_s in (("d", 86400), ("h", 3600), ("min", 60)):
        if age_s >= unit_s:
            return f"{int(age_s // unit_s)} {unit}"
    return f"{max(int(age_s), 0)} s"


def _add_plugin_commands() -> None:
    from hmbench import plugins

    plugins.add_plugin_commands(main)


_add_plugin_commands()

if __name__ == "__main__":
    main()
