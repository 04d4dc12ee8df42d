"""The options ``run``, ``train`` and ``predict`` share, declared once, and the plan made of them.

``SHARED`` are the options of ``run`` and ``train`` (what a plan is made of), ``RUN_ONLY``
those of ``run`` alone; ``predict`` takes most of both. ``RUN_OPTIONS`` are the options
plugins registered (``hookspecs.register_run_options``). ``make_plan`` turns a command's
parameters into a ``RunPlan``; ``given_arguments`` is what run.json records of a command
line, so that ``--resume`` can parse it again.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import click

from hmbench.engine.plan import RunPlan
from hmbench.engine.preflight import Checked
from hmbench.errors import HmbenchError
from hmbench.protocol import from_command_line
from hmbench.registry import Entry


class Option:
    """A click option kept as data, so commands declare shared options once and plugin options
    can be checked against them."""

    def __init__(self, *decls: str, **attrs: Any):
        self.decls, self.attrs = decls, attrs
        self.flags = [d for d in decls if d.startswith("-")]

    def __call__(self, fn: Any) -> Any:
        return click.option(*self.decls, **self.attrs)(fn)


#: Options ``run`` and ``train`` share: what the plan is made of.
SHARED = (
    Option("--datasets", "-d", multiple=True, default=("synthetic",), show_default=True,
           help="comma-separated NAME[:ARG]; repeat -d for more (-d a -d b is -d a,b)"),
    Option("--limit", type=click.IntRange(min=1), default=None, metavar="N",
           help="at most N pairs per split: a quick run, whose WME leaves out the bins its pairs do not "
                "reach (part of the trained state's cache key)"),
    Option("--seed", type=int, default=None, metavar="N",  # None: not given, so --seeds may be
           help="seed of the estimators' training (and of run's bootstrap intervals)  [default: 0]"),
    Option("--seeds", default=None, metavar="S1,S2,...",
           help="train and score each learned estimator once per seed (the leaderboard: their mean and spread, "
                "and each seed); estimators that do not train run once; not with --seed"),
    Option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True,
           help="where torch runs the learned estimators and kornia-rotation (cuda: a CUDA build of torch)"),
    Option("--frame-step", type=click.IntRange(min=1), default=5, show_default=True, metavar="N",
           help="Δt: frames between a pair's two frames (the paper: 5)"),
    Option("--resolution", default="128x128", show_default=True, metavar="WxH",
           help="frames are resized to WIDTHxHEIGHT before any estimator sees them (the paper: 128x128)"),
    Option("--profile", default=None, metavar="NAME",
           help="training profile of the learned estimators that take one (see their docs)  "
                "[default: each estimator's own]"),
    Option("--option", "estimator_option", multiple=True, metavar="NAME.KEY=VALUE",
           help="an option for one estimator, e.g. kornia-rotation.assume_hfov_deg=70 (repeatable; "
                "VALUE is read as JSON when it parses, else as text)"),
    Option("--threads", type=click.IntRange(min=1), default=None, metavar="N",
           help="threads for torch, OpenCV and hmbench's own pool together  [default: the CPU cores]"),
    Option("--train-on", default=None, metavar="NAME[:ARG]",
           help="learned estimators train on this dataset's train split, then are scored on each --datasets "
                "test split (e.g. --train-on synthetic -d gopro:clip.mp4)  [default: each dataset its own]"),
)
#: Options of ``run`` alone.
RUN_ONLY = (
    Option("--estimators", "-e", default="all", show_default=True, metavar="NAMES",
           help="all, or comma-separated names (hmbench list shows them); all trains the learned ones first"),
    Option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None, metavar="DIR",
           help="a new or empty folder for the run's files (a folder that holds a run is refused: see --resume "
                "and --overwrite)  [default: results/<timestamp>]"),
    Option("--overwrite", is_flag=True, default=False,
           help="replace the run already in --out: it is deleted whole once the new run's checks pass"),
    Option("--ensemble", is_flag=True, default=False,
           help="with --seeds: one more job per learned estimator, the median of its seeds' predictions "
                "(no training)"),
    Option("--dry-run", is_flag=True, default=False,
           help="print the plan (jobs, cached states, trainings, a time estimate) and run nothing"),
    Option("--weights", multiple=True, metavar="[NAME=]PATH",
           help="use this checkpoint instead of training; NAME=PATH for one estimator (repeatable)"),
    Option("--batch-size", type=click.IntRange(min=1), default=64, show_default=True, metavar="N",
           help="pairs handed to an estimator at once (memory against speed; predictions do not change)"),
    Option("--pair-cache-mb", type=click.IntRange(min=0), default=2048, show_default=True, metavar="MB",
           help="MB: keep a test split this small in memory after the first estimator, and up to as much of the "
                "flows the estimators share (0: stream every time, share nothing)"),
    Option("--executor", type=click.Choice(["local", "process", "dask"]), default="local", show_default=True,
           help="where the estimate tasks run: this process, a local process pool, or a Dask cluster"),
    Option("--workers", type=click.IntRange(min=1), default=None, metavar="N",
           help="processes for --executor process or dask --scheduler local  [default: CPU cores]"),
    Option("--scheduler", default=None, metavar="ADDRESS",
           help="--executor dask: a running scheduler (tcp://HOST:8786), or local for a LocalCluster"),
    Option("--retries", type=click.IntRange(min=0), default=None, metavar="N",
           help="tries after a task fails before it is recorded as failed  [default: 2; 0 on local]"),
    Option("--shard-size", type=click.IntRange(min=1), default=None, metavar="PAIRS",
           help="pairs per task, a multiple of --batch-size  [default: whole split on local, "
                "about 4 tasks per worker otherwise]"),
    Option("--resume", "resume_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
           metavar="RUN_DIR", help="finish an interrupted or partly failed run with its own command: finished "
                                   "jobs are kept, the rest run (give no other option)"),
)


def _plugin_run_options() -> list[Any]:
    """The run options plugins registered (``hookspecs.register_run_options``); they must not
    take the flags of ``run`` or ``train`` themselves."""
    from hmbench import plugins

    own = {opt for command in (RUN_ONLY, SHARED) for decorator in command for opt in decorator.flags}
    return plugins.run_options(reserved=own)


#: The options plugins registered for ``run``, ``train`` and ``predict``.
RUN_OPTIONS = _plugin_run_options()


def with_options(options: Iterable[Any], hide_training: bool = False) -> Callable[[Any], Any]:
    """A decorator adding ``options`` (``Option``s, or plugins' ``RunOption``s) to a command.

    ``hide_training``: plugins' options that only change training are accepted but left out
    of ``--help`` (``hmbench predict``).
    """
    options = list(options)

    def decorate(fn: Any) -> Any:
        for option in reversed(options):
            if isinstance(option, Option):
                fn = option(fn)
            else:
                kind = click.Path(exists=True, dir_okay=False) if option.path else str
                fn = click.option(option.flag, option.keyword, type=kind, default=None, metavar=option.metavar,
                                  hidden=hide_training and option.training,
                                  help=f"{option.help} (plugin {option.plugin})")(fn)
        return fn
    return decorate


def make_plan(params: dict[str, Any], entries: list[Entry], datasets: list[tuple[Entry, str | None]] | None = None,
              **run_fields: Any) -> RunPlan:
    """The ``RunPlan`` of ``run``/``train``/``predict`` from the shared options in ``params``
    (consumed), for the selected estimator ``entries``; ``run_fields`` are the run's own
    fields. ``datasets``: (entry, ARG) pairs for a command without ``--datasets`` (predict's PATHs)."""
    from hmbench import threads as budget
    from hmbench.engine import options

    device = params.pop("device")
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise HmbenchError("--device cuda was given but torch sees no CUDA device",
                               hint="install a CUDA build of torch, or use --device cpu")
    protocol = from_command_line(params.pop("frame_step"), params.pop("resolution"))
    seed, threads, train_on = params.pop("seed"), params.pop("threads"), params.pop("train_on")
    seeds = _seeds(seed, params.pop("seeds", None))
    seed = seeds[0] if seeds else (0 if seed is None else seed)
    run_fields["ensemble"] = run_fields.get("ensemble", False) or bool(params.pop("ensemble", False))
    if seeds:
        run_fields["seeds"] = seeds
    if train_on is not None:
        trains = dataset_entries(train_on, "--train-on")
        if len(trains) != 1:
            raise HmbenchError(f"--train-on {train_on} names {len(trains)} datasets; training uses one",
                               hint="e.g. --train-on synthetic")
        run_fields["train_on"] = trains[0]
    estimator_options = options.from_command_line(
        entries, seed=seed, profile=params.pop("profile"), named=params.pop("estimator_option"),
        weights=params.pop("weights", ()), shared={o.keyword: params.pop(o.keyword) for o in RUN_OPTIONS})
    if datasets is None:
        datasets = dataset_entries(params.pop("datasets"))
    return RunPlan(estimators=entries, datasets=datasets, protocol=protocol, limit=params.pop("limit"), seed=seed,
                   device=device, estimator_options=estimator_options,
                   threads=budget.usable_cores() if threads is None else threads, **run_fields)


def _seeds(seed: int | None, seeds: str | None) -> tuple[int, ...]:
    """``--seeds``, parsed; () without it. Raises HmbenchError with ``--seed`` too, or for a malformed list."""
    from hmbench.engine.seeds import parse_seeds

    if seeds is None:
        return ()
    if seed is not None:
        raise HmbenchError(f"give --seed or --seeds, not both (--seed {seed} --seeds {seeds})",
                           hint=f"--seeds {seeds} trains each learned estimator once per seed; --seed {seed} once")
    return parse_seeds(seeds)


def dataset_entries(datasets: str | Sequence[str], flag: str = "--datasets") -> list[tuple[Entry, str | None]]:
    """``--datasets NAME[:ARG],...`` (once or repeated) -> (registry entry, ARG) per dataset. A
    registered NAME first, else a PATH read by the dataset that opens it (``readers.resolve``,
    as ``predict`` does); neither fails here."""
    from hmbench import plugins
    from hmbench.engine import readers
    from hmbench.engine.plan import parse_dataset_specs

    if not isinstance(datasets, str):  # -d given several times: each adds its datasets
        datasets = ",".join(datasets)
    registry = plugins.dataset_registry()
    return [readers.resolve(name, arg, registry, flag) for name, arg in parse_dataset_specs(datasets)]


def warn(checked: Checked) -> None:
    """The preflight's warnings and notices (``engine.preflight.Checked``) on stderr."""
    from hmbench.cli.output import err

    for text in checked.warnings:
        err.print(f"[yellow]warning:[/] {text}", highlight=False, soft_wrap=True)
    for text in checked.notices:
        err.print(f"[yellow]notice:[/] {text}", highlight=False, soft_wrap=True)


def given_options(ctx: click.Context) -> list[click.Option]:
    """The options of this command the user gave (not left at their defaults)."""
    return [p for p in ctx.command.params if isinstance(p, click.Option) and p.name is not None
            and ctx.get_parameter_source(p.name) is not click.core.ParameterSource.DEFAULT]


def given_names(ctx: click.Context) -> frozenset[str]:
    """The names of the parameters the user gave this command (not left at their defaults)."""
    return frozenset(p.name for p in given_options(ctx) if p.name is not None)


def given_arguments(ctx: click.Context, leave_out: tuple[str, ...] = ()) -> list[str]:
    """The options the user gave this command, as arguments that reproduce it (what run.json
    records, and ``--resume`` parses again; sys.argv is not the command when called from Python).

    ``leave_out``: parameter names not to record (options about this invocation only).
    """
    args: list[str] = []
    for param in given_options(ctx):
        assert param.name is not None
        if param.name in leave_out:
            continue
        value = ctx.params[param.name]
        if param.is_flag:
            args += [param.opts[0]] if value else list(param.secondary_opts[:1])
        elif param.multiple:
            args += [a for v in value for a in (param.opts[0], str(v))]
        elif value is not None:
            args += [param.opts[0], str(value)]
    return args
